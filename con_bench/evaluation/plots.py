"""PNG plots of results: metrics against context length, one line per run, with 95% CI bands (none
for a run of too few environments, as in the printed tables)."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

from con_bench.evaluation.report import check_comparable, has_ci, run_labels
from con_bench.evaluation.scoring import REVISIT_GROUPS
from con_bench.files import save_atomic

CONTEXT_PLOTS = (
    ("success_rate", "success rate", "success_vs_context.png"),
    ("steps_to_goal", "steps to goal", "steps_vs_context.png"),
)
REVISIT_PLOT = "steps_vs_prior_visits.png"


def pyplot():
    """``matplotlib.pyplot`` on the Agg backend: every con-bench figure is a file, none needs a display.
    Imported on first use, so commands that draw nothing never load matplotlib."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def save_figure(fig, path: str | Path, **savefig_options) -> Path:
    """Write ``fig`` as a PNG at ``path`` (replaced atomically) and close it."""
    save_atomic(path, lambda tmp: fig.savefig(tmp, format="png", **savefig_options))
    pyplot().close(fig)
    return Path(path)


def _labels(runs: list[dict], sources: Sequence[str | Path] | None) -> list[str]:
    return [
        label + (" (privileged)" if r["agent"]["privileged"] else "") + ("" if has_ci(r) else " (no CI)")
        for r, label in zip(runs, run_labels(runs, sources))
    ]


def _line_with_band(ax, x: list, entries: list[dict], metric: str, label: str, band: bool) -> None:
    points = [(xi, e[metric]) for xi, e in zip(x, entries) if e[metric]["value"] is not None]
    if not points:
        return
    xs = [p[0] for p in points]
    line = ax.plot(xs, [p[1]["value"] for p in points], marker="o", markersize=3, label=label)[0]
    if not band:
        return
    ax.fill_between(
        xs,
        [p[1]["ci"][0] for p in points],
        [p[1]["ci"][1] for p in points],
        color=line.get_color(),
        alpha=0.2,
        linewidth=0,
    )


def _finish(fig, ax, path: Path) -> Path:
    ax.grid(alpha=0.3)
    if ax.get_legend_handles_labels()[0]:
        ax.legend(fontsize=8)
    fig.tight_layout()
    return save_figure(fig, path)


def plot_runs(runs: list[dict], out_dir: str | Path, sources: Sequence[str | Path] | None = None) -> list[Path]:
    """Write success rate and steps to goal against context length for ``runs`` (all of one env) into
    ``out_dir``, plus steps to goal against earlier visits to the same goal; return the paths written.
    ``sources``, the runs' results files, tell apart runs whose agent names and files agree."""
    check_comparable(runs, sources)
    plt = pyplot()
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    env_id = runs[0]["env"]["id"]
    labels = _labels(runs, sources)
    written = []
    for metric, title, filename in CONTEXT_PLOTS:
        fig, ax = plt.subplots(figsize=(6.4, 4.0), dpi=120)
        for results, label in zip(runs, labels):
            bins = results["curves"]["by_context"]
            x = [(b["start"] + b["end"]) / 2 for b in bins]
            _line_with_band(ax, x, bins, metric, label, has_ci(results))
        ax.set_xlabel("context length (stream step at which the task started)")
        ax.set_ylabel(title)
        if metric == "success_rate":
            ax.set_ylim(-0.02, 1.02)
        ax.set_title(f"{title} vs context length — {env_id}")
        written.append(_finish(fig, ax, out_dir / filename))

    fig, ax = plt.subplots(figsize=(6.4, 4.0), dpi=120)
    for results, label in zip(runs, labels):
        groups = results["curves"]["by_prior_visits"]
        x = [g["prior_visits"] for g in groups]
        _line_with_band(ax, x, groups, "steps_to_goal", label, has_ci(results))
    ax.set_xticks(range(REVISIT_GROUPS), [*map(str, range(REVISIT_GROUPS - 1)), f"{REVISIT_GROUPS - 1}+"])
    ax.set_xlabel("earlier successful visits to the same goal in the stream")
    ax.set_ylabel("steps to goal")
    ax.set_title(f"revisit gain — {env_id}")
    written.append(_finish(fig, ax, out_dir / REVISIT_PLOT))
    return written
