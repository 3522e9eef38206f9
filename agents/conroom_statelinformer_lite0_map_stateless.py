"""StateLinFormer reference agent for ConRoom-v0: the stateless twin of
conroom_statelinformer_lite0_map.py (RWKV-7, small preset, frozen ImageNet EfficientNet-Lite0
features, 2M labelled frames, the map loss), memory zeroed at every training segment.

Checkpoint: checkpoints/conroom_statelinformer_lite0_map_stateless.pt; how it was made (data hash,
training config, command, wall time, curve):
checkpoints/conroom_statelinformer_lite0_map_stateless.json and
checkpoints/conroom_statelinformer_lite0_map_stateless.metrics.csv, written by con-bench card.
Evaluate with

    con-bench evaluate agents/conroom_statelinformer_lite0_map_stateless.py --env ConRoom-v0
"""

from pathlib import Path

from con_bench.models.policy import make_agent_from_checkpoint

CHECKPOINT = Path(__file__).parent / "checkpoints" / "conroom_statelinformer_lite0_map_stateless.pt"
# Pins the weights: a results file's agent hash identifies them too.
CHECKPOINT_SHA256 = "ba39d9636f2374e41fddba62af7b72bb2627a76582b39101f1c58104bae4ad73"


def make_agent(spec):
    return make_agent_from_checkpoint(
        CHECKPOINT,
        spec,
        name="conroom-statelinformer-lite0-map-stateless",
        sha256=CHECKPOINT_SHA256,
    )
