"""The text tables ``con-bench`` prints: a rollout's tasks, a run's summary, its curves by context
length and by earlier visits, and the leaderboard's helpers (figures with their intervals, aligned
columns).

Intervals are printed only for runs of at least ``MIN_CI_ENVIRONMENTS`` environments: the scorer's
bootstrap resamples whole environments, and over fewer it has almost no distinct resamples (over one,
its "interval" is the value itself). Results files keep the scorer's intervals either way.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np

from con_bench.errors import InvalidInput
from con_bench.evaluation.forgetting import ForgetSchedule
from con_bench.evaluation.results import with_current_scores
from con_bench.evaluation.scoring import GOALS_RATE, METRICS, paired_comparison, task_spl
from con_bench.streams.runner import TaskRecord

METRIC_LABELS = {"success_rate": "SR", "steps_to_goal": "steps", "spl": "SPL"}
MIN_CI_ENVIRONMENTS = 5


def figure(entry: dict, digits: int, ci: bool = True) -> str:
    """A scorer figure ``{value, ci}`` as "v [low, high]" (as "v" without ``ci``); a dash when there
    is no value."""
    if entry["value"] is None:
        return "—"
    if not ci:
        return f"{entry['value']:.{digits}f}"
    low, high = entry["ci"]
    return f"{entry['value']:.{digits}f} [{low:.{digits}f}, {high:.{digits}f}]"


def signed_figure(entry: dict, digits: int = 3) -> str:
    """A difference ``{value, ci}`` with its signs, "+v [+low, +high]"; a dash when there is none."""
    if entry["value"] is None:
        return "—"
    low, high = entry["ci"]
    return f"{entry['value']:+.{digits}f} [{low:+.{digits}f}, {high:+.{digits}f}]"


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
    # Early against late tasks, the memory's gain: the late figure only when a 10th task finished.
    late = f", on tasks 9+: {steps[9:].mean():.1f}" if len(steps) > 9 else ""
    return (
        f"{len(done)} tasks finished ({len(records) - len(done)} cut off): success rate {success.mean():.3f}, "
        f"mean steps {steps.mean():.1f}, SPL {spl.mean():.3f}; steps on task 0: {steps[0]:.0f}{late}"
    )


def has_ci(results: dict) -> bool:
    """Whether the run has environments enough for its bootstrap intervals to be printed."""
    return results["summary"]["environments"] >= MIN_CI_ENVIRONMENTS


def _no_ci_note(results: dict) -> str:
    n = results["summary"]["environments"]
    return f"no CI: {n} env{'s' if n != 1 else ''}, CIs need {MIN_CI_ENVIRONMENTS}+"


def run_labels(runs: list[dict], sources: Sequence[str | Path] | None = None) -> list[str]:
    """A label per run: the agent's name, and where names repeat what tells those runs apart (the
    agent file, else its SHA-256, else the results file's folder from ``sources``)."""
    labels = [r["agent"]["name"] for r in runs]
    apart = (
        lambda i: runs[i]["agent"].get("file") or "no file",
        lambda i: "sha256 " + (runs[i]["agent"].get("sha256") or "none")[:10],
        lambda i: str(Path(sources[i]).parent) if sources is not None else f"run {i + 1}",
    )
    for part in apart:
        groups: dict[str, list[int]] = {}
        for i, label in enumerate(labels):
            groups.setdefault(label, []).append(i)
        for group in groups.values():
            if len(group) > 1 and len({part(i) for i in group}) > 1:
                for i in group:
                    labels[i] = f"{labels[i]} ({part(i)})"
    return labels


def check_comparable(runs: list[dict], sources: Sequence[str | Path] | None = None) -> None:
    """Refuse runs of different envs in one table or plot: their figures are on different tasks."""
    envs = {r["env"]["id"] for r in runs}
    if len(envs) > 1:
        names = [str(s) for s in sources] if sources is not None else [f"run {i + 1}" for i in range(len(runs))]
        which = ", ".join(f"{name}: {r['env']['id']}" for name, r in zip(names, runs))
        raise InvalidInput(f"runs of different envs cannot be compared in one table ({which}); compare each env apart")


def results_table(runs: list[dict], sources: Sequence[str | Path] | None = None) -> str:
    """One row per run: the summary metrics with their 95% CIs (none for too few environments).
    ``sources``, the runs' results files, tell apart runs whose agent names and files agree."""
    rows = [
        ["agent", "env", "SR [95% CI]", "steps to goal [95% CI]", "SPL [95% CI]", "goals/1000 steps [95% CI]"]
        + ["tasks", "notes"]
    ]
    for r, label in zip(runs, run_labels(runs, sources)):
        s = with_current_scores(r)["summary"]
        ci = has_ci(r)
        notes = [] if ci else [_no_ci_note(r)]
        if r["agent"]["privileged"]:
            notes.append("privileged")
        if not r["complete"]:
            notes.append(f"incomplete ({len(r['finished_seeds'])}/{len(r['seeds'])} envs)")
        if r["agent"].get("forget"):
            schedule = r["agent"]["forget"]
            notes.append(ForgetSchedule(schedule["every"], schedule["at_task_start"]).describe())
        elif not r["official_protocol"]:
            notes.append("unofficial protocol")
        rows.append(
            [
                label,
                r["env"]["id"],
                figure(s["success_rate"], 3, ci),
                figure(s["steps_to_goal"], 1, ci),
                figure(s["spl"], 3, ci),
                figure(s[GOALS_RATE], 2, ci),
                f"{s['tasks']} (+{s['cut_off_tasks']} cut off)",
                ", ".join(notes),
            ]
        )
    return "\n".join(aligned(rows, rule=True))


def same_scenes(a: dict, b: dict) -> str | None:
    """Why runs ``a`` and ``b`` cannot be paired scene by scene (None when they can: the same env,
    the same finished scenes and the same stream length)."""
    if a["env"]["id"] != b["env"]["id"]:
        return "different envs"
    if sorted(a.get("finished_seeds", a["seeds"])) != sorted(b.get("finished_seeds", b["seeds"])):
        return "different scenes"
    if a["protocol"]["steps"] != b["protocol"]["steps"]:
        return f"streams of {a['protocol']['steps']} and {b['protocol']['steps']} steps"
    return None


def paired_table(runs: list[dict], sources: Sequence[str | Path] | None = None) -> str:
    """Each run against the first, paired over their common scenes: the difference (and, for steps
    to goal, the ratio) of each figure with a bootstrap CI that draws the same scenes for both runs,
    so the spread between scenes, which both runs share, cancels. Runs not on the first one's scenes
    are named, with why: only their own (unpaired) figures compare."""
    labels = run_labels(runs, sources)
    reference = runs[0]
    rows = [
        ["agent", "SR difference [95% CI]", "steps ratio [95% CI]", "steps difference [95% CI]"]
        + ["SPL difference [95% CI]", "goals/1000 steps difference [95% CI]"]
    ]
    unpaired = []
    for r, label in zip(runs[1:], labels[1:]):
        why = same_scenes(reference, r)
        if why is not None:
            unpaired.append(f"{label}: {why}")
            continue
        seeds = reference.get("finished_seeds", reference["seeds"])
        paired = paired_comparison(reference["tasks"], r["tasks"], seeds, reference["protocol"]["steps"])
        rows.append(
            [
                label,
                signed_figure(paired["success_rate"]["difference"], 3),
                figure(paired["steps_to_goal"]["ratio"], 3),
                signed_figure(paired["steps_to_goal"]["difference"], 1),
                signed_figure(paired["spl"]["difference"], 3),
                signed_figure(paired[GOALS_RATE]["difference"], 2),
            ]
        )
    n = len(reference.get("finished_seeds", reference["seeds"]))
    lines = [f"paired against {labels[0]} (each run minus it, over the same {n} scenes):"]
    lines += aligned(rows, indent="  ", rule=True) if len(rows) > 1 else ["  no run is on the same scenes"]
    if unpaired:
        lines.append("not paired (not on the same scenes; compare their own CIs above): " + "; ".join(unpaired))
    return "\n".join(lines)


def _curve_cells(group: dict, ci: bool) -> str:
    cells = [f"{METRIC_LABELS[m]} {figure(group[m], 3 if m != 'steps_to_goal' else 1, ci)}" for m in METRICS]
    if GOALS_RATE in group:
        cells.append(f"goals/1000 steps {figure(group[GOALS_RATE], 2, ci)}")
    return "  ".join(cells)


def _curve_title(title: str, results: dict) -> str:
    return f"{title}:" if has_ci(results) else f"{title} ({_no_ci_note(results)}):"


def context_table(results: dict) -> str:
    lines = [_curve_title(f"by context length ({results['curves']['context_bin']}-step bins of task start)", results)]
    for b in with_current_scores(results)["curves"]["by_context"]:
        cells = _curve_cells(b, has_ci(results))
        lines.append(f"  {b['start']:>5}-{b['end']:<5} {b['tasks']:>5} tasks  {cells}")
    return "\n".join(lines)


def revisit_table(results: dict) -> str:
    lines = [_curve_title("by earlier successful visits to the same goal (revisit gain)", results)]
    for g in results["curves"]["by_prior_visits"]:
        label = f"{g['prior_visits']}{'+' if g['or_more'] else ''}"
        cells = _curve_cells(g, has_ci(results))
        lines.append(f"  {label:>11} {g['tasks']:>5} tasks  {cells}")
    return "\n".join(lines)
