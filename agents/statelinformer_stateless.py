"""StateLinFormer, stateless ablation: the same network, data, budget and schedule as
statelinformer.py, trained with the memory zeroed at every 64-step training segment (when acting it
still carries its memory through the stream).

Checkpoint: checkpoints/statelinformer_stateless.pt; how it was made (dataset hash, training config, commands):
checkpoints/statelinformer_stateless.json. Evaluate with

    con-bench evaluate agents/statelinformer_stateless.py --env ConMaze-v0
"""

from pathlib import Path

from con_bench.models.policy import make_agent_from_checkpoint

CHECKPOINT = Path(__file__).parent / "checkpoints" / "statelinformer_stateless.pt"
# Pins the weights: a results file's agent hash identifies them too.
CHECKPOINT_SHA256 = "ce95a5c64f5e326ceba50aa5997aa89db92d41f0815e70b4aeb9266402a5992c"


def make_agent(spec):
    return make_agent_from_checkpoint(CHECKPOINT, spec, name="statelinformer-stateless", sha256=CHECKPOINT_SHA256)
