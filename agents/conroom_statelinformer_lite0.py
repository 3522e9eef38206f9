"""StateLinFormer reference agent for ConRoom-v0: RWKV-7 (small preset) trained statefully over frozen
ImageNet EfficientNet-Lite0 features (2M labelled frames).

Checkpoint: checkpoints/conroom_statelinformer_lite0.pt; how it was made (data hash, training
config, command, wall time, curve): checkpoints/conroom_statelinformer_lite0.json and
checkpoints/conroom_statelinformer_lite0.metrics.csv, written by con-bench card. Evaluate with

    con-bench evaluate agents/conroom_statelinformer_lite0.py --env ConRoom-v0
"""

from pathlib import Path

from con_bench.models.policy import make_agent_from_checkpoint

CHECKPOINT = Path(__file__).parent / "checkpoints" / "conroom_statelinformer_lite0.pt"
# Pins the weights: a results file's agent hash identifies them too.
CHECKPOINT_SHA256 = "a38e1f4bbf0d72c257813105c207348d8bb909ad6d6695ef18d3c081332127f9"


def make_agent(spec):
    return make_agent_from_checkpoint(
        CHECKPOINT,
        spec,
        name="conroom-statelinformer-lite0",
        sha256=CHECKPOINT_SHA256,
    )
