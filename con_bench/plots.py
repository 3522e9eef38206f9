"""PNG plots of results: metrics against context length, one line per run, with 95% CI bands."""

from __future__ import annotations

from pathlib import Path

from con_bench.scoring import REVISIT_GROUPS

CONTEXT_PLOTS = (
    ("success_rate", "success rate", "success_vs_context.png"),
    ("steps_to_goal", "steps to goal", "steps_vs_context.png"),
)
REVISIT_PLOT = "steps_vs_prior_visits.png"


def _label(results: dict) -> str:
    agent = results["agent"]
    return agent["name"] + (" (privileged)" if agent["privileged"] else "")


def _line_with_band(ax, x: list, entries: list[dict], metric: str, label: str) -> None:
    points = [(xi, e[metric]) for xi, e in zip(x, entries) if e[metric]["value"] is not None]
    if not points:
        return
    xs = [p[0] for p in points]
    line = ax.plot(xs, [p[1]["value"] for p in points], marker="o", markersize=3, label=label)[0]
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
    fig.savefig(path)
    return path


def plot_runs(runs: list[dict], out_dir: str | Path) -> list[Path]:
    """Write success rate and steps to goal against context length for ``runs`` into ``out_dir``,
    plus steps to goal against earlier visits to the same goal; return the paths written."""
    import matplotlib

    matplotlib.use("Agg")  # files only: never needs a display
    import matplotlib.pyplot as plt

    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    envs = ", ".join(sorted({r["env"]["id"] for r in runs}))
    written = []
    for metric, title, filename in CONTEXT_PLOTS:
        fig, ax = plt.subplots(figsize=(6.4, 4.0), dpi=120)
        for results in runs:
            bins = results["curves"]["by_context"]
            _line_with_band(ax, [(b["start"] + b["end"]) / 2 for b in bins], bins, metric, _label(results))
        ax.set_xlabel("context length (stream step at which the task started)")
        ax.set_ylabel(title)
        if metric == "success_rate":
            ax.set_ylim(-0.02, 1.02)
        ax.set_title(f"{title} vs context length — {envs}")
        written.append(_finish(fig, ax, out_dir / filename))
        plt.close(fig)

    fig, ax = plt.subplots(figsize=(6.4, 4.0), dpi=120)
    for results in runs:
        groups = results["curves"]["by_prior_visits"]
        _line_with_band(ax, [g["prior_visits"] for g in groups], groups, "steps_to_goal", _label(results))
    ax.set_xticks(range(REVISIT_GROUPS), [*map(str, range(REVISIT_GROUPS - 1)), f"{REVISIT_GROUPS - 1}+"])
    ax.set_xlabel("earlier successful visits to the same goal in the stream")
    ax.set_ylabel("steps to goal")
    ax.set_title(f"revisit gain — {envs}")
    written.append(_finish(fig, ax, out_dir / REVISIT_PLOT))
    plt.close(fig)
    return written
