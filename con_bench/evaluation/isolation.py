"""An agent file in a process of its own, seeing only what an agent should.

In-process, an agent file shares the evaluator's interpreter: it can find the env's simulator core
through the garbage collector, patch the scorer, or read the key whose path is on the command line.
Isolated, the env, the task stream and the scorer stay here and the agent file is loaded in a fresh
interpreter (``con_bench.evaluation.agent_host``, started by exec, not fork, so it shares none of
this process's memory) that receives the spec, then per call the public observation and info, and
answers with actions. Nothing else crosses: requests go down a pipe as pickles, answers come back as
JSON (an answer is never unpickled here, since unpickling could run the agent's code).

What the child is denied depends on the platform, and ``available_level`` says which holds:

- ``process`` (always): this process's memory; the key (never in the child's arguments, environment
  or working directory); an address-space limit (``RLIMIT_AS``); a wall-time limit per call (the
  child is killed when it is exceeded). Files and the network stay open.
- ``bubblewrap`` (Debian's ``bwrap`` on PATH and working): the child also gets its own mount, PID,
  network and IPC namespaces: a read-only view of the Python installation, the con_bench package and
  the agent's own folder, a private /tmp, no network, and no view of this process in /proc.
- ``+nobody``: run as root, the child also runs as the unprivileged user ``nobody``.
"""

from __future__ import annotations

import json
import mmap
import os
import pickle
import shutil
import signal
import subprocess
import sys
from dataclasses import dataclass
from multiprocessing.connection import Connection
from pathlib import Path

import numpy as np

import con_bench
from con_bench.agent import AgentError, AgentSpec, LoadedAgent, agent_file, wrap_agent
from con_bench.errors import InvalidInput

DEFAULT_MEMORY_LIMIT_GIB = 16.0  # address space; torch alone maps a few GiB it never touches
LOAD_TIME_LIMIT = 300.0  # seconds for the agent file to import and make_agent to return
MAX_ANSWER_BYTES = 1 << 24
# The thread-count settings the worker pool gives each process (con_bench.parallel.local), and locale.
PASSED_ENVIRONMENT = (
    "PATH",
    "LANG",
    "LC_ALL",
    "OMP_NUM_THREADS",
    "MKL_NUM_THREADS",
    "OPENBLAS_NUM_THREADS",
    "NUMBA_NUM_THREADS",
    # torch's CPU kernel levels (con_bench/evaluation/cpu_kernels.py): a re-run on a submission's levels.
    "ATEN_CPU_CAPABILITY",
    "ONEDNN_MAX_CPU_ISA",
    "DNNL_MAX_CPU_ISA",
)
NOBODY = 65534
SCENE_CACHE = 64  # privileged scenes held by the child at once (one per stream in flight)


# What each level (less its "+nobody") keeps from the agent, as verify states it.
ISOLATION_TEXT = {
    "in-process": "the agent ran in the evaluator's process",
    "process": "a process of its own: memory and key kept from it, files and network open to it",
    "bubblewrap": "a process of its own in bubblewrap namespaces: it read only Python, con_bench and its "
    "own folder, with no network and no view of other processes",
}


class AgentRaised(Exception):
    """The isolated agent failed; the message is the description the evaluator reports."""


@dataclass(frozen=True)
class Isolation:
    """The limits of an agent's process; how it is confined is what the platform offers (``available_level``)."""

    memory_limit_gib: float = DEFAULT_MEMORY_LIMIT_GIB

    def __post_init__(self):
        if not self.memory_limit_gib > 0:
            raise InvalidInput(f"the agent memory limit must be > 0 GiB, got {self.memory_limit_gib}")


def _as_root() -> bool:
    return hasattr(os, "geteuid") and os.geteuid() == 0


_PROBES: dict[tuple, bool] = {}


def _runs(command: list[str], **popen) -> bool:
    """Whether ``command`` runs here (cached): a container may forbid namespaces, and ``nobody`` may
    not reach the Python installation (a pyenv under /root)."""
    key = (tuple(command), tuple(sorted(popen)))
    if key not in _PROBES:
        try:
            _PROBES[key] = subprocess.run(command, capture_output=True, timeout=60, **popen).returncode == 0
        except (OSError, subprocess.TimeoutExpired):
            _PROBES[key] = False
    return _PROBES[key]


_NOBODY = {"user": NOBODY, "group": NOBODY, "extra_groups": []}


def _plan(agent_folder: Path) -> tuple[list[str], dict, str]:
    """The command prefix that confines the child, the Popen user arguments, and the level reached."""
    python = [sys.executable, "-I", "-m", "con_bench.evaluation.agent_host"]
    bwrap = shutil.which("bwrap")  # used wherever it works: no setting turns it off
    if bwrap is not None:
        sandbox = [bwrap, "--unshare-all", "--die-with-parent", "--new-session", "--proc", "/proc", "--dev", "/dev"]
        sandbox += ["--tmpfs", "/tmp"]
        if _as_root():  # the user namespace's only user is nobody; bwrap leaves it no capabilities
            sandbox += ["--unshare-user", "--uid", str(NOBODY), "--gid", str(NOBODY)]
        for path in _read_only_paths(agent_folder):
            sandbox += ["--ro-bind", path, path]
        sandbox += ["--chdir", str(agent_folder)]
        if _runs([*sandbox, sys.executable, "-I", "-c", "import con_bench"]):
            return sandbox + python, {}, "bubblewrap" + ("+nobody" if _as_root() else "")
    if _as_root() and _runs([sys.executable, "-I", "-c", "import con_bench"], cwd="/", **_NOBODY):
        return python, _NOBODY, "process+nobody"
    return python, {}, "process"


def available_level(agent_folder: Path | None = None) -> str:
    """The isolation an agent in ``agent_folder`` would get here (see the module's text)."""
    return _plan(agent_folder or Path.cwd())[2]


def _read_only_paths(agent_folder: Path) -> list[str]:
    """What the child may read: the interpreter and its libraries, con_bench, the agent's folder, and
    the system's shared libraries (numpy, torch and pybullet link against them)."""
    paths = {sys.prefix, sys.base_prefix, sys.exec_prefix, str(Path(con_bench.__file__).parent), str(agent_folder)}
    paths |= {p for p in sys.path if p and Path(p).is_dir() and "site-packages" in p}
    paths |= {str(Path(sys.executable).resolve().parent.parent)}
    system = ["/usr", "/lib", "/lib64", "/bin", "/etc/alternatives", "/etc/ld.so.cache", "/etc/localtime"]
    paths |= {p for p in system if os.path.exists(p)}
    return sorted(paths)


class SharedFrames:
    """The observations' large arrays (the frames) go through a shared memory file rather than the
    pipe: a round trip of four ConRoom frames (1 MB) takes about 7 ms pickled through the pipe and
    0.5 ms this way (``benchmarks/isolation_overhead.py``). The agent's process copies them
    out before the agent sees them, so an agent that keeps a frame keeps its own copy. Linux only
    (``memfd_create``); elsewhere the frames go down the pipe."""

    MIN_BYTES = 4096  # smaller arrays (the goal ids) ride in the request itself

    def __init__(self):
        self.fd = os.memfd_create("con-bench-frames") if hasattr(os, "memfd_create") else None
        self.size, self.view = 0, None

    def pack(self, observations: dict) -> dict:
        """``observations`` with each large array replaced by where it lies in the shared file."""
        if self.fd is None:
            return observations
        large = {k: v for k, v in observations.items() if isinstance(v, np.ndarray) and v.nbytes >= self.MIN_BYTES}
        needed = sum(v.nbytes for v in large.values())
        if needed > self.size:
            if self.view is not None:
                self.view.close()
            self.size = max(needed, 2 * self.size)
            os.ftruncate(self.fd, self.size)
            self.view = mmap.mmap(self.fd, self.size)
        packed, offset = dict(observations), 0
        for key, array in large.items():
            array = np.ascontiguousarray(array)
            self.view[offset : offset + array.nbytes] = array.data.cast("B")
            packed[key] = SHARED_ARRAY, offset, array.shape, array.dtype.str
            offset += array.nbytes
        return packed

    def close(self) -> None:
        if self.view is not None:
            self.view.close()
        if self.fd is not None:
            os.close(self.fd)
            self.fd = None


SHARED_ARRAY = "con-bench shared array"


def _limits(memory_bytes: int):
    import resource  # here: in the child, after fork and the switch to nobody, it may not import

    def apply() -> None:
        resource.setrlimit(resource.RLIMIT_AS, (memory_bytes, memory_bytes))
        resource.setrlimit(resource.RLIMIT_CORE, (0, 0))

    return apply


class AgentProcess:
    """One agent file loaded in its own process, and the requests this process makes of it."""

    def __init__(self, path: Path, spec: AgentSpec, time_limit: float | None, isolation: Isolation):
        self.time_limit = time_limit
        requests_read, requests_write = os.pipe()
        answers_read, answers_write = os.pipe()
        environment = {k: os.environ[k] for k in PASSED_ENVIRONMENT if k in os.environ}
        # A writable home and numba cache (the sandbox's /tmp is its own): a privileged agent's scenes
        # import the env modules, whose kernels numba caches.
        environment |= {"HOME": "/tmp", "NUMBA_CACHE_DIR": "/tmp/con-bench-agent-numba"}
        command, user, self.level = _plan(path.parent)
        self.frames = SharedFrames()
        try:
            self.process = subprocess.Popen(
                command,
                stdin=requests_read,
                stdout=answers_write,
                env=environment,
                cwd=path.parent,
                close_fds=True,
                pass_fds=() if self.frames.fd is None else (self.frames.fd,),
                preexec_fn=_limits(int(isolation.memory_limit_gib * (1 << 30))),
                **user,
            )
        finally:
            os.close(requests_read)
            os.close(answers_write)
        self.requests = Connection(requests_write, readable=False)
        self.answers = Connection(answers_read, writable=False)
        try:
            reply = self._ask(("load", str(path), spec, self.frames.fd), LOAD_TIME_LIMIT, "loading the agent file")
        except AgentRaised as error:
            self.close()
            raise AgentError(f"agent file {path}: {error}") from None
        if reply[0] == "error":
            self.close()
            raise AgentError(reply[1])
        self.interface = reply[1]

    def _ask(self, request: tuple, limit: float | None, what: str) -> list:
        try:
            self.requests.send_bytes(pickle.dumps(request, protocol=pickle.HIGHEST_PROTOCOL))
            if not self.answers.poll(limit):
                self.close()
                raise AgentRaised(
                    f"exceeded the per-step time limit of {limit:g} s"
                    if what == "step"
                    else f"{what} took over {limit:g} s"
                )
            reply = json.loads(self.answers.recv_bytes(MAX_ANSWER_BYTES))
        except (EOFError, BrokenPipeError, ConnectionResetError):
            raise AgentRaised(
                f"the agent process died while {what if what != 'step' else 'acting'} ({self._death()})"
            ) from None
        except (OSError, ValueError) as error:  # an answer too long, or not JSON
            self.close()
            raise AgentRaised(f"the agent process answered out of protocol ({type(error).__name__})") from None
        if not (isinstance(reply, list) and len(reply) == 2 and reply[0] in ("ok", "raised", "error")):
            self.close()
            raise AgentRaised("the agent process answered out of protocol")
        if reply[0] == "raised":
            raise AgentRaised(str(reply[1]))
        return reply

    def call(self, *request) -> object:
        return self._ask(request, self.time_limit, "step")[1]

    def _death(self) -> str:
        try:
            code = self.process.wait(timeout=5)
        except subprocess.TimeoutExpired:
            self.close()
            return "it stopped answering"
        if code < 0:
            name = signal.Signals(-code).name
            hint = " (the memory limit?)" if -code in (signal.SIGKILL, signal.SIGSEGV) else ""
            return f"killed by {name}{hint}"
        return f"exit status {code}"

    def close(self) -> None:
        if self.process.poll() is None:
            self.process.kill()
            self.process.wait()
        self.frames.close()
        for connection in (self.requests, self.answers):
            try:
                connection.close()
            except OSError:
                pass


class _InvalidAction:
    """What an isolated agent returned that is not an integer: it shows as the agent's own repr."""

    def __init__(self, text: str):
        self.text = text

    def __repr__(self) -> str:
        return self.text


def _action(value):
    return _InvalidAction(value["invalid"]) if isinstance(value, dict) else value


class IsolatedAgent:
    """The agent as the evaluator drives it, each call answered by the agent's process."""

    def __init__(self, process: AgentProcess):
        self._process = process
        self._scenes: dict[int, tuple[int, object]] = {}  # id(scene) -> (key, scene): sent already
        interface = process.interface
        self.name, self.privileged = interface["name"], interface["privileged"]
        self.level = process.level
        self.torch_version = interface["torch"]
        if interface["batched"]:
            self.act_batch = self._act_batch
        if interface["forget"]:
            self.forget = self._forget

    def reset(self, seeds: list[int]) -> None:
        self._process.call("reset", seeds)

    def act(self, observation, info):
        info = self._strip_scenes(info)
        return _action(self._process.call("act", self._process.frames.pack(observation), info))

    def _act_batch(self, observations, infos):
        infos = self._strip_scenes(infos)
        actions = self._process.call("act_batch", self._process.frames.pack(observations), infos)
        return [_action(a) for a in actions] if isinstance(actions, list) else _action(actions)

    def _forget(self, streams) -> None:
        self._process.call("forget", [int(s) for s in streams])

    def _strip_scenes(self, infos):
        """Privileged infos with each stream's scene (the same object for a whole stream, and large)
        sent once and named by a key after that."""
        if not self.privileged:
            return infos
        new = {}

        def strip(info: dict) -> dict:
            fields = dict(info["privileged"])
            scene = fields["scene"]
            if id(scene) not in self._scenes:
                if len(self._scenes) >= SCENE_CACHE:
                    self._process.call("clear_scenes")
                    self._scenes.clear()
                self._scenes[id(scene)] = (len(self._scenes), scene)  # holding it keeps its id unique
                new[self._scenes[id(scene)][0]] = scene
            fields["scene"] = self._scenes[id(scene)][0]
            return {**info, "privileged": fields}

        stripped = [strip(i) for i in infos] if isinstance(infos, list) else strip(infos)
        if new:
            self._process.call("scenes", new)
        return stripped

    def close(self) -> None:
        self._process.close()


def load_isolated_agent(
    path: str | Path, spec: AgentSpec, time_limit: float | None, isolation: Isolation
) -> LoadedAgent:
    """``load_agent``'s result, with the agent file loaded and run in its own process."""
    path, digest = agent_file(path)  # hashed here, before the agent's process could touch the file
    agent = IsolatedAgent(AgentProcess(path, spec, time_limit, isolation))
    return wrap_agent(agent, path, digest, f"agent file {path}: the object make_agent returned", path.stem)
