"""``con-bench export-minari``: a ``con-bench generate`` dataset as a local Minari dataset."""

from __future__ import annotations

import argparse


def add_parser(commands: argparse._SubParsersAction) -> None:
    from con_bench.training.minari_export import MINARI_ID_HELP

    export = commands.add_parser("export-minari", help="write a con-bench generate dataset as a local Minari dataset")
    export.add_argument("data", help="the dataset folder (with manifest.json)")
    export.add_argument("--dataset-id", required=True, help=MINARI_ID_HELP)
    export.add_argument("--minari-dir", help="Minari root (default $MINARI_DATASETS_PATH or ~/.minari/datasets)")
    export.set_defaults(run=_export_minari)


def _export_minari(args: argparse.Namespace) -> int:
    from con_bench.training.minari_export import export_minari

    path = export_minari(args.data, args.dataset_id, args.minari_dir)
    print(f"wrote Minari dataset {args.dataset_id!r} at {path}; load it with minari.load_dataset({args.dataset_id!r})")
    return 0
