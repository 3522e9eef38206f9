"""StateLinFormer reference agent for ConMaze-v0: statelinformer_perception_map_stateless.py's weights
(stateless, frozen perception encoder, 4M labelled frames, the map loss) acting on its map head too: each
step it samples from the policy's logits plus the map head's logits for the current goal (the way to
it that the memory holds), a product of the two distributions (`map_guidance=1.0`).

Checkpoint: the same file as statelinformer_perception_map_stateless.py,
checkpoints/statelinformer_perception_map_stateless.pt, pinned by the same SHA-256; its card says how it
was made. Evaluate with

    con-bench evaluate agents/statelinformer_perception_map_guided_stateless.py --env ConMaze-v0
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
        name="statelinformer-perception-map-guided-stateless",
        sha256=CHECKPOINT_SHA256,
        map_guidance=1.0,
    )
