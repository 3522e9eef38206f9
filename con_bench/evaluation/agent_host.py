"""The agent's side of an isolated run (``con_bench.evaluation.isolation``): ``python -m
con_bench.evaluation.agent_host``, started by the evaluator in a fresh interpreter.

It reads requests from file descriptor 0 and answers on file descriptor 1; the agent's own prints
go to stderr. Requests are pickles (they come from the evaluator, which this process trusts);
answers are JSON (the evaluator does not trust this process, and unpickling could run its code).
Every answer is one of ``["ok", value]`` or ``["raised", description]``.
"""

from __future__ import annotations

import json
import numbers
import os
import pickle
import sys
from multiprocessing.connection import Connection

from con_bench.errors import InvalidInput
from con_bench.evaluation.cpu_kernels import loaded_torch

MAX_REQUEST_BYTES = 1 << 30


def _action(value) -> object:
    """An action as JSON: an integer, or the repr of what the agent returned (the evaluator refuses it)."""
    if isinstance(value, numbers.Integral):
        return int(value)
    return {"invalid": repr(value)}


def _actions(values) -> object:
    try:
        items = list(values)
    except TypeError:
        return {"invalid": repr(values)}
    return [_action(v) for v in items]


def _with_scenes(infos, scenes: dict):
    """Put back the privileged scenes the evaluator sent once per stream (``isolation._strip_scenes``)."""
    from con_bench.envs.contract import PrivilegedInfo

    def restore(info: dict) -> dict:
        privileged = info.get("privileged")
        if privileged is None:
            return info
        fields = dict(privileged)
        fields["scene"] = scenes[fields["scene"]]
        return {**info, "privileged": PrivilegedInfo(fields)}

    return [restore(i) for i in infos] if isinstance(infos, list) else restore(infos)


class SharedFrames:
    """The agent's side of ``isolation.SharedFrames``: large arrays copied out of the shared file."""

    def __init__(self, fd: int | None):
        self.fd, self.size, self.view = fd, 0, None

    def unpack(self, observations: dict) -> dict:
        if self.fd is None:
            return observations
        import mmap

        import numpy as np

        from con_bench.evaluation.isolation import SHARED_ARRAY

        out = dict(observations)
        for key, value in observations.items():
            if not (isinstance(value, tuple) and len(value) == 4 and value[0] == SHARED_ARRAY):
                continue
            _, offset, shape, dtype = value
            count = int(np.prod(shape))
            if offset + count * np.dtype(dtype).itemsize > self.size:  # the evaluator grew the file
                if self.view is not None:
                    self.view.close()
                self.size = os.fstat(self.fd).st_size
                self.view = mmap.mmap(self.fd, self.size, prot=mmap.PROT_READ)
            out[key] = np.frombuffer(self.view, dtype=np.dtype(dtype), count=count, offset=offset).reshape(shape).copy()
        return out


def serve(requests: Connection, answers: Connection) -> None:
    from con_bench.agent import AgentError, describe_failure, load_agent

    loaded, scenes, frames = None, {}, SharedFrames(None)
    while True:
        try:
            op, *args = pickle.loads(requests.recv_bytes(MAX_REQUEST_BYTES))
        except EOFError:
            return
        try:
            if op == "load":
                path, spec, frames_fd = args
                frames = SharedFrames(frames_fd)
                try:
                    loaded = load_agent(path, spec)
                except AgentError as error:
                    answers.send_bytes(json.dumps(["error", str(error)]).encode())
                    continue
                agent = loaded.agent
                value = {
                    "name": loaded.name,
                    "privileged": loaded.privileged,
                    "batched": loaded.batched,
                    "forget": callable(getattr(agent, "forget", None)),
                    # For the run's platform (a re-run must match it): the agent loads torch, if it does.
                    "torch": loaded_torch(),
                }
            elif op == "scenes":
                scenes.update(args[0])
                value = None
            elif op == "clear_scenes":
                scenes.clear()
                value = None
            elif op == "reset":
                loaded.reset_agent(args[0])
                value = None
            elif op == "act":
                observation, info = args
                value = _action(loaded.agent.act(frames.unpack(observation), _with_scenes(info, scenes)))
            elif op == "act_batch":
                observations, infos = args
                value = _actions(loaded.agent.act_batch(frames.unpack(observations), _with_scenes(infos, scenes)))
            elif op == "forget":
                loaded.agent.forget(args[0])
                value = None
            else:
                raise InvalidInput(f"unknown request {op!r}")
        except Exception as error:  # noqa: BLE001 - every agent failure is answered, not fatal here
            answers.send_bytes(
                json.dumps(["raised", describe_failure(error, loaded.path if loaded else None)]).encode()
            )
            continue
        answers.send_bytes(json.dumps(["ok", value]).encode())


def main() -> None:
    # The protocol owns fds 0 and 1; the agent's prints go to stderr, and it reads nothing.
    requests = Connection(os.dup(0), writable=False)
    answers = Connection(os.dup(1), readable=False)
    devnull = os.open(os.devnull, os.O_RDONLY)
    os.dup2(devnull, 0)
    os.dup2(2, 1)
    sys.stdout = sys.stderr
    serve(requests, answers)


if __name__ == "__main__":
    main()
