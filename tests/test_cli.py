import subprocess
import sys

import pytest

from con_bench.cli import build_parser, main


def test_rollout_prints_tasks_and_summary(capsys):
    assert main(["rollout", "--steps", "300", "--seed", "2"]) == 0
    out = capsys.readouterr().out
    assert "go to the " in out and "success" in out
    assert "tasks finished" in out and "success rate" in out


def test_rollout_is_reproducible(capsys, monkeypatch):
    """The expert's own random draws are seeded from --seed, so the same command prints the same tasks."""
    from con_bench.envs.experts import ExploringExpert
    from con_bench.evaluation.rollout import EXPERTS

    seeds = []

    class Recording(ExploringExpert):
        def __init__(self, seed=None):
            seeds.append(seed)
            super().__init__(noise_start=0.5, noise_end=0.5, seed=seed)  # noisy: every run draws

    monkeypatch.setitem(EXPERTS, "exploring", Recording)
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


def test_train_rl_help_states_the_rl_settings_defaults():
    """train-rl's help repeats RLSettings' defaults (its module needs stable-baselines3): they must agree."""
    pytest.importorskip("stable_baselines3")
    from con_bench.cli.common import default
    from con_bench.cli.train import RL_DEFAULTS
    from con_bench.training.rl import RLSettings

    assert RL_DEFAULTS == {name: default(RLSettings, name) for name in RL_DEFAULTS}
    commands = next(a for a in build_parser()._actions if a.dest == "command")
    helps = {a.dest: a.help for a in commands.choices["train-rl"]._actions}
    for name, value in RL_DEFAULTS.items():
        stated = helps[name].split("(default ")[1].rstrip(")")
        assert float(stated.replace(",", "")) == value, (name, helps[name])


@pytest.mark.parametrize(
    "argv, module",
    [
        (["train", "--data", "d", "--out", "o"], "con_bench.training.imitation"),
        (["dagger", "--data", "d", "--out", "o"], "con_bench.training.dagger"),
        (["pretrain-encoder", "--data", "d", "--out", "o"], "con_bench.training.perception"),
        (["sweep", "spec.json", "--out", "o"], "con_bench.training.sweep"),
        (["card", "run", "--name", "x"], "con_bench.training.cards"),
        (["encode", "--data", "d", "--out", "o"], "con_bench.training.features"),
    ],
)
def test_a_command_without_its_model_packages_says_so_the_same_way(argv, module, monkeypatch, capsys):
    import sys

    monkeypatch.setitem(sys.modules, module, None)  # its import now fails as a missing package's does
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert err.startswith(f"con-bench {argv[0]}: needs PyTorch") and "pip install -e '.[models]'" in err
