"""StateLinFormer reference agent: RWKV-7 (small preset) trained statefully on ConMaze-v0 over a frozen
CNN pretrained on the simulator's labels (6M labelled frames); memory carried across training
segments and, when acting, through the whole stream.

Checkpoint: checkpoints/statelinformer_perception.pt; how it was made (data hash, training config,
command, wall time, curve): checkpoints/statelinformer_perception.json and
checkpoints/statelinformer_perception.metrics.csv, written by con-bench card. Evaluate with

    con-bench evaluate agents/statelinformer_perception.py --env ConMaze-v0
"""

from pathlib import Path

from con_bench.models.policy import make_agent_from_checkpoint

CHECKPOINT = Path(__file__).parent / "checkpoints" / "statelinformer_perception.pt"
# Pins the weights: a results file's agent hash identifies them too.
CHECKPOINT_SHA256 = "77e306108fac45c31f87cc5d3f660284e9f6746e726b79c5bccb711172d4bc57"


def make_agent(spec):
    return make_agent_from_checkpoint(
        CHECKPOINT,
        spec,
        name="statelinformer-perception",
        sha256=CHECKPOINT_SHA256,
    )
