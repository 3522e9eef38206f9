"""StateLinFormer reference agent for ConMaze-v0: the stateless twin of
statelinformer_perception_map_seed1.py (the same network, encoder, data, budget, map loss and
training seed 1), memory zeroed at every training segment.

Checkpoint: checkpoints/statelinformer_perception_map_seed1_stateless.pt; how it was made (data
hash, training config, command, wall time, curve):
checkpoints/statelinformer_perception_map_seed1_stateless.json and
checkpoints/statelinformer_perception_map_seed1_stateless.metrics.csv, written by con-bench card.
Evaluate with

    con-bench evaluate agents/statelinformer_perception_map_seed1_stateless.py --env ConMaze-v0
"""

from pathlib import Path

from con_bench.models.policy import make_agent_from_checkpoint

CHECKPOINT = Path(__file__).parent / "checkpoints" / "statelinformer_perception_map_seed1_stateless.pt"
# Pins the weights: a results file's agent hash identifies them too.
CHECKPOINT_SHA256 = "4c5f3e208a577b48cc4d25d4853bbea1b438a16249b6aa5bc5b7e373bc48efe0"


def make_agent(spec):
    return make_agent_from_checkpoint(
        CHECKPOINT,
        spec,
        name="statelinformer-perception-map-seed1-stateless",
        sha256=CHECKPOINT_SHA256,
    )
