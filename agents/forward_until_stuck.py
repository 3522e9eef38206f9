"""A memoryless heuristic for both envs: walk forward until the view stops changing, then turn.

The rung between random and the learned agents. It keeps nothing but the last frame, so it neither
remembers the scene nor recognises the goal: it succeeds only where its wandering happens to reach
the goal. Each step it

- turns (left or right, at random) when its last move forward left the view unchanged: a wall;
- otherwise turns at random with probability 0.15, so it does not pace one corridor for ever;
- otherwise moves forward.

On ConRoom-v0 it uses the large turns (30 degrees) only. Reproducible per stream (seeded by the
evaluator). Evaluate with

    con-bench evaluate agents/forward_until_stuck.py --env ConMaze-v0   # or --env ConRoom-v0
"""

import numpy as np

RANDOM_TURN_PROBABILITY = 0.15
# Mean absolute change of the downsampled grey view (0-255) below which a move forward "did not
# move": ConMaze renders a blocked move pixel for pixel the same; pybullet's renders differ by less
# than this.
STUCK_THRESHOLD = 0.5


def _grey(image: np.ndarray) -> np.ndarray:
    """Every 4th pixel, summed over colour: the cheap view a change test needs."""
    return np.asarray(image)[::4, ::4].astype(np.int16).sum(axis=-1)


class ForwardUntilStuck:
    name = "forward-until-stuck"

    def __init__(self, forward: int, turns: tuple[int, int]):
        self.forward, self.turns = forward, turns
        self.reset()

    def reset(self, seed: int | None = None) -> None:
        self.rng = np.random.default_rng(seed)
        self.last_view: np.ndarray | None = None
        self.last_action: int | None = None

    def act(self, observation, info) -> int:
        view = _grey(observation["image"])
        stuck = (
            self.last_action == self.forward
            and self.last_view is not None
            and np.abs(view - self.last_view).mean() / 3 < STUCK_THRESHOLD
        )
        if stuck or self.rng.random() < RANDOM_TURN_PROBABILITY:
            action = self.turns[int(self.rng.integers(2))]
        else:
            action = self.forward
        self.last_view, self.last_action = view, action
        return action


def make_agent(spec):
    names = list(spec.action_names)
    return ForwardUntilStuck(names.index("move_forward"), (names.index("turn_left"), names.index("turn_right")))
