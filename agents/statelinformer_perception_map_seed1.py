"""StateLinFormer reference agent for ConMaze-v0: the map-loss recipe of
statelinformer_perception_map.py (RWKV-7, small preset, frozen perception encoder, 4M labelled
frames, the map loss) trained statefully with training seed 1.

Checkpoint: checkpoints/statelinformer_perception_map_seed1.pt; how it was made (data hash, training
config, command, wall time, curve): checkpoints/statelinformer_perception_map_seed1.json and
checkpoints/statelinformer_perception_map_seed1.metrics.csv, written by con-bench card. Evaluate
with

    con-bench evaluate agents/statelinformer_perception_map_seed1.py --env ConMaze-v0
"""

from pathlib import Path

from con_bench.models.policy import make_agent_from_checkpoint

CHECKPOINT = Path(__file__).parent / "checkpoints" / "statelinformer_perception_map_seed1.pt"
# Pins the weights: a results file's agent hash identifies them too.
CHECKPOINT_SHA256 = "3f9bd5225590c2cbd6417ca33e6e56bf32a20c19129567c45189d1f7f593b26f"


def make_agent(spec):
    return make_agent_from_checkpoint(
        CHECKPOINT,
        spec,
        name="statelinformer-perception-map-seed1",
        sha256=CHECKPOINT_SHA256,
    )
