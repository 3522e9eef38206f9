"""StateLinFormer reference agent: RWKV-7 (small preset, 2.32M parameters) trained statefully on
ConMaze-v0 imitation data, its memory carried across training segments and, when acting, through the
whole stream.

Checkpoint: checkpoints/statelinformer.pt; how it was made (dataset hash, training config, commands):
checkpoints/statelinformer.json. Evaluate with

    con-bench evaluate agents/statelinformer.py --env ConMaze-v0
"""

from pathlib import Path

from con_bench.models.policy import make_agent_from_checkpoint

CHECKPOINT = Path(__file__).parent / "checkpoints" / "statelinformer.pt"
# Pins the weights: a results file's agent hash identifies them too.
CHECKPOINT_SHA256 = "b692939b96236828cf97756220622ef4a28880dbf50ce2182d26ee642eb63283"


def make_agent(spec):
    return make_agent_from_checkpoint(CHECKPOINT, spec, name="statelinformer-stateful", sha256=CHECKPOINT_SHA256)
