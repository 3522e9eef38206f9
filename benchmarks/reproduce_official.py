"""Re-run every committed leaderboard entry and compare its task records with the stored results file.

A change to an env, a renderer, the stream runner or an agent's model code must leave every official
results file reproducible task for task on the platform that made it. This script finds each entry's
agent file in ``agents/`` by its SHA-256, re-runs the entry's protocol with ``con-bench evaluate``'s
code, and prints, per entry, how many task records are identical. Exit status 1 if any differs.

    python benchmarks/reproduce_official.py [--workers 2] [--env ConMaze-v0] [--out runs/reproduce] [--isolate]

With ``--isolate`` each agent file runs in its own confined process, as ``con-bench verify`` runs it.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

from con_bench.envs.splits import Protocol
from con_bench.evaluation.evaluator import DEFAULT_BATCH_SIZE, EvalSettings, evaluate
from con_bench.evaluation.isolation import Isolation
from con_bench.files import file_sha256

REPO = Path(__file__).resolve().parent.parent


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--env", help="only this env's entries")
    parser.add_argument("--out", default="runs/reproduce", help="run folders (resumable)")
    parser.add_argument("--isolate", action="store_true", help="run each agent in its own confined process")
    args = parser.parse_args()

    board = json.loads((REPO / "leaderboard" / "leaderboard.json").read_text())
    agents = {file_sha256(path): path for path in (REPO / "agents").glob("*.py")}
    failures = 0
    for entry in board["entries"]:
        if args.env and entry["env_id"] != args.env:
            continue
        stored = json.loads((REPO / "leaderboard" / entry["results_file"]).read_text())
        agent = agents.get(entry["agent_sha256"])
        label = f"{entry['env_id']} {entry['name']}"
        if agent is None:
            print(f"{label}: no agent file in agents/ has SHA-256 {entry['agent_sha256'][:12]}...")
            failures += 1
            continue
        started = time.perf_counter()
        again = evaluate(
            EvalSettings(
                agent_path=agent,
                protocol=Protocol(**stored["protocol"]),
                out_dir=Path(args.out) / entry["results_sha256"][:16],
                workers=args.workers,
                batch_size=stored["agent"].get("batch_size") or DEFAULT_BATCH_SIZE,
                isolation=Isolation() if args.isolate else None,
            ),
            show_progress=False,
        )
        same = sum(a == b for a, b in zip(again["tasks"], stored["tasks"]))
        identical = again["tasks"] == stored["tasks"]
        failures += not identical
        print(
            f"{label} ({agent.name}): {same}/{len(stored['tasks'])} task records identical"
            f"{'' if identical else ' -- DIFFERENT'} ({time.perf_counter() - started:.0f} s)",
            flush=True,
        )
    print("all identical" if not failures else f"{failures} entries differ or could not be re-run")
    return 1 if failures else 0


if __name__ == "__main__":
    sys.exit(main())
