"""SPOC-style reference agent for ConRoom-v0: a Transformer over a 100-step window (small preset) on
frozen ImageNet EfficientNet-Lite0 features (2M labelled frames), the same data, features and budget
as conroom_statelinformer_lite0.py.

Checkpoint: checkpoints/conroom_spoc_lite0.pt; how it was made (data hash, training config, command,
wall time, curve): checkpoints/conroom_spoc_lite0.json and
checkpoints/conroom_spoc_lite0.metrics.csv, written by con-bench card. Evaluate with

    con-bench evaluate agents/conroom_spoc_lite0.py --env ConRoom-v0
"""

from pathlib import Path

from con_bench.models.policy import make_agent_from_checkpoint

CHECKPOINT = Path(__file__).parent / "checkpoints" / "conroom_spoc_lite0.pt"
# Pins the weights: a results file's agent hash identifies them too.
CHECKPOINT_SHA256 = "ed2bef3f00f0f3bd18094e6393b672f0249388a1aa483fe993a1e4c824254276"


def make_agent(spec):
    return make_agent_from_checkpoint(
        CHECKPOINT,
        spec,
        name="conroom-spoc-lite0",
        sha256=CHECKPOINT_SHA256,
    )
