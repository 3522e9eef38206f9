"""The exploring expert with episodic memory: the same planner as ``exploring_expert.py``, but its map
is wiped at the start of every task, so each goal is searched for as if the scene were new (it still
sees the current view). It is the best a per-task-context agent could do (a SPOC-style Transformer
clears its window at every task); the gap to the stream-memory expert is how much the env rewards
memory. Privileged (it reads the env's visibility): a reference bound, not a rankable entry."""

from con_bench.experts import ExploringExpert


class EpisodicExplorer(ExploringExpert):
    name = "exploring_expert_episodic"

    def act(self, observation, info):
        if info["task_step"] == 0:
            self.forget()
        return super().act(observation, info)


def make_agent(spec):
    return EpisodicExplorer(keep_ratio=1.0, noise_start=0.0, noise_end=0.0)
