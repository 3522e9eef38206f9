import subprocess
import sys

from con_bench.cli import main


def test_rollout_prints_tasks_and_summary(capsys):
    assert main(["rollout", "--steps", "300", "--seed", "2"]) == 0
    out = capsys.readouterr().out
    assert "go to the " in out and "success" in out
    assert "tasks finished" in out and "success rate" in out


def test_rollout_is_reproducible(capsys, monkeypatch):
    """The expert's own random draws are seeded from --seed, so the same command prints the same tasks."""
    import con_bench.cli as cli
    from con_bench.envs.experts import ExploringExpert

    seeds = []

    class Recording(ExploringExpert):
        def __init__(self, seed=None):
            seeds.append(seed)
            super().__init__(noise_start=0.5, noise_end=0.5, seed=seed)  # noisy: every run draws

    monkeypatch.setitem(cli.EXPERTS, "exploring", Recording)
    outputs = []
    for _ in range(2):
        assert main(["rollout", "--steps", "300", "--seed", "3"]) == 0
        outputs.append(capsys.readouterr().out)
    assert seeds == [3, 3] and outputs[0] == outputs[1]


def test_rollout_with_the_oracle_is_perfect(capsys):
    assert main(["rollout", "--agent", "oracle", "--steps", "400"]) == 0
    assert "success rate 1.000" in capsys.readouterr().out


def test_console_script_entry_point():
    out = subprocess.run([sys.executable, "-m", "con_bench.cli", "--version"], capture_output=True, text=True)
    assert out.returncode == 0 and "con-bench" in out.stdout


def test_bad_arguments_are_reported():
    out = subprocess.run(
        [sys.executable, "-m", "con_bench.cli", "rollout", "--steps", "0"], capture_output=True, text=True
    )
    assert out.returncode == 2 and "--steps" in out.stderr
