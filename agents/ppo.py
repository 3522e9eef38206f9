"""PPO reference agent (stable-baselines3): a CNN over the image plus the goal, no memory beyond the
current frame, trained by reinforcement learning on ConMaze-v0 train scenes with the env's sparse
reward (+1 per goal reached, no shaping). Actions are sampled from the policy, each stream with its
own seeded generator.

Checkpoint: checkpoints/ppo.pt; how it was made (settings, timesteps, wall time, commands):
checkpoints/ppo.json. Needs the RL extra (pip install -e ".[rl]"). Evaluate with

    con-bench evaluate agents/ppo.py --env ConMaze-v0
"""

from pathlib import Path

from con_bench.rl import RLAgent

CHECKPOINT = Path(__file__).parent / "checkpoints" / "ppo.pt"
# Pins the weights: a results file's agent hash identifies them too.
CHECKPOINT_SHA256 = "0eb042ee66f38b3dd4fd53bd5cff5f76dcd44a73142eb88be1c62d7aba1ee754"


def make_agent(spec):
    return RLAgent(CHECKPOINT, "ppo", "ppo", spec=spec, sha256=CHECKPOINT_SHA256)
