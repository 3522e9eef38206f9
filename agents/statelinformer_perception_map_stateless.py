"""StateLinFormer reference agent for ConMaze-v0: the stateless twin of
statelinformer_perception_map.py (RWKV-7, small preset, frozen perception encoder, 4M labelled
frames, the map loss), memory zeroed at every training segment.

Checkpoint: checkpoints/statelinformer_perception_map_stateless.pt; how it was made (data hash,
training config, command, wall time, curve):
checkpoints/statelinformer_perception_map_stateless.json and
checkpoints/statelinformer_perception_map_stateless.metrics.csv, written by con-bench card. Evaluate
with

    con-bench evaluate agents/statelinformer_perception_map_stateless.py --env ConMaze-v0
"""

from pathlib import Path

from con_bench.models.policy import make_agent_from_checkpoint

CHECKPOINT = Path(__file__).parent / "checkpoints" / "statelinformer_perception_map_stateless.pt"
# Pins the weights: a results file's agent hash identifies them too.
CHECKPOINT_SHA256 = "99766722eec9085faa76d38fb076032ed165c6939c3f90728177d706d9ab7b8c"


def make_agent(spec):
    return make_agent_from_checkpoint(
        CHECKPOINT,
        spec,
        name="statelinformer-perception-map-stateless",
        sha256=CHECKPOINT_SHA256,
    )
