"""StateLinFormer reference agent, stateless ablation: the same network, data, encoder and budget as
statelinformer_perception.py, trained with the memory zeroed at every 64-step training segment (when
acting it still carries memory through the stream).

Checkpoint: checkpoints/statelinformer_perception_stateless.pt; how it was made (data hash, training
config, command, wall time, curve): checkpoints/statelinformer_perception_stateless.json and
checkpoints/statelinformer_perception_stateless.metrics.csv, written by con-bench card. Evaluate
with

    con-bench evaluate agents/statelinformer_perception_stateless.py --env ConMaze-v0
"""

from pathlib import Path

from con_bench.models.policy import make_agent_from_checkpoint

CHECKPOINT = Path(__file__).parent / "checkpoints" / "statelinformer_perception_stateless.pt"
# Pins the weights: a results file's agent hash identifies them too.
CHECKPOINT_SHA256 = "facfdbd6784cefd6af3766ad8a7fc56caeb308b9009952d94671f9ee66ace1b1"


def make_agent(spec):
    return make_agent_from_checkpoint(
        CHECKPOINT,
        spec,
        name="statelinformer-perception-stateless",
        sha256=CHECKPOINT_SHA256,
    )
