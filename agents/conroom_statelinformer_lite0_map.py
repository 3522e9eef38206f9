"""StateLinFormer reference agent for ConRoom-v0: RWKV-7 (small preset) trained statefully over frozen
ImageNet EfficientNet-Lite0 features (2M labelled frames) with the map loss.

Checkpoint: checkpoints/conroom_statelinformer_lite0_map.pt; how it was made (data hash, training
config, command, wall time, curve): checkpoints/conroom_statelinformer_lite0_map.json and
checkpoints/conroom_statelinformer_lite0_map.metrics.csv, written by con-bench card. Evaluate with

    con-bench evaluate agents/conroom_statelinformer_lite0_map.py --env ConRoom-v0
"""

from pathlib import Path

from con_bench.models.policy import make_agent_from_checkpoint

CHECKPOINT = Path(__file__).parent / "checkpoints" / "conroom_statelinformer_lite0_map.pt"
# Pins the weights: a results file's agent hash identifies them too.
CHECKPOINT_SHA256 = "bab2772a9090c81afbbcb535f7ea161b82eb672016cd12049ad5882d13029ebb"


def make_agent(spec):
    return make_agent_from_checkpoint(
        CHECKPOINT,
        spec,
        name="conroom-statelinformer-lite0-map",
        sha256=CHECKPOINT_SHA256,
    )
