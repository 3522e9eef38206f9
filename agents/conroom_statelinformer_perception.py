"""StateLinFormer reference agent for ConRoom-v0: RWKV-7 (small preset) trained statefully over a
frozen CNN pretrained on the simulator's labels (800k labelled frames).

Checkpoint: checkpoints/conroom_statelinformer_perception.pt; how it was made (data hash, training
config, command, wall time, curve): checkpoints/conroom_statelinformer_perception.json and
checkpoints/conroom_statelinformer_perception.metrics.csv, written by con-bench card. Evaluate with

    con-bench evaluate agents/conroom_statelinformer_perception.py --env ConRoom-v0
"""

from pathlib import Path

from con_bench.models.policy import make_agent_from_checkpoint

CHECKPOINT = Path(__file__).parent / "checkpoints" / "conroom_statelinformer_perception.pt"
# Pins the weights: a results file's agent hash identifies them too.
CHECKPOINT_SHA256 = "65e3f1a075b25d28447cc6c8612a7dd77f2b38bd5ea6fc5c4083f5a990970699"


def make_agent(spec):
    return make_agent_from_checkpoint(
        CHECKPOINT,
        spec,
        name="conroom-statelinformer-perception",
        sha256=CHECKPOINT_SHA256,
    )
