"""Probe what the StateLinFormers' memory holds, and how much memory their training labels ask for.

(con_bench/analysis/memory_probe.py says how.) For each agent file: runs ``--n-envs`` held-out ConMaze-v0
streams (``val`` split by default), keeps the memory state at every task start, and prints per
layer the linear probes' balanced accuracy for "the goal's landmark was seen earlier" (chance 0.5)
and "where it lies relative to the agent" (4 directions, chance 0.25), beside the majority-class
accuracy, and the agent's agreement with the perfect-recall expert on goals seen before vs not.
With ``--labels N``: how far back the information lies that the labels of N training-split
trajectories (the dataset's behaviour policy, as ``con-bench generate``) need. Writes
OUT/probe.json and OUT/<agent>.npz (the recording; the figures are recomputed from it).

    python benchmarks/memory_probe.py agents/statelinformer.py agents/statelinformer_stateless.py \\
        [--split val] [--n-envs 16] [--steps 5000] [--labels 40 --traj-len 2000] [--out runs/probe]
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

from con_bench.agent import load_agent
from con_bench.analysis.memory_probe import ProbeRecording, label_memory_needs, probe_figures, record_probe_run
from con_bench.api import make_protocol
from con_bench.envs.splits import Protocol
from con_bench.evaluation.evaluator import agent_spec
from con_bench.files import write_json_atomic

WINDOWS = (0, 16, 64, 256, 1000)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("agents", nargs="*", type=Path)
    parser.add_argument("--split", default="val")
    parser.add_argument("--n-envs", type=int, default=16)
    parser.add_argument("--steps", type=int, default=5000)
    parser.add_argument("--labels", type=int, default=0, help="training trajectories to analyse (0: none)")
    parser.add_argument("--traj-len", type=int, default=2000)
    parser.add_argument("--label-policy", choices=("explorer", "oracle"), default="explorer")
    parser.add_argument("--out", type=Path, default=Path("runs/probe"))
    args = parser.parse_args()
    args.out.mkdir(parents=True, exist_ok=True)
    report_path = args.out / "probe.json"
    report = json.loads(report_path.read_text()) if report_path.is_file() else {}

    protocol = make_protocol("ConMaze-v0", split=args.split, n_envs=args.n_envs, steps=args.steps)
    for path in args.agents:
        name = path.parent.name if path.stem == "agent" else path.stem  # a trainer's run folder holds agent.py
        saved = args.out / f"{name}.npz"
        if saved.is_file():  # the recording is the slow part: keep it, recompute the figures
            recording = ProbeRecording.load(saved)
        else:
            started = time.perf_counter()
            agent = load_agent(path, agent_spec("ConMaze-v0", protocol)).agent
            recording = record_probe_run(agent, protocol.seeds(), protocol.steps, protocol.task_max_steps)
            recording.save(saved)
            print(f"{name}: recorded {len(recording.seen)} task starts in {time.perf_counter() - started:.0f} s")
        figures = probe_figures(recording)
        report[name] = {"protocol": protocol.to_dict(), **figures}
        print_probe(name, figures)

    if args.labels:
        seeds = Protocol("ConMaze-v0", "train", args.labels, args.traj_len, 500, 0).seeds()
        needs = label_memory_needs(seeds, args.traj_len, WINDOWS, args.label_policy)
        report[f"labels ({args.label_policy})"] = {"trajectories": args.labels, "traj_len": args.traj_len, **needs}
        print_labels(needs)
    write_json_atomic(report_path, report)
    print(f"wrote {report_path}")
    return 0


def _pct(value) -> str:
    return "—" if value is None else f"{value:.3f}"


def print_probe(name: str, figures: dict) -> None:
    starts = figures["task_starts"]
    print(f"\n{name}: {starts['total']} task starts, goal seen before at {starts['goal seen']}")
    print("  test-half accuracy of the linear probes (majority-class accuracy; balanced accuracy, chance 0.5 / 0.25)")
    for view in figures["seen"]:
        s, d = figures["seen"][view], figures["direction"][view]
        print(
            f"  {view:10s}  seen: {_pct(s['accuracy'])} ({_pct(s['majority'])}; {_pct(s['balanced_accuracy'])}, "
            f"{s.get('test_minority', 0)} in the smaller class)   direction: {_pct(d['accuracy'])} "
            f"({_pct(d['majority'])}; {_pct(d['balanced_accuracy'])})"
        )
    groups = figures["direction"]["all layers"].get("by_group", {})
    for group, g in groups.items():
        print(
            f"  direction, all layers, landmark last seen {group} steps before: {_pct(g['accuracy'])} "
            f"(majority {_pct(g['majority'])}) over {g['test_samples']} task starts"
        )
    for group, a in figures["agreement"].items():
        print(f"  agreement with the perfect-recall expert, {group}: {_pct(a['agreement'])} over {a['steps']} steps")


def print_labels(needs: dict) -> None:
    print(f"\n{needs['label_policy']} labels of {needs['steps']} training steps: the history they need")
    for w, share in needs["fraction_needing_more_than"].items():
        print(f"  more than {w:>5s} steps back: {share:.3f}")
    print(
        f"  the episodic explorer (memory since the task started) gives the label at {needs['episodic_agreement']:.3f}"
    )


if __name__ == "__main__":
    sys.exit(main())
