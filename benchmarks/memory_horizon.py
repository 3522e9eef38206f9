"""How far back does an agent remember what it uses? Wipe its memory every N steps and watch.

For each agent file, evaluates the protocol with the memory kept, wiped every N stream steps for
each N of ``--every``, and wiped at every task start (``con-bench evaluate --forget-every N`` /
``--forget-at-task-start``, see con_bench/evaluation/forgetting.py), then prints steps to goal, SPL and SR with
95% CIs against N, and writes OUT/horizon.json, OUT/horizon.md and OUT/horizon.png. The smallest N
at which an agent's figures reach their unwiped values is its memory horizon: it uses nothing older.
Every run keeps its folder under OUT, so a stopped sweep resumes where it stopped.

    python benchmarks/memory_horizon.py agents/statelinformer.py agents/statelinformer_stateless.py \\
        [--every 32,64,128,256,512,1000,2000,4000] [--env ConMaze-v0] [--n-envs 16] [--steps 5000] \\
        [--workers 1] [--out runs/horizon]

The agent must be single-stream or define ``forget(streams)`` (the bundled trained agents do). Each
agent's runs and rows are named by its file's stem, or, for files of the same name (two run folders'
``agent.py``), by as many of the trailing path parts as tell them apart: ``runs/a/stateful/agent.py``
and ``runs/a/stateless/agent.py`` become ``stateful-agent`` and ``stateless-agent``.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from con_bench.api import make_protocol
from con_bench.errors import InvalidInput
from con_bench.evaluation.evaluator import EvalSettings, evaluate
from con_bench.evaluation.forgetting import ForgetSchedule
from con_bench.evaluation.report import figure
from con_bench.files import write_json_atomic

KEPT = "kept"
TASK_START = "task start"


def settings_of(every: list[int], task_start: bool) -> list[tuple[str, ForgetSchedule | None]]:
    settings = [(KEPT, None)] + [(str(n), ForgetSchedule(every=n)) for n in every]
    return settings + ([(TASK_START, ForgetSchedule(at_task_start=True))] if task_start else [])


def agent_names(agents: list[Path]) -> list[str]:
    """Each agent's name in the output: its file's stem, or, where stems collide (two run folders'
    ``agent.py``), as many of its trailing path parts as tell it from the others, joined by "-"."""
    resolved = [a.resolve() for a in agents]
    twice = sorted({str(a) for a, r in zip(agents, resolved) if resolved.count(r) > 1})
    if twice:
        raise InvalidInput(f"agent file given more than once: {', '.join(twice)}")
    names = []
    for agent in agents:
        parts = agent.with_suffix("").parts
        for k in range(1, len(parts) + 1):
            name = "-".join(parts[-k:])
            if sum("-".join(o.with_suffix("").parts[-k:]) == name for o in agents) == 1:
                break
        names.append(name)
    return names


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("agents", nargs="+", type=Path)
    parser.add_argument("--every", default="32,64,128,256,512,1000,2000,4000", help="wipe periods, comma-separated")
    parser.add_argument("--no-task-start", action="store_true", help="skip the wipe at task starts")
    parser.add_argument("--env", default="ConMaze-v0")
    parser.add_argument("--split", default=None, help="default: the official protocol's (test)")
    parser.add_argument("--n-envs", type=int)
    parser.add_argument("--steps", type=int)
    parser.add_argument("--workers", type=int, default=1)
    parser.add_argument("--out", type=Path, default=Path("runs/horizon"))
    args = parser.parse_args()
    every = sorted({int(n) for n in args.every.split(",") if n.strip()})
    protocol = make_protocol(args.env, split=args.split, n_envs=args.n_envs, steps=args.steps)
    sweep = settings_of(every, not args.no_task_start)

    try:
        names = agent_names(args.agents)
    except InvalidInput as e:
        parser.error(str(e))
    rows = []
    for agent, name in zip(args.agents, names):
        for label, schedule in sweep:
            results = evaluate(
                EvalSettings(
                    agent_path=agent,
                    protocol=protocol,
                    out_dir=args.out / name / label.replace(" ", "-"),
                    workers=args.workers,
                    forget=schedule,
                ),
                show_progress=sys.stderr.isatty(),
            )
            s = results["summary"]
            rows.append(
                {
                    "agent": name,
                    "forget": label,
                    "every": None if schedule is None else schedule.every,
                    "success_rate": s["success_rate"],
                    "steps_to_goal": s["steps_to_goal"],
                    "spl": s["spl"],
                    "tasks": s["tasks"],
                }
            )
            print(
                f"{name:32s} forget {label:>10s}: "
                + "  ".join(
                    f"{name} {figure(s[key], digits)}"
                    for name, key, digits in (
                        ("SR", "success_rate", 3),
                        ("steps", "steps_to_goal", 1),
                        ("SPL", "spl", 3),
                    )
                ),
                flush=True,
            )

    args.out.mkdir(parents=True, exist_ok=True)
    write_json_atomic(args.out / "horizon.json", {"protocol": protocol.to_dict(), "rows": rows})
    (args.out / "horizon.md").write_text(markdown_table(rows))
    plot(rows, every, args.out / "horizon.png")
    print(f"\n{markdown_table(rows)}\nwrote {args.out}/horizon.json, horizon.md, horizon.png")
    return 0


def markdown_table(rows: list[dict]) -> str:
    lines = ["| agent | memory wiped | SR | steps to goal | SPL | tasks |", "|---|---|---|---|---|---:|"]
    for r in rows:
        wiped = {KEPT: "never", TASK_START: "at task starts"}.get(r["forget"], f"every {r['forget']} steps")
        lines.append(
            f"| {r['agent']} | {wiped} | {figure(r['success_rate'], 3)} | {figure(r['steps_to_goal'], 1)} "
            f"| {figure(r['spl'], 3)} | {r['tasks']} |"
        )
    return "\n".join(lines) + "\n"


def nan_if_none(x: float | None) -> float:
    return float("nan") if x is None else x


def plot(rows: list[dict], every: list[int], path: Path) -> None:
    from con_bench.evaluation.plots import pyplot, save_figure

    fig, axes = pyplot().subplots(1, 2, figsize=(11, 4))
    for (metric, title), ax in zip((("steps_to_goal", "steps to goal"), ("spl", "SPL")), axes):
        for agent in dict.fromkeys(r["agent"] for r in rows):
            mine = [r for r in rows if r["agent"] == agent]
            periodic = [r for r in mine if r["every"] is not None]
            xs = [r["every"] for r in periodic]
            # a run with no finished task has no figure: a gap in the curve
            values = [nan_if_none(r[metric]["value"]) for r in periodic]
            line = ax.plot(xs, values, marker="o", label=f"{agent}: wiped every N")[0]
            lows = [nan_if_none(r[metric]["ci"][0]) if r[metric].get("ci") else v for r, v in zip(periodic, values)]
            highs = [nan_if_none(r[metric]["ci"][1]) if r[metric].get("ci") else v for r, v in zip(periodic, values)]
            ax.fill_between(xs, lows, highs, color=line.get_color(), alpha=0.15, linewidth=0)
            references = {KEPT: ("--", "never wiped"), TASK_START: (":", "wiped at task starts")}
            for r in mine:
                if r["forget"] in references and r[metric]["value"] is not None:
                    style, what = references[r["forget"]]
                    ax.axhline(
                        r[metric]["value"],
                        color=line.get_color(),
                        linestyle=style,
                        linewidth=1,
                        label=f"{agent}: {what}",
                    )
        ax.set_xscale("log")
        ax.set_xticks(every, [str(n) for n in every])
        ax.set_xticks([], minor=True)  # a log axis labels its minor ticks too, over the wipe periods' labels
        ax.set_xlabel("memory wiped every N steps")
        ax.set_title(title)
    axes[0].legend(fontsize=7)
    fig.tight_layout()
    save_figure(fig, path, dpi=110)


if __name__ == "__main__":
    sys.exit(main())
