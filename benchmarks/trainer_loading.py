"""How long the trainer takes to load one ConRoom trajectory into its cache (read, SHA-256 check,
inflate, downscale to the model's 128x73), inflating with zlib and with ISA-L, in one run.

    python benchmarks/trainer_loading.py --data data/room --loads 9

Prints the median seconds per trajectory of each and the ratio. Nothing else should run meanwhile:
the figures are CPU-bound, and a trajectory read the first time also waits on the disk.
"""

from __future__ import annotations

import argparse
import statistics
import time
from pathlib import Path

import con_bench.training.datasets as datasets
from con_bench.training.datasets import read_manifest
from con_bench.training.imitation import TrajectoryStore, dataset_sources


def time_loads(directory: Path, records: list[dict], indices: list[int]) -> float:
    store = TrajectoryStore(dataset_sources(directory, records), capacity=1, input_size=(73, 128))
    store.get(indices[0])  # the process's first large allocations cost more: not counted
    seconds = []
    for index in indices[1:]:
        start = time.perf_counter()
        store.get(index)
        seconds.append(time.perf_counter() - start)
    return statistics.median(seconds)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--data", default="data/room", help="a ConRoom-v0 dataset folder")
    parser.add_argument(
        "--loads", type=int, default=9, help="trajectories loaded per inflater (the first is not timed)"
    )
    args = parser.parse_args()
    directory = Path(args.data)
    records = read_manifest(directory)["trajectories"]
    isal = datasets.isal_zlib
    if isal is None:
        raise SystemExit("isal is not installed: pip install isal (or the models extra)")
    results = {}
    for round_ in range(2):  # interleaved, so both meet the same machine
        for name, inflater in (("zlib (baseline)", None), ("ISA-L (default)", isal)):
            datasets.isal_zlib = inflater
            first = (2 * round_ + (inflater is not None)) * args.loads
            indices = [(first + i) % len(records) for i in range(args.loads)]
            results.setdefault(name, []).append(time_loads(directory, records, indices))
    datasets.isal_zlib = isal
    baseline = statistics.median(results["zlib (baseline)"])
    print(f"{'inflater':18s} {'s / trajectory':>15s} {'speed-up':>9s}")
    for name, runs in results.items():
        seconds = statistics.median(runs)
        print(f"{name:18s} {seconds:15.2f} {baseline / seconds:8.2f}x")


if __name__ == "__main__":
    main()
