"""StateLinFormer reference agent for ConRoom-v0, stateless ablation: the same network, data, encoder
and budget as conroom_statelinformer_perception.py, memory zeroed at every 64-step training segment.

Checkpoint: checkpoints/conroom_statelinformer_perception_stateless.pt; how it was made (data hash,
training config, command, wall time, curve):
checkpoints/conroom_statelinformer_perception_stateless.json and
checkpoints/conroom_statelinformer_perception_stateless.metrics.csv, written by con-bench card.
Evaluate with

    con-bench evaluate agents/conroom_statelinformer_perception_stateless.py --env ConRoom-v0
"""

from pathlib import Path

from con_bench.models.policy import make_agent_from_checkpoint

CHECKPOINT = Path(__file__).parent / "checkpoints" / "conroom_statelinformer_perception_stateless.pt"
# Pins the weights: a results file's agent hash identifies them too.
CHECKPOINT_SHA256 = "7ebd16fe4eed47e20b673049b224cfd3688c03c26cf11e3bf338d65da24ebe24"


def make_agent(spec):
    return make_agent_from_checkpoint(
        CHECKPOINT,
        spec,
        name="conroom-statelinformer-perception-stateless",
        sha256=CHECKPOINT_SHA256,
    )
