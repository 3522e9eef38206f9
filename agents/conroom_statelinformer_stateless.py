"""StateLinFormer reference agent for ConRoom-v0, stateless ablation: the same network (RWKV-7, small preset,
2.32M parameters), data, budget and schedule as conroom_statelinformer.py, trained with the memory zeroed at
every 64-step training segment (when acting it still carries its memory through the stream).

Checkpoint: checkpoints/conroom_statelinformer_stateless.pt; how it was made (dataset hash, training
config, commands, wall time):
checkpoints/conroom_statelinformer_stateless.json. Evaluate with

    con-bench evaluate agents/conroom_statelinformer_stateless.py --env ConRoom-v0
"""

from pathlib import Path

from con_bench.models.policy import make_agent_from_checkpoint

CHECKPOINT = Path(__file__).parent / "checkpoints" / "conroom_statelinformer_stateless.pt"
# Pins the weights: a results file's agent hash identifies them too.
CHECKPOINT_SHA256 = "aabd0662a99bc1c5ced607e8f9cd027741b4833945f64a7eaa07fe6d95e353c7"


def make_agent(spec):
    return make_agent_from_checkpoint(CHECKPOINT, spec, name="statelinformer-stateless", sha256=CHECKPOINT_SHA256)
