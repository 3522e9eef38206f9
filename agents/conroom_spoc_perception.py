"""SPOC-style reference agent for ConRoom-v0: a Transformer over a 100-step window (small preset) on a
frozen CNN pretrained on the simulator's labels (800k labelled frames), the same data, encoder and
budget as conroom_statelinformer_perception.py.

Checkpoint: checkpoints/conroom_spoc_perception.pt; how it was made (data hash, training config,
command, wall time, curve): checkpoints/conroom_spoc_perception.json and
checkpoints/conroom_spoc_perception.metrics.csv, written by con-bench card. Evaluate with

    con-bench evaluate agents/conroom_spoc_perception.py --env ConRoom-v0
"""

from pathlib import Path

from con_bench.models.policy import make_agent_from_checkpoint

CHECKPOINT = Path(__file__).parent / "checkpoints" / "conroom_spoc_perception.pt"
# Pins the weights: a results file's agent hash identifies them too.
CHECKPOINT_SHA256 = "91a64934c2293da90a0d3e1b9267ed8aafd5c03f6dbd95ede54fac115670a916"


def make_agent(spec):
    return make_agent_from_checkpoint(
        CHECKPOINT,
        spec,
        name="conroom-spoc-perception",
        sha256=CHECKPOINT_SHA256,
    )
