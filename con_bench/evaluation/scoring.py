"""The con-bench scorer: one module used by evaluate, compare and submit.

Per task (a record of ``evaluate``): success, steps (actions taken; a timeout counts the cap, as in
the paper) and SPL = success * shortest / max(shortest, steps). Tasks cut off by the end of a stream
are excluded and counted apart. Summary figures pool all completed tasks; their 95% confidence
intervals come from a bootstrap over environments (whole streams are resampled, since tasks in one
stream share a scene and a memory). Curves group tasks by the stream step at which they started
(the paper's in-context-learning curve) and by how often the same goal had already been reached in
the stream (revisit gain).

Goals reached per 1000 stream steps (``goals_per_1000_steps``) is the endless-style score: how far an
agent gets in a stream of fixed length, so it rewards success and speed at once. In the summary it
counts every success over all streams' steps; in a context bin, the successes whose goal was reached
within the bin's steps (so it rises along a stream for an agent that learns its scene).

``paired_comparison`` compares two runs on the same scenes: the difference and ratio of each figure
with a bootstrap CI that resamples the same environments in both runs, so the scene-to-scene spread
that both runs share cancels.
"""

from __future__ import annotations

import math

import numpy as np

from con_bench.errors import InvalidInput

METRICS = ("success_rate", "steps_to_goal", "spl")
GOALS_RATE = "goals_per_1000_steps"
# Figures added to the scorer after results files were first written: a file made before a figure
# existed lacks it and is still what its task records score to (con_bench.leaderboard.board).
LATER_FIGURES = (GOALS_RATE,)
DEFAULT_CONTEXT_BIN = 500
REVISIT_GROUPS = 5  # 0, 1, 2, 3 and "4 or more" earlier visits
BOOTSTRAP_SAMPLES = 1000
BOOTSTRAP_SEED = 0


def task_spl(success: bool, shortest: int, steps: int) -> float:
    if not success:
        return 0.0
    return shortest / max(shortest, steps, 1)


def prior_visits(tasks: list[dict]) -> list[int]:
    """For each task, how many earlier tasks of the same stream reached the same goal."""
    reached: dict[tuple[int, int], int] = {}
    out = []
    for t in sorted(range(len(tasks)), key=lambda i: (tasks[i]["env_seed"], tasks[i]["task_index"])):
        task = tasks[t]
        key = (task["env_seed"], task["goal"])
        out.append((t, reached.get(key, 0)))
        if task["success"]:
            reached[key] = reached.get(key, 0) + 1
    return [v for _, v in sorted(out)]


def score(
    tasks: list[dict],
    env_seeds: list[int],
    stream_steps: int,
    context_bin: int = DEFAULT_CONTEXT_BIN,
    confidence: float = 0.95,
) -> dict:
    """Summary and curves of a list of task records from streams over ``env_seeds``."""
    if context_bin < 1:
        raise InvalidInput(f"context_bin must be >= 1, got {context_bin}")
    env_index = {seed: i for i, seed in enumerate(env_seeds)}
    unknown = {t["env_seed"] for t in tasks} - set(env_index)
    if unknown:
        raise InvalidInput(f"task records name env seeds not in the run: {sorted(unknown)[:5]}")
    visits = prior_visits(tasks)
    done = [i for i, t in enumerate(tasks) if not t["cut_off"]]
    arrays = {
        "env": np.array([env_index[tasks[i]["env_seed"]] for i in done], dtype=np.int64),
        "success": np.array([float(tasks[i]["success"]) for i in done]),
        "steps": np.array([float(tasks[i]["steps"]) for i in done]),
        "spl": np.array(
            [task_spl(tasks[i]["success"], tasks[i]["shortest_path_length"], tasks[i]["steps"]) for i in done]
        ),
        "start": np.array([tasks[i]["start_step"] for i in done], dtype=np.int64),
        "reached": np.array([tasks[i]["start_step"] + tasks[i]["steps"] for i in done], dtype=np.int64),
        "visits": np.array([visits[i] for i in done], dtype=np.int64),
    }
    n_envs = len(env_seeds)
    everything = np.ones(len(done), dtype=bool)
    summary = _aggregate(arrays, everything, n_envs, confidence)
    summary[GOALS_RATE] = _goals_rate(arrays, arrays["success"] > 0, n_envs, stream_steps, confidence)
    summary["cut_off_tasks"] = len(tasks) - len(done)
    summary["environments"] = n_envs

    context = []
    for start in range(0, stream_steps, context_bin):
        end = min(start + context_bin, stream_steps)
        mask = (arrays["start"] >= start) & (arrays["start"] < start + context_bin)
        # a goal reached on the bin's last step ends at step ``end``: it belongs to this bin
        reached = (arrays["success"] > 0) & (arrays["reached"] > start) & (arrays["reached"] <= end)
        context.append(
            {
                "start": start,
                "end": end,
                **_aggregate(arrays, mask, n_envs, confidence),
                GOALS_RATE: _goals_rate(arrays, reached, n_envs, end - start, confidence),
            }
        )
    revisit = []
    for k in range(REVISIT_GROUPS):
        last = k == REVISIT_GROUPS - 1
        mask = arrays["visits"] >= k if last else arrays["visits"] == k
        revisit.append({"prior_visits": k, "or_more": last, **_aggregate(arrays, mask, n_envs, confidence)})
    return {
        "summary": summary,
        "curves": {"context_bin": context_bin, "by_context": context, "by_prior_visits": revisit},
    }


def _resample(n_envs: int) -> np.ndarray:
    """The bootstrap's draws of environments, the same for every figure (so paired figures pair)."""
    rng = np.random.default_rng(BOOTSTRAP_SEED)
    return rng.integers(n_envs, size=(BOOTSTRAP_SAMPLES, n_envs)) if n_envs else np.zeros((0, 0), dtype=int)


def bootstrap_interval(boot: np.ndarray, confidence: float) -> list[float]:
    tail = (1 - confidence) / 2 * 100
    low, high = np.percentile(boot, [tail, 100 - tail])
    return [_clean(low), _clean(high)]


def _goals_rate(arrays: dict, reached: np.ndarray, n_envs: int, steps: int, confidence: float) -> dict:
    """Goals reached per 1000 steps: the ``reached`` tasks over ``steps`` steps of every stream."""
    if n_envs == 0 or steps <= 0:
        return {"value": None, "ci": None}
    per_env = np.bincount(arrays["env"][reached], minlength=n_envs).astype(float)
    scale = 1000.0 / (n_envs * steps)
    boot = per_env[_resample(n_envs)].sum(axis=1) * scale
    return {"value": _clean(per_env.sum() * scale), "ci": bootstrap_interval(boot, confidence)}


def _aggregate(arrays: dict, mask: np.ndarray, n_envs: int, confidence: float) -> dict:
    env = arrays["env"][mask]
    counts = np.bincount(env, minlength=n_envs).astype(float)
    out: dict = {"tasks": int(counts.sum())}
    resample = _resample(n_envs)
    resampled_counts = counts[resample].sum(axis=1)
    for metric, key in zip(METRICS, ("success", "steps", "spl")):
        if counts.sum() == 0:
            out[metric] = {"value": None, "ci": None}
            continue
        sums = np.bincount(env, weights=arrays[key][mask], minlength=n_envs)
        value = sums.sum() / counts.sum()
        with np.errstate(invalid="ignore", divide="ignore"):
            boot = sums[resample].sum(axis=1) / resampled_counts
        boot = boot[np.isfinite(boot)]
        out[metric] = {"value": _clean(value), "ci": bootstrap_interval(boot, confidence)}
    return out


PAIRED_FIGURES = (*METRICS, GOALS_RATE)


def paired_comparison(
    reference: list[dict],
    other: list[dict],
    env_seeds: list[int],
    stream_steps: int,
    confidence: float = 0.95,
) -> dict:
    """``other`` against ``reference``, two runs' task records on the same ``env_seeds``: per figure
    (``PAIRED_FIGURES``) both values, ``difference`` (other - reference) and ``ratio`` (other /
    reference), each with a bootstrap CI that draws the same environments for both runs."""
    for name, tasks in (("reference", reference), ("other", other)):
        unknown = {t["env_seed"] for t in tasks} - set(env_seeds)
        if unknown:
            raise InvalidInput(f"the {name} run's task records name env seeds not in the run: {sorted(unknown)[:5]}")
    n_envs = len(env_seeds)
    if n_envs == 0:
        raise InvalidInput("a paired comparison needs at least one environment")
    per_env = [per_env_sums(tasks, env_seeds, stream_steps) for tasks in (reference, other)]
    resample = _resample(n_envs)
    out = {"environments": n_envs}
    for figure_name in PAIRED_FIGURES:
        values, boots = [], []
        for sums, counts in (run[figure_name] for run in per_env):
            with np.errstate(invalid="ignore", divide="ignore"):
                values.append(sums.sum() / counts.sum() if counts.sum() else np.nan)
                boots.append(sums[resample].sum(axis=1) / counts[resample].sum(axis=1))
        with np.errstate(invalid="ignore", divide="ignore"):
            difference = (values[1] - values[0], boots[1] - boots[0])
            ratio = (values[1] / values[0] if values[0] else np.nan, boots[1] / boots[0])
        entry = {"reference": _maybe(values[0]), "other": _maybe(values[1])}
        for label, (value, boot) in (("difference", difference), ("ratio", ratio)):
            boot = boot[np.isfinite(boot)]
            ok = np.isfinite(value) and len(boot)
            entry[label] = (
                {"value": _clean(value), "ci": bootstrap_interval(boot, confidence)}
                if ok
                else {"value": None, "ci": None}
            )
        out[figure_name] = entry
    return out


def per_env_sums(tasks: list[dict], env_seeds: list[int], stream_steps: int) -> dict:
    """Per figure, each environment's (numerator, denominator): a figure over several environments is
    their sums' ratio, as the scorer pools tasks."""
    index = {seed: i for i, seed in enumerate(env_seeds)}
    n = len(env_seeds)
    done = [t for t in tasks if not t["cut_off"]]
    env = np.array([index[t["env_seed"]] for t in done], dtype=np.int64)
    counts = np.bincount(env, minlength=n).astype(float)
    success = np.array([float(t["success"]) for t in done])
    values = {
        "success_rate": success,
        "steps_to_goal": np.array([float(t["steps"]) for t in done]),
        "spl": np.array([task_spl(t["success"], t["shortest_path_length"], t["steps"]) for t in done]),
    }
    out = {m: (np.bincount(env, weights=v, minlength=n), counts) for m, v in values.items()}
    out[GOALS_RATE] = (np.bincount(env, weights=success, minlength=n) * 1000.0, np.full(n, float(stream_steps)))
    return out


def _maybe(x: float) -> float | None:
    return None if not np.isfinite(x) else _clean(x)


def _clean(x: float) -> float:
    """Round away float noise so results files are stable and readable."""
    x = float(x)
    return x if math.isnan(x) else round(x, 6)
