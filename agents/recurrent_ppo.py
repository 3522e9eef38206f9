"""Recurrent PPO reference agent (sb3-contrib RecurrentPPO): the PPO agent's CNN over the image plus
the goal, followed by an LSTM whose state is kept for the whole stream: the memory-based RL baseline.
Trained by reinforcement learning on ConMaze-v0 train scenes with the env's sparse reward (+1 per goal
reached, no shaping). Actions are sampled from the policy, each stream with its own seeded generator.

Checkpoint: checkpoints/recurrent_ppo.pt; how it was made (settings, timesteps, wall time,
commands): checkpoints/recurrent_ppo.json. Needs the RL extra (pip install -e ".[rl]"). Evaluate with

    con-bench evaluate agents/recurrent_ppo.py --env ConMaze-v0
"""

from pathlib import Path

from con_bench.rl import RLAgent

CHECKPOINT = Path(__file__).parent / "checkpoints" / "recurrent_ppo.pt"
# Pins the weights: a results file's agent hash identifies them too.
CHECKPOINT_SHA256 = "30d407841ed03c8a8bcdb406f1b3e43e6a203538a272a5c4591910f97173a986"


def make_agent(spec):
    return RLAgent(CHECKPOINT, "recurrent-ppo", "recurrent-ppo", spec=spec, sha256=CHECKPOINT_SHA256)
