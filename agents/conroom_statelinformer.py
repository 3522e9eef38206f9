"""StateLinFormer reference agent for ConRoom-v0: RWKV-7 (small preset, 2.32M parameters) trained statefully
on ConRoom-v0 imitation data (600 train houses x 2000 steps), its memory carried across training
segments and, when acting, through the whole stream.

Checkpoint: checkpoints/conroom_statelinformer.pt; how it was made (dataset hash, training config, commands, wall time):
checkpoints/conroom_statelinformer.json. Evaluate with

    con-bench evaluate agents/conroom_statelinformer.py --env ConRoom-v0
"""

from pathlib import Path

from con_bench.models.policy import make_agent_from_checkpoint

CHECKPOINT = Path(__file__).parent / "checkpoints" / "conroom_statelinformer.pt"
# Pins the weights: a results file's agent hash identifies them too.
CHECKPOINT_SHA256 = "8278f1a07edff37deee9e624c05edbb4ee87a5136db985905e4324aebc4e43fa"


def make_agent(spec):
    return make_agent_from_checkpoint(CHECKPOINT, spec, name="statelinformer-stateful", sha256=CHECKPOINT_SHA256)
