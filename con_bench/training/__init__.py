"""Training: imitation datasets (``datasets``), the stateful/stateless imitation trainer
(``imitation``), RL with stable-baselines3 (``rl``, over the native vector env in ``vec_env``) and the
Minari export."""
