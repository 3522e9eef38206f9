"""StateLinFormer reference agent for ConMaze-v0: RWKV-7 (small preset) trained statefully over the
frozen perception encoder (4M labelled frames) with the map loss.

Checkpoint: checkpoints/statelinformer_perception_map.pt; how it was made (data hash, training
config, command, wall time, curve): checkpoints/statelinformer_perception_map.json and
checkpoints/statelinformer_perception_map.metrics.csv, written by con-bench card. Evaluate with

    con-bench evaluate agents/statelinformer_perception_map.py --env ConMaze-v0
"""

from pathlib import Path

from con_bench.models.policy import make_agent_from_checkpoint

CHECKPOINT = Path(__file__).parent / "checkpoints" / "statelinformer_perception_map.pt"
# Pins the weights: a results file's agent hash identifies them too.
CHECKPOINT_SHA256 = "93e5bc309df4e65c3375204fd20edcb9def6037eec4f37c074fa678710a62fdc"


def make_agent(spec):
    return make_agent_from_checkpoint(
        CHECKPOINT,
        spec,
        name="statelinformer-perception-map",
        sha256=CHECKPOINT_SHA256,
    )
