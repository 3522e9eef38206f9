"""Steps to goal by how long ago the goal was last in view when its task began.

A stream's tasks mostly ask for goals the agent has already seen: how long it takes to reach one
then, against how long ago it was in view, tells a short-range skill (reaching a landmark seen a
few steps ago) from long memory (one seen hundreds of steps ago). The input is any dataset made with
``con-bench generate --perception-labels`` (its ``goal_visible`` says what was in view at each step),
whether the expert drove it or a model did (``--behaviour-agent``):

    con-bench generate --env ConMaze-v0 --n-envs 16 --traj-len 2000 --seed-offset 5000 --perception-labels \\
        --behaviour-agent agents/statelinformer_perception_map.py --workers 1 --out runs/own-rollouts
    python benchmarks/goal_recency.py data/maze-labelled runs/own-rollouts --trajectories 16 [--out FILE.json]

For each folder and each bin of "last in view N steps before the task began" (0: in view at its first
step), it prints the tasks reached, their mean and median steps, and the tasks whose goal had not
been in view before they began (steps until it first came into view, and after). Tasks still running
when the trajectory ended are left out.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

from con_bench.errors import InvalidInput
from con_bench.files import write_json_atomic
from con_bench.training.datasets import load_trajectory, read_manifest

BINS = ((0, 0), (1, 16), (17, 64), (65, 256), (257, 1000), (1001, None))
ARRAYS = ("goals", "task_index", "task_success", "goal_visible")


def task_records(data: dict[str, np.ndarray]) -> list[dict]:
    """One record per reached task of one trajectory: its steps, and how many steps before its first
    step its goal was last in view (0: in view then; None: never before), or, for a goal not seen
    before, how many of its steps passed before it came into view."""
    task, goals, visible, success = (
        data["task_index"],
        data["goals"].astype(np.int64),
        data["goal_visible"],
        data["task_success"],
    )
    last_seen = np.full(visible.shape[1], -1, dtype=np.int64)  # the last step each goal was in view
    bounds = np.r_[0, np.flatnonzero(np.diff(task)) + 1, len(task)]
    records = []
    for start, end in zip(bounds[:-1], bounds[1:]):
        goal = goals[start]
        in_view = np.flatnonzero(visible[start:end, goal])
        if visible[start, goal]:
            since = 0
        elif last_seen[goal] >= 0:
            since = int(start - last_seen[goal])
        else:
            since = None
        if end < len(task) and success[end - 1]:
            looking = None if since is not None else int(in_view[0]) if len(in_view) else int(end - start)
            records.append({"steps": int(end - start), "last_in_view": since, "steps_until_in_view": looking})
        seen_now = np.flatnonzero(visible[start:end].any(axis=0))
        for other in seen_now:
            last_seen[other] = start + np.flatnonzero(visible[start:end, other])[-1]
    return records


def summary(records: list[dict]) -> dict:
    def figures(steps: list[int]) -> dict:
        return {"tasks": len(steps), "mean_steps": float(np.mean(steps)), "median_steps": float(np.median(steps))}

    bins = []
    for low, high in BINS:
        steps = [
            r["steps"]
            for r in records
            if r["last_in_view"] is not None
            and low <= r["last_in_view"]
            and (high is None or r["last_in_view"] <= high)
        ]
        if steps:
            bins.append({"last_in_view": [low, high], **figures(steps)})
    unseen = [r for r in records if r["last_in_view"] is None]
    result = {"tasks": len(records), "by_last_in_view": bins}
    if unseen:
        result["not_seen_before"] = {
            **figures([r["steps"] for r in unseen]),
            "mean_steps_until_in_view": float(np.mean([r["steps_until_in_view"] for r in unseen])),
        }
    return result


def folder_records(folder: Path, trajectories: int | None) -> list[dict]:
    manifest = read_manifest(folder)
    if "goal_visible" not in manifest.get("arrays", ()):
        raise InvalidInput(f"{folder} has no goal_visible array: make it with con-bench generate --perception-labels")
    records = []
    for record in manifest["trajectories"][:trajectories]:
        records += task_records(load_trajectory(folder, record, ARRAYS))
    return records


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("folders", nargs="+", type=Path, help="datasets made with --perception-labels")
    parser.add_argument("--trajectories", type=int, default=None, help="the first N trajectories of each (all)")
    parser.add_argument("--out", type=Path, default=None, help="write the figures as JSON")
    args = parser.parse_args()
    if args.trajectories is not None and args.trajectories < 1:
        parser.error(f"--trajectories must be at least 1, got {args.trajectories}")
    results = {}
    try:
        for folder in args.folders:
            results[str(folder)] = summary(folder_records(folder, args.trajectories))
    except InvalidInput as error:
        print(f"error: {error}", file=sys.stderr)
        return 2
    for folder, result in results.items():
        print(f"{folder}: {result['tasks']} reached tasks")
        for row in result["by_last_in_view"]:
            low, high = row["last_in_view"]
            span = f"{low}" if low == high else f"{low}-{high}" if high is not None else f"{low}+"
            print(
                f"  goal last in view {span:>9} steps before: {row['tasks']:5d} tasks, "
                f"steps {row['mean_steps']:6.1f} (median {row['median_steps']:5.1f})"
            )
        unseen = result.get("not_seen_before")
        if unseen:
            print(
                f"  goal not in view before:        {unseen['tasks']:5d} tasks, steps {unseen['mean_steps']:6.1f} "
                f"(median {unseen['median_steps']:5.1f}), {unseen['mean_steps_until_in_view']:.1f} of them"
                " until in view"
            )
    if args.out:
        write_json_atomic(args.out, results)
    return 0


if __name__ == "__main__":
    sys.exit(main())
