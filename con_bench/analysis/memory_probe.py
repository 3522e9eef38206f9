"""What does a recurrent agent's memory hold, and how much memory do its training labels ask for?

Two analyses of ConMaze-v0 (they read its grid cells and headings):

**State probes** (``record_probe_run`` then ``probe_figures``). A trained StateLinFormer (or GRU)
agent runs held-out streams on a privileged env, seeing public info only, while a perfect-recall
exploring expert watches the same stream. At every task start but a stream's first, the run keeps
each layer's memory state (StateLinFormer's WKV state, the GRU's hidden state: the memory of the
stream so far, before the agent sees the new goal's first step) and two facts about the new goal:
whether its landmark was in view earlier in the stream ("seen"), and, for seen goals, where it lies
relative to the agent (ahead, right, behind, left). A linear probe (ridge classifier) trained on the
states of half the streams predicts each fact on the other half; its balanced accuracy is set
against chance (0.5 for seen, 0.25 for direction) and the majority-class accuracy. At every step the
run also keeps whether the agent's action equals the expert's, so agreement can be split between
tasks whose goal was seen before and first visits.

**Label memory** (``label_memory_needs``). The dataset's behaviour policy walks ``train`` mazes as
in ``con-bench generate``; at each step the label (the perfect-recall explorer's action) is compared
with the action of the same explorer whose recall is cut to the last W steps (W = 0: the current
view only), and with the episodic explorer (recall since the task started). The smallest W that
gives the label is how far back the information the label needs lies. If labels rarely need more
than a training segment's history, imitation cannot teach a longer memory.
"""

from __future__ import annotations

from dataclasses import dataclass

import gymnasium as gym
import numpy as np

from con_bench.envs.experts import UNKNOWN, ExploringExpert, OracleExpert
from con_bench.envs.maze.layout import GRID_SIZE, HEADING_DELTAS
from con_bench.envs.task_stream import public_info
from con_bench.streams.runner import run_streams

DIRECTIONS = ("ahead", "right", "behind", "left")
SPLIT_PROBE_SEEDS = 2  # streams alternate between the probe's training and test halves


def egocentric_direction(agent_cell: tuple[int, int], heading: int, target_cell: tuple[int, int]) -> int:
    """Index into DIRECTIONS of ``target_cell`` (row, col) seen from ``agent_cell`` facing ``heading``;
    a target exactly on a diagonal counts as ahead or behind."""
    d_row, d_col = target_cell[0] - agent_cell[0], target_cell[1] - agent_cell[1]
    forward, right = HEADING_DELTAS[heading], HEADING_DELTAS[(heading + 1) % 4]
    along = d_row * forward[0] + d_col * forward[1]
    across = d_row * right[0] + d_col * right[1]
    if abs(along) >= abs(across):
        return 0 if along >= 0 else 2
    return 1 if across > 0 else 3


@dataclass
class ProbeRecording:
    """What ``record_probe_run`` keeps: per task start (N) and per step (T)."""

    states: np.ndarray  # (N, L, D) float32: each layer's flattened WKV state at the task start
    stream: np.ndarray  # (N,) index of the stream (its seed's position)
    seen: np.ndarray  # (N,) bool: the goal's landmark was in view earlier in the stream
    direction: np.ndarray  # (N,) int: DIRECTIONS index of the landmark (-1 where not seen)
    seen_ago: np.ndarray  # (N,) int: steps since the landmark was last in view (-1 where not seen)
    step_agrees: np.ndarray  # (T,) bool: the agent's action was the expert's
    step_seen: np.ndarray  # (T,) bool: the step's goal was seen before its task started
    step_first_task: np.ndarray  # (T,) bool: the step belongs to a stream's first task (no memory yet)

    def save(self, path) -> None:
        np.savez_compressed(path, **self.__dict__)

    @classmethod
    def load(cls, path) -> ProbeRecording:
        with np.load(path) as data:
            return cls(**{k: data[k] for k in data.files})


def memory_rows(context):
    """(L, B, ...): each layer's memory per stream: StateLinFormer's WKV state, the GRU's hidden state."""
    return context.wkv if hasattr(context, "wkv") else context.hidden


def record_probe_run(agent, seeds: list[int], steps: int, task_max_steps: int = 500, progress=None) -> ProbeRecording:
    """Run ``agent`` (a ``PolicyAgent`` over a StateLinFormer or a GRU) on ConMaze
    streams ``seeds`` in lockstep; what the probes and the agreement figures need."""
    envs = gym.make_vec(
        "ConMaze-v0",
        num_envs=len(seeds),
        vectorization_mode="vector_entry_point",
        max_steps=steps,
        task_max_steps=task_max_steps,
        privileged=True,
    )
    agent.reset(seeds=list(seeds))
    experts = [ExploringExpert(keep_ratio=1.0) for _ in seeds]
    for expert, seed in zip(experts, seeds):
        expert.reset(seed=seed)
    last_sighted = np.full((len(seeds), 64), -1, dtype=np.int64)  # stream step a landmark was last in view
    task_seen = np.zeros(len(seeds), dtype=bool)
    states, stream, seen, direction, seen_ago = [], [], [], [], []
    step_agrees, step_seen, step_first = [], [], []

    def act(step: int, observations: dict, infos: list[dict]) -> np.ndarray:
        goals = np.asarray(observations["goal"])
        for b, info in enumerate(infos):
            priv = info["privileged"]
            scene = priv["scene"]
            if info["task_step"] == 0:
                goal = int(goals[b])
                task_seen[b] = last_sighted[b, goal] >= 0
                if info["stream_step"] > 0:
                    states.append(memory_rows(agent.context)[:, b].flatten(1).float().cpu().numpy())
                    stream.append(b)
                    seen.append(task_seen[b])
                    seen_ago.append(info["stream_step"] - last_sighted[b, goal] if task_seen[b] else -1)
                    if task_seen[b]:
                        cell = scene.object_cells[goal][0]
                        target = (cell // GRID_SIZE, cell % GRID_SIZE)
                        direction.append(egocentric_direction(priv["cell"], priv["heading"], target))
                    else:
                        direction.append(-1)
        expert_actions = [e.act({"goal": goals[b]}, info) for b, (e, info) in enumerate(zip(experts, infos))]
        actions = np.asarray(agent.act_batch(observations, [public_info(i, privileged=False) for i in infos]))
        for b, info in enumerate(infos):
            priv = info["privileged"]
            visible = set(int(c) for c in priv["visible_cells"])
            for goal, cells in priv["scene"].object_cells.items():
                if visible.intersection(cells):
                    last_sighted[b, goal] = info["stream_step"]
        step_agrees.extend(actions == np.asarray(expert_actions))
        step_seen.extend(task_seen.copy())
        step_first.extend(np.array([i["task_index"] == 0 for i in infos]))
        if progress is not None:
            progress(len(seeds))
        return actions

    run_streams(envs, seeds, act, steps)
    envs.close()
    n_layers = memory_rows(agent.context).shape[0]
    return ProbeRecording(
        states=np.stack(states).astype(np.float32) if states else np.zeros((0, n_layers, 0), np.float32),
        stream=np.asarray(stream, dtype=np.int64),
        seen=np.asarray(seen, dtype=bool),
        direction=np.asarray(direction, dtype=np.int64),
        seen_ago=np.asarray(seen_ago, dtype=np.int64),
        step_agrees=np.asarray(step_agrees, dtype=bool),
        step_seen=np.asarray(step_seen, dtype=bool),
        step_first_task=np.asarray(step_first, dtype=bool),
    )


def ridge_classifier(train_x: np.ndarray, train_y: np.ndarray, test_x: np.ndarray, ridge: float) -> np.ndarray:
    """Predicted classes of ``test_x``: one-vs-rest ridge regression onto +-1 targets, in the kernel
    form (samples are far fewer than features), over features standardised on the training set."""
    mean, std = train_x.mean(0), train_x.std(0) + 1e-8
    a, b = (train_x - mean) / std, (test_x - mean) / std
    classes = np.unique(train_y)
    targets = np.where(train_y[:, None] == classes[None, :], 1.0, -1.0)
    kernel = a @ a.T / a.shape[1]
    weights = np.linalg.solve(kernel + ridge * np.eye(len(a)), targets)
    return classes[np.argmax((b @ a.T / a.shape[1]) @ weights, axis=1)]


def balanced_accuracy(truth: np.ndarray, predicted: np.ndarray) -> float:
    """Mean over the true classes of the fraction predicted right (chance: 1 / classes)."""
    return float(np.mean([(predicted[truth == c] == c).mean() for c in np.unique(truth)]))


RIDGES = (0.01, 0.1, 1.0, 10.0, 100.0, 1000.0)


def probe(features: np.ndarray, labels: np.ndarray, streams: np.ndarray, groups: np.ndarray | None = None) -> dict:
    """Train on even streams, test on odd ones; the ridge chosen by the same split inside the
    training half. Balanced accuracy, plain accuracy and the majority-class accuracy on the test half,
    and with ``groups`` (N,) the test accuracy within each group too."""
    train, test = streams % SPLIT_PROBE_SEEDS == 0, streams % SPLIT_PROBE_SEEDS == 1
    if len(np.unique(labels[train])) < 2 or not test.any():
        return {"samples": int(len(labels)), "balanced_accuracy": None, "accuracy": None, "majority": None}
    inner_fit, inner_check = train & (streams % 4 == 0), train & (streams % 4 == 2)

    def score(ridge: float) -> float:
        if len(np.unique(labels[inner_fit])) < 2 or not inner_check.any():
            return 0.0
        guess = ridge_classifier(features[inner_fit], labels[inner_fit], features[inner_check], ridge)
        return balanced_accuracy(labels[inner_check], guess)

    ridge = max(RIDGES, key=score)
    predicted = ridge_classifier(features[train], labels[train], features[test], ridge)
    values, counts = np.unique(labels[train], return_counts=True)
    majority = values[np.argmax(counts)]
    figures = {
        "samples": int(len(labels)),
        "test_samples": int(test.sum()),
        "test_minority": int(np.unique(labels[test], return_counts=True)[1].min()),
        "ridge": ridge,
        "balanced_accuracy": balanced_accuracy(labels[test], predicted),
        "accuracy": float((predicted == labels[test]).mean()),
        "majority": float((labels[test] == majority).mean()),
    }
    if groups is not None:
        right, truth, group = predicted == labels[test], labels[test], groups[test]
        figures["by_group"] = {
            str(g): {
                "test_samples": int((group == g).sum()),
                "accuracy": float(right[group == g].mean()),
                "majority": float((truth[group == g] == majority).mean()),
            }
            for g in dict.fromkeys(groups.tolist())
            if (group == g).any()
        }
    return figures


def probe_figures(recording: ProbeRecording) -> dict:
    """The probes (per layer and all layers together) and the agreement split, from a recording."""
    r = recording
    layers = r.states.shape[1]
    views = {f"layer {i}": r.states[:, i] for i in range(layers)}
    views["all layers"] = r.states.reshape(len(r.states), -1)
    seen_rows = r.direction >= 0
    recency = np.array([recency_bin(a) for a in r.seen_ago[seen_rows]], dtype=object)
    figures = {"seen": {}, "direction": {}}
    for name, x in views.items():
        figures["seen"][name] = probe(x, r.seen.astype(np.int64), r.stream)
        figures["direction"][name] = probe(x[seen_rows], r.direction[seen_rows], r.stream[seen_rows], recency)
    later = ~r.step_first_task
    figures["agreement"] = {
        "goal seen before the task": _mean(r.step_agrees[later & r.step_seen]),
        "goal not seen before the task": _mean(r.step_agrees[later & ~r.step_seen]),
        "first task of a stream": _mean(r.step_agrees[r.step_first_task]),
    }
    figures["task_starts"] = {"total": int(len(r.seen)), "goal seen": int(r.seen.sum())}
    return figures


RECENCY_BINS = (64, 256, 1000)  # steps since the goal's landmark was last in view


def recency_bin(ago: int) -> str:
    """ "<=64", "65-256", "257-1000" or ">1000" steps."""
    low = 0
    for high in RECENCY_BINS:
        if ago <= high:
            return f"<={high}" if low == 0 else f"{low + 1}-{high}"
        low = high
    return f">{RECENCY_BINS[-1]}"


def _mean(values: np.ndarray) -> dict:
    return {"steps": int(len(values)), "agreement": float(values.mean()) if len(values) else None}


class WindowedExplorer(ExploringExpert):
    """The perfect-recall explorer with its recall cut to cells seen in the last ``window`` steps
    (0: the current view only); ``window=None`` and ``episodic`` keep the stream's or the task's."""

    def __init__(self, window: int | None = None, episodic: bool = False):
        super().__init__(keep_ratio=1.0)
        self.window, self.episodic = window, episodic

    def forget(self, streams: list[int] | None = None) -> None:
        super().forget(streams)
        self.last_seen: np.ndarray | None = None

    def act(self, observation, info):
        if self.episodic and info["task_step"] == 0:
            self.forget()
        return super().act(observation, info)

    def observe(self, priv: dict) -> tuple[np.ndarray, np.ndarray]:
        belief, objects = super().observe(priv)
        if self.window is None:
            return belief, objects
        if self.last_seen is None:
            self.last_seen = np.full(len(objects), np.iinfo(np.int64).min // 2, dtype=np.int64)
        self.last_seen[priv["visible_cells"]] = self.steps
        stale = self.last_seen < self.steps - self.window
        belief[:-1][stale] = UNKNOWN
        objects[stale] = 0
        return belief, objects


def label_memory_needs(
    seeds: list[int], traj_len: int, windows: tuple[int, ...], label_policy: str = "explorer"
) -> dict:
    """Per step of the behaviour policy's trajectories on ``seeds``: the smallest recall window (of
    ``windows``, ascending) whose explorer gives the label, and whether the episodic explorer does.
    ``label_policy`` as ``con-bench generate``'s: the perfect-recall explorer, or the oracle (whose
    labels no window need give: it knows the map unseen)."""
    windows = tuple(sorted(windows))
    needed = np.zeros(len(windows) + 1, dtype=np.int64)  # last bin: more than the largest window
    episodic_agrees = total = 0
    for seed in seeds:
        env = gym.make("ConMaze-v0", max_steps=traj_len, privileged=True)
        rng = np.random.default_rng([seed, 7])  # as con-bench generate draws the behaviour knobs
        behaviour = ExploringExpert.behaviour(rng)
        label = ExploringExpert(keep_ratio=1.0) if label_policy == "explorer" else OracleExpert()
        cut = [WindowedExplorer(window=w) for w in windows]
        episodic = WindowedExplorer(episodic=True)
        for policy in (behaviour, label, *cut, episodic):
            policy.reset(seed=seed)

        def act(t: int, observation: dict, info: dict) -> int:
            nonlocal episodic_agrees, total
            target = label.act(observation, info)
            answers = [policy.act(observation, info) for policy in cut]
            first = next((i for i, a in enumerate(answers) if a == target), len(windows))
            needed[first] += 1
            episodic_agrees += episodic.act(observation, info) == target
            total += 1
            return behaviour.act(observation, info)

        run_streams(env, [seed], act, steps=traj_len)
        env.close()
    return {
        "label_policy": label_policy,
        "steps": int(total),
        "windows": list(windows),
        "needed": needed.tolist(),
        "fraction_needing_more_than": {
            str(w): float(needed[i + 1 :].sum() / max(total, 1)) for i, w in enumerate(windows)
        },
        "episodic_agreement": float(episodic_agrees / max(total, 1)),
    }


__all__ = [
    "DIRECTIONS",
    "ProbeRecording",
    "WindowedExplorer",
    "balanced_accuracy",
    "egocentric_direction",
    "label_memory_needs",
    "probe",
    "probe_figures",
    "record_probe_run",
    "ridge_classifier",
]
