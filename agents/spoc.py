"""SPOC-style reference agent: a causal Transformer (4 layers x 192, 2.16M parameters) over at most the
last 100 steps of the current task, cleared when a task ends (a task's first step sees no previous
action), trained on windows inside single tasks of the same ConMaze-v0 data and budget as
statelinformer.py.

Checkpoint: checkpoints/spoc.pt; how it was made (dataset hash, training config, commands):
checkpoints/spoc.json. Evaluate with

    con-bench evaluate agents/spoc.py --env ConMaze-v0
"""

from pathlib import Path

from con_bench.models.policy import make_agent_from_checkpoint

CHECKPOINT = Path(__file__).parent / "checkpoints" / "spoc.pt"
# Pins the weights: a results file's agent hash identifies them too.
CHECKPOINT_SHA256 = "8dab60f72d9ad5fb8cc0bcff5b3c522e8abfc490730c191b43228ddd9abb6497"


def make_agent(spec):
    return make_agent_from_checkpoint(CHECKPOINT, spec, name="spoc-style", sha256=CHECKPOINT_SHA256)
