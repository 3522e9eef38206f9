"""The text tables ``con-bench`` prints: a rollout's tasks, a run's summary, its curves by context
length and by earlier visits, and the leaderboard's helpers (figures with their intervals, aligned
columns)."""

from __future__ import annotations

import numpy as np

from con_bench.scoring import METRICS, task_spl
from con_bench.streams import TaskRecord

METRIC_LABELS = {"success_rate": "SR", "steps_to_goal": "steps", "spl": "SPL"}


def figure(entry: dict, digits: int) -> str:
    """A scorer figure ``{value, ci}`` as "v [low, high]"; a dash when there is no value."""
    if entry["value"] is None:
        return "—"
    low, high = entry["ci"]
    return f"{entry['value']:.{digits}f} [{low:.{digits}f}, {high:.{digits}f}]"


def aligned(rows: list[list[str]], indent: str = "", rule: bool = False) -> list[str]:
    """Rows of cells as left-aligned columns; ``rule`` puts a dashed line under the header row."""
    widths = [max(len(row[i]) for row in rows) for i in range(len(rows[0]))]
    lines = [indent + "  ".join(cell.ljust(w) for cell, w in zip(row, widths)).rstrip() for row in rows]
    if rule:
        lines.insert(1, indent + "  ".join("-" * w for w in widths))
    return lines


def task_table(records: list[TaskRecord]) -> str:
    lines = [f"{'task':>4}  {'goal':<26} {'start':>6} {'steps':>5} {'shortest':>8}  result"]
    for r in records:
        result = "cut off" if r.cut_off else ("success" if r.success else "timeout")
        lines.append(
            f"{r.task_index:>4}  {r.goal_text:<26} {r.start_step:>6} {r.steps:>5} {r.shortest_path_length:>8}  {result}"
        )
    return "\n".join(lines)


def rollout_summary(records: list[TaskRecord]) -> str:
    done = [r for r in records if not r.cut_off]
    if not done:
        return "no task finished"
    success = np.array([r.success for r in done])
    steps = np.array([r.steps for r in done])
    spl = np.array([task_spl(r.success, r.shortest_path_length, r.steps) for r in done])
    first, later = steps[:1].mean(), steps[9:].mean() if len(steps) > 9 else float("nan")
    return (
        f"{len(done)} tasks finished ({len(records) - len(done)} cut off): success rate {success.mean():.3f}, "
        f"mean steps {steps.mean():.1f}, SPL {spl.mean():.3f}; steps on task 0: {first:.0f}, on tasks 9+: {later:.1f}"
    )


def results_table(runs: list[dict]) -> str:
    """One row per run: the summary metrics with their 95% CIs."""
    rows = [["agent", "env", "SR [95% CI]", "steps to goal [95% CI]", "SPL [95% CI]", "tasks", "notes"]]
    for r in runs:
        s = r["summary"]
        notes = []
        if r["agent"]["privileged"]:
            notes.append("privileged")
        if not r["complete"]:
            notes.append(f"incomplete ({len(r['finished_seeds'])}/{len(r['seeds'])} envs)")
        if not r["official_protocol"]:
            notes.append("unofficial protocol")
        rows.append(
            [
                r["agent"]["name"],
                r["env"]["id"],
                figure(s["success_rate"], 3),
                figure(s["steps_to_goal"], 1),
                figure(s["spl"], 3),
                f"{s['tasks']} (+{s['cut_off_tasks']} cut off)",
                ", ".join(notes),
            ]
        )
    return "\n".join(aligned(rows, rule=True))


def context_table(results: dict) -> str:
    lines = [f"by context length ({results['curves']['context_bin']}-step bins of task start):"]
    for b in results["curves"]["by_context"]:
        cells = "  ".join(f"{METRIC_LABELS[m]} {figure(b[m], 3 if m != 'steps_to_goal' else 1)}" for m in METRICS)
        lines.append(f"  {b['start']:>5}-{b['end']:<5} {b['tasks']:>5} tasks  {cells}")
    return "\n".join(lines)


def revisit_table(results: dict) -> str:
    lines = ["by earlier successful visits to the same goal (revisit gain):"]
    for g in results["curves"]["by_prior_visits"]:
        label = f"{g['prior_visits']}{'+' if g['or_more'] else ''}"
        cells = "  ".join(f"{METRIC_LABELS[m]} {figure(g[m], 3 if m != 'steps_to_goal' else 1)}" for m in METRICS)
        lines.append(f"  {label:>11} {g['tasks']:>5} tasks  {cells}")
    return "\n".join(lines)
