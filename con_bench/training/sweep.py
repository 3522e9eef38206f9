"""``con-bench sweep``: train several recipes and score each on the ``val`` split, in one table.

A recipe is chosen on ``val`` scenes, never on the test scenes the board reports. The sweep file
(JSON) names a base recipe, the runs that change it, and the val protocol:

    {
      "base": {"data": "data/room", "model": "statelinformer", "max_frames": 500000},
      "runs": {
        "lr1e-3": {},
        "lr3e-4": {"lr": 3e-4},
        "segment256": {"segment_len": 256},
        "perception": {"image_encoder": "runs/room-perception/encoder.pt"}
      },
      "val": {"n_envs": 16, "steps": 3000, "workers": 2}
    }

``base`` and each run's changes are ``TrainConfig`` fields (``out`` is the sweep's); ``val`` takes
the ``Protocol`` fields ``n_envs``, ``steps``, ``task_max_steps`` (left out: the env's official
values; the split is always ``val``) and ``workers``. Under ``--out``, run NAME trains in
``NAME/model`` and is scored in ``NAME/val``; each stage resumes with the same command (training from
its ``latest.pt``, the evaluation from its journal) and is marked ``done.json`` when finished, so a
killed sweep loses at most a checkpoint interval. ``sweep.md`` then holds the runs' val figures (SR,
steps to goal, SPL, goals per 1000 steps, with 95% CIs), each run paired against the first over the
same val scenes, and each run's training figures; ``sweep.json`` the same as data.
"""

from __future__ import annotations

import json
from dataclasses import asdict, fields, replace
from pathlib import Path

from con_bench.envs.splits import Protocol
from con_bench.errors import InvalidInput
from con_bench.files import check_output_folder, holding_output_folder, read_json, write_bytes_atomic, write_json_atomic
from con_bench.training.datasets import read_manifest
from con_bench.training.imitation import TrainConfig, folders, train

DONE = "done.json"
VAL_FIELDS = ("n_envs", "steps", "task_max_steps")


class SweepError(InvalidInput):
    """A sweep file that is malformed or names unknown fields; the message says where."""


def read_sweep(path: str | Path) -> dict:
    """The sweep file at ``path``, checked: its runs' recipes as TrainConfigs (without ``out``)."""
    spec = read_json(path, "sweep file", SweepError)
    if not isinstance(spec, dict) or not isinstance(spec.get("runs"), dict) or not spec["runs"]:
        raise SweepError(f"sweep file {path}: needs 'runs', an object of run name -> TrainConfig changes")
    unknown = set(spec) - {"base", "runs", "val"}
    if unknown:
        raise SweepError(f"sweep file {path}: unknown keys {sorted(unknown)} (base, runs, val)")
    known = {f.name for f in fields(TrainConfig)} - {"out"}
    base = spec.get("base", {})
    recipes = {}
    for name, changes in spec["runs"].items():
        if not isinstance(changes, dict) or not name or Path(name).name != name:
            raise SweepError(f"sweep file {path}: run {name!r} must be a plain folder name with an object of changes")
        bad = (set(base) | set(changes)) - known
        if bad:
            raise SweepError(f"sweep file {path}: run {name!r}: unknown TrainConfig fields {sorted(bad)}")
        recipe = TrainConfig(**{**base, **changes})
        try:
            recipe.check()
        except ValueError as error:
            raise SweepError(f"sweep file {path}: run {name!r}: {error}") from None
        recipes[name] = (recipe, changes)
    val = spec.get("val", {})
    bad = set(val) - {*VAL_FIELDS, "workers"}
    if bad:
        raise SweepError(f"sweep file {path}: 'val' takes {', '.join((*VAL_FIELDS, 'workers'))}, not {sorted(bad)}")
    return {"recipes": recipes, "val": val}


def _done(folder: Path) -> dict | None:
    return read_json(folder / DONE, "stage record") if (folder / DONE).is_file() else None


def _train_stage(name: str, recipe: TrainConfig, out: Path, show: bool) -> None:
    config = replace(recipe, out=str(out))
    wanted = json.loads(json.dumps(asdict(config)))  # as done.json holds it
    if (done := _done(out)) is not None:
        if done["config"] != wanted:
            raise SweepError(
                f"run {name!r} was trained with another recipe than the sweep file's now ({out}); "
                "give the changed run a new name, or use another --out"
            )
        return
    train(config, resume=(out / "latest.pt").is_file(), show_progress=show)
    write_json_atomic(out / DONE, {"config": wanted})


def _val_stage(agent: Path, env_id: str, val: dict, out: Path, show: bool) -> dict:
    from con_bench.evaluation.evaluator import EvalSettings, evaluate
    from con_bench.evaluation.results import load_results

    if _done(out) is None:
        protocol = Protocol(env_id, "val", *(val.get(k) for k in VAL_FIELDS), 0)
        evaluate(EvalSettings(agent, protocol, out, workers=val.get("workers", 1)), show_progress=show)
        write_json_atomic(out / DONE, {"agent": str(agent)})
    return load_results(out / "results.json")


def _training_figures(model_dir: Path) -> dict:
    from con_bench.training.cards import last_rows

    return last_rows(model_dir / "metrics.csv")


@holding_output_folder(lambda spec_path, out, *args, **kwargs: out)
def sweep(spec_path: str | Path, out: str | Path, show_progress: bool = True) -> dict:
    """Run (or resume) the sweep in ``spec_path`` under ``out``; returns what ``sweep.json`` holds."""
    from con_bench.evaluation.report import paired_table, results_table

    spec = read_sweep(spec_path)
    out = check_output_folder(out)
    out.mkdir(parents=True, exist_ok=True)
    write_bytes_atomic(out / "sweep_spec.json", Path(spec_path).read_bytes())  # what the table was made from
    runs, names, rows = [], [], []
    for name, (recipe, changes) in spec["recipes"].items():
        model_dir = out / name / "model"
        _train_stage(name, recipe, model_dir, show_progress)
        env_id = read_manifest(folders(recipe.data)[0], check_shards=False)["env_id"]
        results = _val_stage(model_dir / "agent.py", env_id, spec["val"], out / name / "val", show_progress)
        runs.append({**results, "agent": {**results["agent"], "name": name}})  # the tables name rows by run
        names.append(name)
        rows.append({"run": name, "changes": changes, "val": results["summary"], **_training_figures(model_dir)})
    labels = [f"{out / n / 'val'}" for n in names]
    text = [
        f"# Sweep {Path(spec_path).name}: val figures",
        "",
        "```",
        results_table(runs, labels),
        "```",
    ]
    if len(runs) > 1:
        text += ["", f"Each run against {names[0]}, paired over the same val scenes:", "", "```"]
        text += [paired_table(runs, labels), "```"]
    text += [
        "",
        "| run | changes | last 100 steps: loss | label accuracy | training wall time |",
        "|---|---|---|---|---|",
    ]
    for row in rows:
        changes = ", ".join(f"{k}={v}" for k, v in row["changes"].items()) or "(base)"
        text.append(
            f"| {row['run']} | {changes} | {row['loss']:.4f} | {row['label_accuracy']:.4f} | "
            f"{row['wall_seconds'] / 60:.1f} min |"
        )
    write_bytes_atomic(out / "sweep.md", ("\n".join(text) + "\n").encode())
    table = {"spec": json.loads(Path(spec_path).read_text()), "runs": rows}
    write_json_atomic(out / "sweep.json", table)
    return table
