"""Checkpoints and the one agent wrapper every trained model uses.

A checkpoint is a ``torch.save`` dict: ``kind`` ("statelinformer", "spoc" or "gru"), ``config`` (the model
config as a dict), ``state_dict``, and training metadata (memory mode, steps, frames, the data manifest's
SHA-256). ``PolicyAgent`` turns any such model into a con-bench agent: it keeps one context per
stream (StateLinFormer's RWKV state and the GRU's hidden state across the whole stream; SPOC's window,
cleared at each task),
feeds back its previous action, and steps all streams of a worker at once through ``act_batch``.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch

from con_bench.agent import check_checkpoint_fits, check_checkpoint_sha256
from con_bench.agent.sampling import StreamSampler, stream_seeds
from con_bench.errors import InvalidInput, MissingFile
from con_bench.models import gru, spoc, statelinformer
from con_bench.models.encoders import EncoderConfig
from con_bench.models.odometry import Odometer

MODELS = {
    "statelinformer": (statelinformer.StateLinFormer, statelinformer.StateLinFormerConfig, statelinformer.preset),
    "spoc": (spoc.SpocPolicy, spoc.SpocConfig, spoc.preset),
    "gru": (gru.GruNavigator, gru.GruConfig, gru.preset),
}


def build_model(kind: str, preset_name: str, encoder: EncoderConfig, **overrides) -> torch.nn.Module:
    if kind not in MODELS:
        raise InvalidInput(f"unknown model {kind!r}; choose from {sorted(MODELS)}")
    model_class, _, make_preset = MODELS[kind]
    return model_class(make_preset(preset_name, encoder=encoder, **overrides))


def checkpoint_payload(model: torch.nn.Module, **metadata) -> dict:
    return {"kind": model.kind, "config": model.config.to_dict(), "state_dict": model.state_dict(), **metadata}


def load_model(path: str | Path, device: str | torch.device = "cpu") -> tuple[torch.nn.Module, dict]:
    path = Path(path)
    if not path.is_file():
        raise MissingFile(f"checkpoint {path} does not exist")
    try:
        payload = torch.load(path, map_location=device, weights_only=True)
        model_class, config_class, _ = MODELS[payload["kind"]]
        model = model_class(config_class.from_dict(payload["config"]))
        model.load_state_dict(payload["state_dict"])
    except Exception as error:  # noqa: BLE001 - a damaged file makes torch.load raise any of many kinds
        what = str(error).strip().splitlines()[0] if str(error).strip() else type(error).__name__
        raise InvalidInput(f"checkpoint {path} is damaged or not a con-bench model checkpoint: {what}") from error
    return model.to(device).eval(), payload


def flush_denormals() -> None:
    """Process-wide: a decaying recurrent memory drifts into denormal floats, which CPUs process many
    times slower; without this, StateLinFormer's step time grows along a stream (see
    benchmarks/agent_speed.py). Values below ~1e-38 become zero; nothing else changes."""
    torch.set_flush_denormal(True)


class PolicyAgent:
    """A trained model as a con-bench agent.

    Actions are sampled from the policy's softmax, each stream with its own generator seeded from the
    seed the evaluator derives for that stream (``con_bench.agent.sampling``), so results are
    reproducible and do not depend on how streams are batched (``sample=False``: greedy argmax, which
    tends to get stuck in loops). ``temperature`` divides the logits before the softmax: below 1 the
    draws lean towards the most likely action without the argmax's loops; 1 is the softmax itself.
    ``map_guidance`` (a StateLinFormer trained with the map loss): add that multiple of the map
    head's logits for the stream's goal, the way to it the memory holds, to the policy's logits
    before sampling (a product of the two distributions); 0 acts on the policy head alone.
    """

    privileged = False

    def __init__(
        self,
        model: torch.nn.Module,
        name: str,
        device: str | torch.device = "cpu",
        sample: bool = True,
        temperature: float = 1.0,
        map_guidance: float = 0.0,
    ):
        self.model, self.name, self.device, self.sample = model, name, torch.device(device), sample
        self.temperature = check_temperature(temperature)
        self.map_guidance = check_map_guidance(map_guidance, model)
        flush_denormals()
        self.reset()

    def reset(self, seed: int | None = None, seeds: list[int] | None = None) -> None:
        self.context = None
        self.previous_actions = None
        self.odometer = None  # a model with pose_input: each stream's dead-reckoned pose
        self.sampler = StreamSampler(stream_seeds(seed, seeds))

    @property
    def recurrent(self) -> bool:
        """Whether the context is a recurrent memory state (StateLinFormer) rather than a window."""
        return hasattr(self.model, "memory_norms")

    def memory_norms(self) -> np.ndarray:
        """(layers, streams): the norm of each layer's memory state after the last step."""
        if not self.recurrent:
            raise TypeError(f"{self.name}: a {self.model.kind} model keeps no recurrent memory state")
        if self.context is None:
            raise RuntimeError(f"{self.name}: no step taken yet, so there is no memory state")
        return self.model.memory_norms(self.context).cpu().numpy()

    def forget(self, streams: list[int]) -> None:
        """Wipe the memory of ``streams`` (indices into the batch) back to a fresh stream's: the model
        context and the previous action; the streams' random draws carry on (con_bench.evaluation.forgetting)."""
        if self.context is None or not len(streams):
            return
        rows = torch.zeros(len(self.previous_actions), dtype=torch.bool)
        rows[list(streams)] = True
        self.context = self.model.forget_rows(self.context, rows.to(self.device))
        self.previous_actions = self.previous_actions.masked_fill(rows, self.model.encoder.no_action)
        if self.odometer is not None:
            self.odometer.forget(rows.numpy())

    def executed(self, actions) -> None:
        """The actions the streams were stepped with at the last step, where a data generator overrode
        the sampled ones (DAgger's expert mixing): the next step's previous-action input is these."""
        if self.previous_actions is None:
            raise RuntimeError(f"{self.name}: executed() before any step")
        actions = torch.as_tensor(np.asarray(actions), dtype=torch.long).reshape(-1)
        if actions.shape != self.previous_actions.shape:
            raise ValueError(
                f"{self.name}: executed() got {len(actions)} actions for {len(self.previous_actions)} streams"
            )
        self.previous_actions = actions

    def act(self, observation, info) -> int:
        batched = {k: np.asarray(v)[None] for k, v in observation.items()}
        return int(self.act_batch(batched, [info])[0])

    def act_batch(self, observations, infos) -> np.ndarray:
        batch = len(infos)
        if self.context is None:
            self.context = self.model.initial_context(batch, self.device)
            self.previous_actions = torch.full((batch,), self.model.encoder.no_action, dtype=torch.long)
            if getattr(self.model.config, "pose_input", False):
                self.odometer = Odometer(batch)
        frames = np.asarray(observations["image"])
        images = torch.as_tensor(frames, device=self.device)
        goals = torch.as_tensor(np.asarray(observations["goal"]), device=self.device)
        task_steps = torch.as_tensor([int(i["task_step"]) for i in infos], device=self.device)
        previous = self.previous_actions.to(self.device)
        pose = {}
        if self.odometer is not None:
            poses = self.odometer.step(self.previous_actions.numpy(), frames)
            pose["poses"] = torch.as_tensor(poses, device=self.device)
        if self.map_guidance:
            logits, self.context, goal_map = self.model.act_step(
                self.context, images, goals, previous, task_steps, with_map=True, **pose
            )
            logits = logits.float() + self.map_guidance * goal_map.float()
        else:
            logits, self.context = self.model.act_step(self.context, images, goals, previous, task_steps, **pose)
        if self.sample:
            logits = logits.float().cpu()
            # Dividing by exactly 1 would change no bit; skipping it keeps that obvious.
            if self.temperature != 1.0:
                logits = logits / self.temperature
            actions = self.sampler.sample(torch.softmax(logits, -1))
        else:
            actions = logits.argmax(-1).cpu()
        self.previous_actions = actions
        return actions.numpy()


def is_real_number(value) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool) and value == value  # NaN != NaN


def check_temperature(temperature) -> float:
    if not is_real_number(temperature) or not 0 < temperature < float("inf"):
        raise InvalidInput(f"sampling temperature must be a positive finite number, got {temperature!r}")
    return float(temperature)


def check_map_guidance(map_guidance, model: torch.nn.Module) -> float:
    if not is_real_number(map_guidance) or not 0 <= map_guidance < float("inf"):
        raise InvalidInput(f"map guidance must be a finite number >= 0, got {map_guidance!r}")
    if map_guidance and not getattr(getattr(model, "config", None), "map_head", False):
        raise InvalidInput(
            f"map guidance {map_guidance} needs a StateLinFormer trained with the map loss (train --map-loss-weight);"
            f" this {getattr(model, 'kind', type(model).__name__)} model has no map head"
        )
    return float(map_guidance)


def make_agent_from_checkpoint(
    path: str | Path,
    spec=None,
    device: str | None = None,
    name: str | None = None,
    sha256: str | None = None,
    temperature: float = 1.0,
    map_guidance: float = 0.0,
) -> PolicyAgent:
    """Load ``path`` (checking its SHA-256 when given) and check it fits the env of ``spec`` (an
    AgentSpec) before any step runs; ``temperature`` and ``map_guidance`` are ``PolicyAgent``'s."""
    check_temperature(temperature)
    device = device or ("cuda" if torch.cuda.is_available() else "cpu")
    if sha256 is not None:
        check_checkpoint_sha256(path, sha256)
    model, payload = load_model(path, device)
    if spec is not None:
        encoder = model.config.encoder
        check_checkpoint_fits(path, spec, actions=encoder.num_actions, goals=encoder.num_goals)
    # Checkpoints written before the rename call the memory mode "protocol".
    label = name or f"{payload['kind']}-{payload.get('memory_mode', payload.get('protocol', 'unknown'))}"
    return PolicyAgent(model, label, device, temperature=temperature, map_guidance=map_guidance)
