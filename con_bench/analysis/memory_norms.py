"""``con-bench analyze-memory``: the norm of a recurrent agent's memory along long streams.

The paper's memory analysis (its Fig. 5): a navigator that keeps one memory for a whole stream must
keep that memory in a steady range, neither fading nor blowing up as the stream goes on. For each
agent the analysis runs ``n_envs`` streams of ``steps`` steps (and one stream of ``long_steps`` to
show the norm stays bounded), records after every step the Frobenius norm of each layer's memory
state, and reports per layer the relative standard deviation over a stream,

    RSD = std_t(norm_t) / mean_t(norm_t)     (population std, over all steps of the stream),

averaged over the streams. A lower RSD means a steadier memory; the paper finds stateful training
gives a lower RSD than stateless training.

An agent qualifies if it has ``act_batch`` and ``memory_norms()`` (the layers x streams norms after
the last step) and says ``recurrent = True``: the bundled StateLinFormer agents do; SPOC (its
context is a window, not a state) and the random agent do not, and get an error naming why.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from con_bench.agent import AgentError, LoadedAgent, load_agent
from con_bench.envs.splits import OFFICIAL, Protocol
from con_bench.envs.task_stream import public_info
from con_bench.errors import InvalidInput
from con_bench.evaluation.evaluator import agent_spec, make_eval_env
from con_bench.files import write_bytes_atomic
from con_bench.streams.runner import run_streams


@dataclass
class MemorySettings:
    agent_paths: list[Path]
    out_dir: Path
    env_id: str = "ConMaze-v0"
    n_envs: int = 4
    steps: int = 5000
    long_steps: int = 20000  # one further stream this long; 0 skips it
    split: str = "test"


def relative_std(norms: np.ndarray) -> np.ndarray:
    """(T, L, B) norms -> (L, B) RSD over the T steps (0 for a memory that stays all zero)."""
    mean = norms.mean(axis=0)
    return np.divide(norms.std(axis=0), mean, out=np.zeros_like(mean), where=mean > 0)


def load_recurrent_agent(path: Path, env_id: str, protocol: Protocol) -> LoadedAgent:
    loaded = load_agent(path, agent_spec(env_id, protocol))
    agent = loaded.agent
    if not (getattr(agent, "recurrent", False) and callable(getattr(agent, "memory_norms", None))):
        raise AgentError(
            f"agent {loaded.name!r} ({path}) has no recurrent memory state to analyse: it needs act_batch, "
            "memory_norms() and recurrent = True (StateLinFormer agents have them; a windowed Transformer "
            "such as SPOC, or a memoryless agent, does not)"
        )
    if not loaded.batched:
        raise AgentError(f"agent {loaded.name!r} ({path}) has no act_batch; the analysis steps streams together")
    return loaded


def record_norms(loaded: LoadedAgent, env_id: str, protocol: Protocol, seeds: list[int], progress=None) -> np.ndarray:
    """Run ``seeds`` in lockstep for ``protocol.steps`` steps; (T, L, B) memory norms after each step."""
    envs = make_eval_env(env_id, protocol, privileged=False, num_envs=len(seeds))
    loaded.reset(seeds)
    norms = []

    def act(step: int, observations: dict, infos: list[dict]) -> np.ndarray:
        actions = np.asarray(loaded.agent.act_batch(observations, [public_info(i, privileged=False) for i in infos]))
        norms.append(np.asarray(loaded.agent.memory_norms(), dtype=np.float64))
        return actions

    run_streams(envs, seeds, act, protocol.steps, None if progress is None else lambda *_: progress(len(seeds)))
    envs.close()
    return np.stack(norms)


def analyze(settings: MemorySettings, show_progress: bool = True) -> dict:
    """Record, score and plot every agent; writes ``memory.json``, ``memory_norms.npz`` and
    ``memory_norms.png`` under ``out_dir`` and returns the report."""
    from con_bench.progress import progress_bar

    if settings.env_id not in OFFICIAL:
        raise InvalidInput(f"no protocol for env {settings.env_id!r}; known: {sorted(OFFICIAL)}")
    for name in ("n_envs", "steps"):
        if getattr(settings, name) < 1:
            raise InvalidInput(f"{name} must be >= 1, got {getattr(settings, name)}")
    if settings.long_steps < 0:
        raise InvalidInput(f"long_steps must be >= 0, got {settings.long_steps}")
    task_max_steps = OFFICIAL[settings.env_id].task_max_steps
    short = Protocol(settings.env_id, settings.split, settings.n_envs, settings.steps, task_max_steps)
    seeds = short.seeds()  # raises a ValueError naming the split when it has too few scenes
    long = None  # long_steps 0: no long stream
    if settings.long_steps:
        long = Protocol(settings.env_id, settings.split, 1, settings.long_steps, task_max_steps, settings.n_envs)
    long_seed = long.seeds() if long else []
    loaded = [load_recurrent_agent(Path(p), settings.env_id, short) for p in settings.agent_paths]
    out = Path(settings.out_dir)
    out.mkdir(parents=True, exist_ok=True)
    total = len(loaded) * (settings.n_envs * settings.steps + settings.long_steps)
    bar = progress_bar(total=total, unit="step", desc="memory norms", disable=not show_progress)
    report, arrays = {"env_id": settings.env_id, "split": settings.split, "agents": []}, {}
    for i, agent in enumerate(loaded):
        norms = record_norms(agent, settings.env_id, short, seeds, bar.update)
        rsd = relative_std(norms)
        entry = {
            "name": agent.name,
            "agent_file": str(agent.path),
            "agent_sha256": agent.sha256,
            "streams": {"seeds": seeds, "steps": settings.steps},
            "rsd_per_layer": rsd.mean(axis=1).tolist(),
            "rsd": float(rsd.mean()),
            "rsd_per_layer_and_stream": rsd.tolist(),
        }
        arrays[f"agent{i}_norms"] = norms
        if settings.long_steps:
            long_norms = record_norms(agent, settings.env_id, long, long_seed, bar.update)
            arrays[f"agent{i}_long_norms"] = long_norms
            entry["long_stream"] = {
                "seed": long_seed[0],
                "steps": settings.long_steps,
                "rsd_per_layer": relative_std(long_norms)[:, 0].tolist(),
                "max_norm_per_layer": long_norms.max(axis=0)[:, 0].tolist(),
                "final_norm_per_layer": long_norms[-1, :, 0].tolist(),
            }
        report["agents"].append(entry)
    bar.close()
    import io

    buffer = io.BytesIO()
    np.savez_compressed(buffer, **arrays)
    write_bytes_atomic(out / "memory_norms.npz", buffer.getvalue())
    write_bytes_atomic(out / "memory.json", (json.dumps(report, indent=1) + "\n").encode())
    plot_norms(report, arrays, out / "memory_norms.png")
    return report


def memory_table(report: dict) -> str:
    layers = max(len(a["rsd_per_layer"]) for a in report["agents"])
    header = f"{'agent':<34} {'RSD':>7}  " + "  ".join(f"{'L' + str(i):>6}" for i in range(layers))
    lines = [f"memory-state norm RSD on {report['env_id']} ({report['split']} split), lower = steadier", header]
    for a in report["agents"]:
        per_layer = "  ".join(f"{v:6.3f}" for v in a["rsd_per_layer"])
        lines.append(f"{a['name']:<34} {a['rsd']:7.3f}  {per_layer}")
        if "long_stream" in a:
            s = a["long_stream"]
            lines.append(
                f"{'  ' + str(s['steps']) + '-step stream':<34} {np.mean(s['rsd_per_layer']):7.3f}  "
                + "  ".join(f"{v:6.3f}" for v in s["rsd_per_layer"])
                + f"   max norm {max(s['max_norm_per_layer']):.2f}"
            )
    return "\n".join(lines)


def plot_norms(report: dict, arrays: dict, png: Path) -> None:
    from con_bench.evaluation.plots import pyplot, save_figure

    plt = pyplot()
    has_long = any("long_stream" in a for a in report["agents"])
    fig, axes = plt.subplots(1, 2 if has_long else 1, figsize=(12 if has_long else 6.4, 4.0), dpi=120, squeeze=False)
    for i, agent in enumerate(report["agents"]):
        norms = arrays[f"agent{i}_norms"]  # (T, L, B)
        line = axes[0, 0].plot(norms.mean(axis=(1, 2)), label=f"{agent['name']} (RSD {agent['rsd']:.3f})")[0]
        if has_long and f"agent{i}_long_norms" in arrays:
            axes[0, 1].plot(
                arrays[f"agent{i}_long_norms"].mean(axis=(1, 2)), color=line.get_color(), label=agent["name"]
            )
    axes[0, 0].set_title(f"memory norm, mean over layers and {report['agents'][0]['streams']['steps']}-step streams")
    if has_long:
        axes[0, 1].set_title("one long stream")
    for ax in axes[0]:
        ax.set_xlabel("stream step")
        ax.set_ylabel("Frobenius norm of the memory state")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    fig.tight_layout()
    save_figure(fig, png)
