"""SPOC-style reference agent for ConRoom-v0: a causal Transformer (4 layers x 192, 2.16M parameters) over at
most the last 100 steps of the current task, cleared when a task ends (a task's first step sees no previous
action), trained on windows inside single tasks of the same ConRoom-v0 data and budget as
conroom_statelinformer.py.

Checkpoint: checkpoints/conroom_spoc.pt; how it was made (dataset hash, training
config, commands, wall time):
checkpoints/conroom_spoc.json. Evaluate with

    con-bench evaluate agents/conroom_spoc.py --env ConRoom-v0
"""

from pathlib import Path

from con_bench.models.policy import make_agent_from_checkpoint

CHECKPOINT = Path(__file__).parent / "checkpoints" / "conroom_spoc.pt"
# Pins the weights: a results file's agent hash identifies them too.
CHECKPOINT_SHA256 = "4c75e6a58d13cebdae601044d5f5a9ab3bea9882db6eb45c2ea634a4d16398f2"


def make_agent(spec):
    return make_agent_from_checkpoint(CHECKPOINT, spec, name="spoc-style", sha256=CHECKPOINT_SHA256)
