"""StateLinFormer reference agent for ConRoom-v0, stateless ablation: the same network, data, features
and budget as conroom_statelinformer_lite0.py, memory zeroed at every 64-step training segment.

Checkpoint: checkpoints/conroom_statelinformer_lite0_stateless.pt; how it was made (data hash,
training config, command, wall time, curve): checkpoints/conroom_statelinformer_lite0_stateless.json
and checkpoints/conroom_statelinformer_lite0_stateless.metrics.csv, written by con-bench card.
Evaluate with

    con-bench evaluate agents/conroom_statelinformer_lite0_stateless.py --env ConRoom-v0
"""

from pathlib import Path

from con_bench.models.policy import make_agent_from_checkpoint

CHECKPOINT = Path(__file__).parent / "checkpoints" / "conroom_statelinformer_lite0_stateless.pt"
# Pins the weights: a results file's agent hash identifies them too.
CHECKPOINT_SHA256 = "1ccea819628f057c10820a40dff70830ec71961761662f3f5e78434773b36fd1"


def make_agent(spec):
    return make_agent_from_checkpoint(
        CHECKPOINT,
        spec,
        name="conroom-statelinformer-lite0-stateless",
        sha256=CHECKPOINT_SHA256,
    )
