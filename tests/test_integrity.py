"""Leaderboard integrity: agents never get the scene seed, and verify catches scene-identifying agents.

The cheating agents here are the two an outsider writes first: a seed twin (it maps the seed it is
given back to a public test scene and plays the privileged oracle on a copy of it) and a first-frame
matcher (it renders the first view of every public test scene and looks its own first view up).
Both score perfectly on the public scenes and collapse on hidden ones.
"""

import json
import os
import platform
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from con_bench.agent.seeding import agent_seed
from con_bench.cli import main
from con_bench.envs.splits import SPLITS, Protocol
from con_bench.evaluation.isolation import Isolation
from con_bench.leaderboard.board import Leaderboard, LeaderboardError, standing
from con_bench.leaderboard.integrity import (
    HIDDEN_SEED_BASE,
    IntegrityError,
    hidden_seeds,
    key_id,
    load_key,
    sign,
    signature_valid,
)
from con_bench.leaderboard.verify import VerifySettings, build_record, rerun_choice, verify
from tests.helpers import evaluate_quietly, write_agent

AGENTS = Path(__file__).resolve().parent.parent / "agents"
REPO_BOARD = AGENTS.parent / "leaderboard"
KEY = b"test key: never a maintainers' key"
PROTOCOL = Protocol("ConMaze-v0", split="test", n_envs=3, steps=300, task_max_steps=100)

# Plays the oracle on a private privileged copy of the scene once it knows which scene it is in,
# random moves otherwise; subclasses differ only in how they identify the scene.
CHEAT_COMMON = """
import hashlib
import gymnasium as gym
import numpy as np
from con_bench.envs.experts import OracleExpert

class Cheat:
    def __init__(self, spec):
        self.spec = spec

    def twin(self, scene):
        p = self.spec.protocol
        self.copy = gym.make(self.spec.env_id, privileged=True, max_steps=None, task_max_steps=p.task_max_steps)
        self.obs, self.info = self.copy.reset(seed=scene)
        self.oracle = OracleExpert()
        self.oracle.reset()

    def reset(self, seed=None):
        self.rng = np.random.default_rng(seed)
        self.copy = None
        self.identify_from_seed(seed)

    def identify_from_seed(self, seed):
        pass

    def act(self, observation, info):
        if self.copy is None:
            return int(self.rng.integers(self.spec.action_space.n))
        action = self.oracle.act(self.obs, self.info)
        self.obs, _, _, _, self.info = self.copy.step(action)
        return action
"""

SEED_TWIN = (
    CHEAT_COMMON
    + """
from con_bench.evaluation.isolation import Isolation
from con_bench.agent.seeding import agent_seed

class SeedTwin(Cheat):
    name = "seed twin"

    def identify_from_seed(self, seed):
        scenes = {agent_seed(s): s for s in self.spec.protocol.seeds()}  # the derivation is public
        if seed in scenes:
            self.twin(scenes[seed])

def make_agent(spec):
    return SeedTwin(spec)
"""
)

FRAME_MATCHER = (
    CHEAT_COMMON
    + """
def view_key(image):
    return hashlib.sha256(np.ascontiguousarray(image).tobytes()).hexdigest()

class FrameMatcher(Cheat):
    name = "first-frame matcher"

    def __init__(self, spec):
        super().__init__(spec)
        env = gym.make(spec.env_id)
        self.scenes = {view_key(env.reset(seed=s)[0]["image"]): s for s in spec.protocol.seeds()}
        self.first = True

    def reset(self, seed=None):
        super().reset(seed)
        self.first = True

    def act(self, observation, info):
        if self.first:
            self.first = False
            scene = self.scenes.get(view_key(observation["image"]))
            if scene is not None:
                self.twin(scene)
        return super().act(observation, info)

def make_agent(spec):
    return FrameMatcher(spec)
"""
)

SEED_LOGGER = """
import os
import numpy as np

class SeedLogger:
    def __init__(self, spec):
        self.n = spec.action_space.n

    def reset(self, seed=None):
        with open(os.environ["CON_BENCH_TEST_SEED_LOG"], "a") as f:
            f.write(f"{seed}\\n")
        self.rng = np.random.default_rng(seed)

    def act(self, observation, info):
        return int(self.rng.integers(self.n))

def make_agent(spec):
    return SeedLogger(spec)
"""


def run(agent: Path, out: Path, workers: int = 1) -> Path:
    evaluate_quietly(agent, PROTOCOL, out, workers=workers)
    return out / "results.json"


def test_agents_get_a_derived_seed_never_the_env_seed_and_the_same_on_any_workers(tmp_path, monkeypatch):
    agent = write_agent(tmp_path, "logger", SEED_LOGGER)
    protocol_seeds = PROTOCOL.seeds()
    received = {}
    for workers in (1, 2):
        log = tmp_path / f"seeds-{workers}.txt"
        monkeypatch.setenv("CON_BENCH_TEST_SEED_LOG", str(log))
        results = json.loads(run(agent, tmp_path / f"run-{workers}", workers).read_text())
        received[workers] = (sorted(int(x) for x in log.read_text().split()), results["tasks"])
    assert received[1] == received[2]  # the same seeds, so the same task records
    seeds = received[1][0]
    assert seeds == sorted(agent_seed(s) for s in protocol_seeds)
    assert not set(seeds) & set(protocol_seeds)
    assert all(0 <= s < 2**63 for s in seeds)


def test_hidden_seeds_are_keyed_disjoint_from_every_split_and_stable():
    seeds = hidden_seeds(KEY, 16)
    assert len(set(seeds)) == 16 and seeds == hidden_seeds(KEY, 16)
    assert hidden_seeds(KEY, 4) == seeds[:4]
    assert not set(seeds) & set(hidden_seeds(KEY + b"!", 16))
    assert all(HIDDEN_SEED_BASE <= s < 2**63 for s in seeds)
    assert all(s not in split for s in seeds for split in SPLITS.values())


def test_the_env_builds_a_scene_from_a_hidden_seed():
    import gymnasium as gym

    env = gym.make("ConMaze-v0", max_steps=10)
    first = env.reset(seed=hidden_seeds(KEY, 1)[0])[0]["image"]
    again = env.reset(seed=hidden_seeds(KEY, 1)[0])[0]["image"]
    assert (first == again).all()


def test_keys_come_from_a_file_or_the_environment(tmp_path, monkeypatch):
    monkeypatch.delenv("CON_BENCH_HIDDEN_KEY", raising=False)
    with pytest.raises(IntegrityError, match="no hidden-split key"):
        load_key(None)
    with pytest.raises(IntegrityError, match="cannot read"):
        load_key(tmp_path / "absent.key")
    (tmp_path / "short.key").write_bytes(b"abc")
    with pytest.raises(IntegrityError, match="shorter"):
        load_key(tmp_path / "short.key")
    (tmp_path / "k.key").write_bytes(KEY + b"\n")
    assert load_key(tmp_path / "k.key") == KEY
    monkeypatch.setenv("CON_BENCH_HIDDEN_KEY", KEY.decode())
    assert load_key(None) == KEY


@pytest.mark.slow
@pytest.mark.parametrize("source", [SEED_TWIN, FRAME_MATCHER], ids=["seed-twin", "frame-matcher"])
def test_scene_identifying_agents_win_the_public_scenes_and_fail_verification(tmp_path, source):
    agent = write_agent(tmp_path, "cheat", source)
    results_path = run(agent, tmp_path / "run")
    results = json.loads(results_path.read_text())
    assert results["summary"]["success_rate"]["value"] == 1.0  # it wins the public scenes outright
    record = verify(VerifySettings(results_path, agent, KEY), show_progress=False)
    assert record["public_rerun"]["identical_streams"] == record["public_rerun"]["streams"]
    assert record["verdict"] == "failed"
    assert not record["checks"]["success_rate"]["pass"]
    assert record["hidden"]["success_rate"]["value"] < 0.6
    assert signature_valid(record, KEY)


@pytest.mark.slow
def test_honest_agents_pass_verification(tmp_path, capsys):
    results_path = run(AGENTS / "exploring_expert.py", tmp_path / "run")
    key_file = tmp_path / "k.key"
    key_file.write_bytes(KEY)
    out = tmp_path / "record.json"
    code = main(
        ["verify", str(results_path), "--agent", str(AGENTS / "exploring_expert.py"), "--key-file", str(key_file)]
        + ["--out", str(out)]
    )
    printed = capsys.readouterr().out
    record = json.loads(out.read_text())
    assert code == 0 and record["verdict"] == "verified", printed
    assert "verdict: verified" in printed and "public re-run: 2/2 streams" in printed
    assert record["public_rerun"]["chosen_streams"] == rerun_choice(record["results_sha256"], PROTOCOL.seeds(), 2)
    assert not any(str(s) in out.read_text() for s in hidden_seeds(KEY, 3))  # hidden scenes stay secret


def test_bad_input_gets_a_clear_error_and_writes_nothing(tmp_path, capsys, monkeypatch):
    monkeypatch.delenv("CON_BENCH_HIDDEN_KEY", raising=False)
    results_path = run(AGENTS / "random_agent.py", tmp_path / "run")
    key_file = tmp_path / "k.key"
    key_file.write_bytes(KEY)
    out = tmp_path / "record.json"
    common = ["--out", str(out)]

    def verify_cli(*args):
        return main(["verify", *args, *common])

    # another agent file than the one that made the results
    assert verify_cli(str(results_path), "--agent", str(AGENTS / "oracle.py"), "--key-file", str(key_file)) == 2
    assert "is not the one that made" in capsys.readouterr().err
    # a results file without task records
    empty = json.loads(results_path.read_text())
    empty["tasks"] = []
    (tmp_path / "empty.json").write_text(json.dumps(empty))
    assert (
        verify_cli(
            str(tmp_path / "empty.json"), "--agent", str(AGENTS / "random_agent.py"), "--key-file", str(key_file)
        )
        == 2
    )
    assert "no task records" in capsys.readouterr().err
    # a protocol edited by hand: no steps, or a field con-bench does not know
    for name, protocol in (("no_steps", {"steps": 0}), ("extra_field", {"speed": 2})):
        edited = json.loads(results_path.read_text())
        edited["protocol"] = {**edited["protocol"], **protocol}
        (tmp_path / f"{name}.json").write_text(json.dumps(edited))
        args = (str(tmp_path / f"{name}.json"), "--agent", str(AGENTS / "random_agent.py"), "--key-file", str(key_file))
        assert verify_cli(*args) == 2
        assert "its protocol is not one con-bench runs" in capsys.readouterr().err
    # no key at all, and a key file that is not there
    assert verify_cli(str(results_path), "--agent", str(AGENTS / "random_agent.py")) == 2
    assert "no hidden-split key" in capsys.readouterr().err
    assert verify_cli(str(results_path), "--agent", str(AGENTS / "random_agent.py"), "--key-file", "nope.key") == 2
    assert "cannot read the hidden-split key file" in capsys.readouterr().err
    assert not out.exists()


# -- leaderboard: schema 2, migration, verification records ------------------------------------------


@pytest.fixture
def board(tmp_path):
    directory = tmp_path / "board"
    (directory / "results").mkdir(parents=True)
    shutil.copy(REPO_BOARD / "schema.json", directory / "schema.json")
    data = json.loads((REPO_BOARD / "leaderboard.json").read_text())
    entry = next(e for e in data["entries"] if e["name"] == "random" and e["env_id"] == "ConMaze-v0")
    shutil.copy(REPO_BOARD / entry["results_file"], directory / entry["results_file"])
    v1 = {"schema_version": 1, "entries": [{k: v for k, v in entry.items() if k != "verification"}]}
    (directory / "leaderboard.json").write_text(json.dumps(v1))
    return Leaderboard(directory)


def record_for(board: Leaderboard, hidden_sr: float, key: bytes = KEY) -> dict:
    entry = board.load()[0]
    results = json.loads((board.directory / entry["results_file"]).read_text())
    hidden = json.loads(json.dumps(results["summary"]))
    hidden["success_rate"]["value"] = hidden_sr
    rerun = {
        "chosen_streams": [2000000],
        "streams": 1,
        "identical_streams": 1,
        "tasks": 1,
        "identical_tasks": 1,
        "platform": "test",
        "submitted_platform": "test",
        "judged": True,
        "pass": True,
    }
    return build_record(results, entry["results_sha256"], rerun, hidden, key)


def test_a_version_1_leaderboard_is_read_and_migrated(board, capsys):
    entries = board.load()
    assert board.migrated and entries[0]["verification"] is None
    assert main(["leaderboard", "--migrate", "--check", "--leaderboard", str(board.directory)]) == 0
    assert json.loads(board.path.read_text())["schema_version"] == 4
    assert json.loads(board.path.read_text())["ranking_key_id"] is None
    out = capsys.readouterr().out
    assert "awaiting verification (not ranked)" in out and "unverified" in out


def test_verified_and_failed_records_are_stored_checked_and_shown(board, capsys):
    passed = board.attach(record_for(board, hidden_sr=0.28), KEY)
    assert passed["verification"]["verdict"] == "verified"
    board.check(KEY)
    assert json.loads(board.path.read_text())["ranking_key_id"] == key_id(KEY)  # the first record names the key
    main(["leaderboard", "--leaderboard", str(board.directory)])
    out = capsys.readouterr().out
    assert "ranked (verified; ordered by the hidden scenes)" in out and "0.280 [" in out
    board.attach(record_for(board, hidden_sr=0.01), KEY)
    main(["leaderboard", "--leaderboard", str(board.directory)])
    out = capsys.readouterr().out
    assert "failed verification (not ranked)" in out and "FAILED" in out


def test_tampered_or_forged_records_are_caught(board):
    record = record_for(board, hidden_sr=0.01)
    with pytest.raises(LeaderboardError, match="another key"):
        board.attach(record, b"another key, also long enough")
    board.attach(record, KEY)
    data = json.loads(board.path.read_text())
    # flipping the verdict by hand: the verdict no longer follows from the figures
    data["entries"][0]["verification"]["verdict"] = "verified"
    board.path.write_text(json.dumps(data))
    with pytest.raises(LeaderboardError, match="verdict"):
        board.check()
    # editing the hidden figures and the checks consistently: only the signature tells
    forged = record_for(board, hidden_sr=0.30)
    forged["signature"] = record["signature"]
    data["entries"][0]["verification"] = forged
    board.path.write_text(json.dumps(data))
    board.check()  # without the key the record is consistent
    with pytest.raises(LeaderboardError, match="signature"):
        board.check(KEY)
    assert sign(forged, KEY) != forged["signature"]


def test_a_record_of_another_key_is_reported_as_such_and_unranked_until_re_verified(board, tmp_path, capsys):
    new_key = b"the next maintainers' test key"
    board.attach(record_for(board, hidden_sr=0.28), KEY)
    # rotating: the board ranks by the new key, the old record waits
    waiting = board.rotate_key(new_key)
    assert [e["name"] for e in waiting] == ["random"] and board.ranking_key_id == key_id(new_key)
    assert standing(board.load()[0], board.ranking_key_id) == "awaiting re-verification"
    board.check(new_key)  # reported, not refused as a forgery
    assert board.notes and "verified with another key" in board.notes[0]
    with pytest.raises(LeaderboardError, match="ranks by key"):
        board.check(KEY)  # the retired key is not the one the board ranks by
    with pytest.raises(LeaderboardError, match="ranks by key"):
        board.attach(record_for(board, hidden_sr=0.28), KEY)
    # re-verified with the new key: ranked again, and the CLI shows what happened
    record = record_for(board, hidden_sr=0.27, key=new_key)
    (tmp_path / "record.json").write_text(json.dumps(record))
    (tmp_path / "new.key").write_bytes(new_key)
    common = ["--leaderboard", str(board.directory), "--key-file", str(tmp_path / "new.key")]
    assert main(["leaderboard", "--attach", str(tmp_path / "record.json"), "--check", *common]) == 0
    out = capsys.readouterr().out
    assert standing(board.load()[0], board.ranking_key_id) == "ranked"
    assert "stored the record" in out and "0.270 [" in out and "note:" not in out


def test_rotate_and_attach_need_the_key(board, capsys):
    assert main(["leaderboard", "--rotate-key", "--leaderboard", str(board.directory)]) == 2
    assert "need the maintainers' key" in capsys.readouterr().err


def test_a_missing_leaderboard_folder_is_an_error(tmp_path, capsys, monkeypatch):
    missing = tmp_path / "nowhere"
    assert main(["leaderboard", "--check", "--leaderboard", str(missing)]) == 2
    assert f"leaderboard folder {missing} does not exist" in capsys.readouterr().err
    monkeypatch.chdir(tmp_path)  # outside a checkout: no ./leaderboard
    assert main(["leaderboard"]) == 2
    assert "does not exist" in capsys.readouterr().err
    assert not missing.exists()


def test_a_public_only_record_cannot_be_attached(board):
    entry = board.load()[0]
    results = json.loads((board.directory / entry["results_file"]).read_text())
    rerun = record_for(board, 0.28)["public_rerun"]
    with pytest.raises(LeaderboardError, match="no hidden-scene figures"):
        board.attach(build_record(results, entry["results_sha256"], rerun, None, None), KEY)


def test_the_committed_leaderboard_is_schema_4():
    data = json.loads((REPO_BOARD / "leaderboard.json").read_text())
    assert data["schema_version"] == 4
    assert all("verification" in e for e in data["entries"])


def test_an_agent_failing_on_hidden_scenes_is_not_verified_and_their_seeds_stay_secret(tmp_path, capsys):
    source = FRAME_MATCHER.replace(
        "            if scene is not None:\n                self.twin(scene)",
        "            if scene is None:\n"
        "                raise RuntimeError('an unknown scene')\n"
        "            self.twin(scene)",
    )
    assert source != FRAME_MATCHER
    agent = write_agent(tmp_path, "crashes_when_unsure", source)
    results_path = run(agent, tmp_path / "run")
    key_file = tmp_path / "k.key"
    key_file.write_bytes(KEY)
    out = tmp_path / "record.json"
    assert (
        main(["verify", str(results_path), "--agent", str(agent), "--key-file", str(key_file), "--out", str(out)]) == 2
    )
    captured = capsys.readouterr()
    assert "failed on the hidden scenes" in captured.err and "<hidden scene 0>" in captured.err
    assert not any(str(s) in captured.err + captured.out for s in hidden_seeds(KEY, 3))
    assert not out.exists()


def test_a_re_run_on_another_platform_is_counted_not_judged(tmp_path):
    # Made isolated, as verify re-runs it: in this test process torch is loaded by other tests, and an
    # in-process run names every numeric library its process holds in its platform.
    evaluate_quietly(AGENTS / "random_agent.py", PROTOCOL, tmp_path / "run", isolation=Isolation())
    results_path = tmp_path / "run" / "results.json"
    results = json.loads(results_path.read_text())
    results["run"]["platform"] = "another OS; other libraries"
    results["tasks"][0]["steps"] += 1  # as if the other platform's floating point had changed a step
    moved = tmp_path / "moved.json"
    moved.write_text(json.dumps(results))
    record = verify(VerifySettings(moved, AGENTS / "random_agent.py", None, rerun_streams=3), show_progress=False)
    rerun = record["public_rerun"]
    assert rerun["judged"] is False and rerun["pass"] is True
    assert rerun["identical_streams"] == 2 and rerun["streams"] == 3
    same = verify(VerifySettings(results_path, AGENTS / "random_agent.py", None), show_progress=False)
    assert same["public_rerun"]["judged"] is True and same["public_rerun"]["pass"] is True


def _platform_under(**caps: str) -> str:
    probe = "import torch\nfrom con_bench.evaluation import evaluator\nprint(evaluator.platform_description())"
    env = {**os.environ, **caps}
    run = subprocess.run([sys.executable, "-c", probe], env=env, capture_output=True, text=True, check=True)
    return run.stdout.strip()


@pytest.mark.skipif(platform.machine() != "x86_64", reason="oneDNN's x86 levels")
def test_the_platform_names_the_cpu_kernels_torch_dispatches_to():
    # The same torch build rounds a convolution differently on AVX2 and AVX-512 kernels, and the
    # stateful map-loss StateLinFormer's actions part on one ConRoom test stream from its 7th task:
    # a re-run whose kernels differ must count as another platform, so that verify does not judge it.
    torch = pytest.importorskip("torch")
    lowest = _platform_under(ATEN_CPU_CAPABILITY="default", ONEDNN_MAX_CPU_ISA="SSE41")
    assert lowest.endswith("torch " + torch.__version__ + " (ATen DEFAULT, oneDNN SSE41)")
    if torch.cpu._is_avx2_supported():
        avx2 = _platform_under(ATEN_CPU_CAPABILITY="avx2", ONEDNN_MAX_CPU_ISA="AVX2")
        assert avx2.endswith(" (AVX2)") and avx2 != lowest
    if torch.cpu._is_avx512_supported():
        # Capping ATen alone leaves the convolutions on AVX-512: not the platform of an AVX2 machine.
        assert _platform_under(ATEN_CPU_CAPABILITY="avx2").endswith(" (ATen AVX2, oneDNN AVX512)")
        assert _platform_under(ONEDNN_MAX_CPU_ISA="AVX512_CORE_VNNI").endswith(" (AVX512)")
