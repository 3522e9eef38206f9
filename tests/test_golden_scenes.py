"""The scene generators and envs still produce the committed golden scenes bit for bit (see
tests/golden_scenes.py): layout, first frames, every frame of a short oracle run, its task records."""

import json

import pytest

from tests.golden_scenes import GOLDEN_FILE, SEEDS, STEPS, fingerprint

GOLDEN = json.loads(GOLDEN_FILE.read_text())


def test_the_golden_file_covers_every_env_and_seed():
    assert [(g["env_id"], g["seed"]) for g in GOLDEN] == [(e, s) for e in STEPS for s in SEEDS]
    assert all(g["oracle_tasks"] and len(g["first_frames_sha256"]) == 4 for g in GOLDEN)


@pytest.mark.slow
@pytest.mark.parametrize("golden", GOLDEN, ids=[f"{g['env_id']}-{g['seed']}" for g in GOLDEN])
def test_a_scene_rebuilds_exactly(golden):
    again = fingerprint(golden["env_id"], golden["seed"])
    for field in ("scene_sha256", "first_frames_sha256", "frames_sha256", "oracle_tasks"):
        assert again[field] == golden[field], f"{golden['env_id']} seed {golden['seed']}: {field} changed"
