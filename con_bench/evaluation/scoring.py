"""The con-bench scorer: one module used by evaluate, compare and submit.

Per task (a record of ``evaluate``): success, steps (actions taken; a timeout counts the cap, as in
the paper) and SPL = success * shortest / max(shortest, steps). Tasks cut off by the end of a stream
are excluded and counted apart. Summary figures pool all completed tasks; their 95% confidence
intervals come from a bootstrap over environments (whole streams are resampled, since tasks in one
stream share a scene and a memory). Curves group tasks by the stream step at which they started
(the paper's in-context-learning curve) and by how often the same goal had already been reached in
the stream (revisit gain).
"""

from __future__ import annotations

import math

import numpy as np

METRICS = ("success_rate", "steps_to_goal", "spl")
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
        raise ValueError(f"context_bin must be >= 1, got {context_bin}")
    env_index = {seed: i for i, seed in enumerate(env_seeds)}
    unknown = {t["env_seed"] for t in tasks} - set(env_index)
    if unknown:
        raise ValueError(f"task records name env seeds not in the run: {sorted(unknown)[:5]}")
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
        "visits": np.array([visits[i] for i in done], dtype=np.int64),
    }
    n_envs = len(env_seeds)
    summary = _aggregate(arrays, np.ones(len(done), dtype=bool), n_envs, confidence)
    summary["cut_off_tasks"] = len(tasks) - len(done)
    summary["environments"] = n_envs

    context = []
    for start in range(0, stream_steps, context_bin):
        mask = (arrays["start"] >= start) & (arrays["start"] < start + context_bin)
        context.append(
            {
                "start": start,
                "end": min(start + context_bin, stream_steps),
                **_aggregate(arrays, mask, n_envs, confidence),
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


def _aggregate(arrays: dict, mask: np.ndarray, n_envs: int, confidence: float) -> dict:
    env = arrays["env"][mask]
    counts = np.bincount(env, minlength=n_envs).astype(float)
    out: dict = {"tasks": int(counts.sum())}
    rng = np.random.default_rng(BOOTSTRAP_SEED)
    resample = rng.integers(n_envs, size=(BOOTSTRAP_SAMPLES, n_envs)) if n_envs else np.zeros((0, 0), dtype=int)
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
        tail = (1 - confidence) / 2 * 100
        low, high = np.percentile(boot, [tail, 100 - tail])
        out[metric] = {"value": _clean(value), "ci": [_clean(low), _clean(high)]}
    return out


def _clean(x: float) -> float:
    """Round away float noise so results files are stable and readable."""
    x = float(x)
    return x if math.isnan(x) else round(x, 6)
