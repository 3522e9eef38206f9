"""con-bench sweep: recipes trained and scored on val, resumable, refused when changed under the same name."""

import json
from pathlib import Path

import pytest

from con_bench.cli import main
from con_bench.training.datasets import GenerateSettings, generate
from con_bench.training.sweep import SweepError, read_sweep, sweep


@pytest.fixture(scope="module")
def spec(tmp_path_factory):
    root = tmp_path_factory.mktemp("sweep")
    generate(GenerateSettings("ConMaze-v0", root / "data", n_envs=2, traj_len=120), show_progress=False)
    spec = {
        "base": {"data": str(root / "data"), "epochs": 1, "segment_len": 40, "batch_size": 2},
        "runs": {"base": {}, "slower": {"lr": 3e-4}},
        "val": {"n_envs": 2, "steps": 100, "task_max_steps": 40},
    }
    path = root / "sweep.json"
    path.write_text(json.dumps(spec))
    return path


def test_a_sweep_trains_and_scores_each_run_on_val_and_resumes_as_a_no_op(spec, tmp_path, capsys):
    out = tmp_path / "out"
    assert main(["sweep", str(spec), "--out", str(out)]) == 0
    printed = capsys.readouterr().out
    assert "slower" in printed and "paired over the same val scenes" in printed and "lr=0.0003" in printed
    rows = [line.split()[0] for line in printed.split("```")[1].strip().splitlines()[2:]]
    assert rows == ["base", "slower"]  # the val table names each row by its run
    table = json.loads((out / "sweep.json").read_text())
    assert [r["run"] for r in table["runs"]] == ["base", "slower"]
    for name in ("base", "slower"):
        results = json.loads((out / name / "val" / "results.json").read_text())
        assert results["protocol"]["split"] == "val" and results["protocol"]["n_envs"] == 2
        assert table["runs"][[r["run"] for r in table["runs"]].index(name)]["val"] == results["summary"]
    trained = (out / "slower" / "model" / "model.pt").stat().st_mtime_ns
    assert sweep(spec, out, show_progress=False) == table  # every stage done: nothing runs again
    assert (out / "slower" / "model" / "model.pt").stat().st_mtime_ns == trained

    changed = json.loads(spec.read_text())
    changed["runs"]["slower"] = {"lr": 1e-4}
    (tmp_path / "changed.json").write_text(json.dumps(changed))
    with pytest.raises(SweepError, match="'slower' was trained with another recipe"):
        sweep(tmp_path / "changed.json", out, show_progress=False)


@pytest.mark.parametrize(
    "text, message",
    [
        ({"runs": {}}, "needs 'runs'"),
        ({"runs": {"a": {"learning_rate": 1}}}, "unknown TrainConfig fields \\['learning_rate'\\]"),
        ({"runs": {"a": {"lr": -1}}}, "run 'a': lr must be > 0"),
        ({"runs": {"../a": {}}}, "plain folder name"),
        ({"runs": {"a": {}}, "val": {"split": "test"}}, "'val' takes"),
        ({"runs": {"a": {}}, "grid": {}}, "unknown keys \\['grid'\\]"),
    ],
)
def test_a_bad_sweep_file_is_refused_naming_what_is_wrong(tmp_path, text, message):
    path = tmp_path / "bad.json"
    path.write_text(json.dumps(text))
    with pytest.raises(SweepError, match=message):
        read_sweep(path)


SHIPPED_SWEEPS = sorted((Path(__file__).resolve().parent.parent / "benchmarks" / "sweeps").glob("*.json"))


@pytest.mark.parametrize("path", SHIPPED_SWEEPS, ids=lambda path: path.name)
def test_the_sweep_files_behind_the_results_tables_are_valid_sweeps(path):
    checked = read_sweep(path)
    assert checked["recipes"]
    # The val figures in docs/results.md come from the val split's official stream length.
    assert set(checked["val"]) <= {"n_envs", "workers"}


def test_every_shipped_sweep_file_is_named_in_the_docs():
    assert SHIPPED_SWEEPS, "benchmarks/sweeps/ holds the sweep files behind docs/results.md"
    docs = SHIPPED_SWEEPS[0].parents[2] / "docs"
    text = (docs / "models.md").read_text() + (docs / "results.md").read_text()
    for path in SHIPPED_SWEEPS:
        assert path.name in text, f"{path.name} is not named in docs/models.md or docs/results.md"
