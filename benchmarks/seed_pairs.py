"""A recipe's two memory modes compared over several training seeds.

One stateful checkpoint against its stateless twin says how those two checkpoints differ; whether
the recipe (stateful training) buys anything needs several training seeds, because retraining with
another seed moves the figures as much as the memory mode does. Give each seed's official (or `val`)
results files for both modes, in the same seed order and on the same scenes:

    python benchmarks/seed_pairs.py \\
        --stateful runs/official/seed0-stateful/results.json runs/official/seed1-stateful/results.json \\
        --stateless runs/official/seed0-stateless/results.json runs/official/seed1-stateless/results.json \\
        [--out FILE.json]

It prints, stateless against stateful (stateless minus, or over, stateful: a positive SR difference
or a ratio under 1 means the twin is ahead):
- each seed's paired comparison (bootstrap over scenes, as `con-bench compare`);
- the seeds pooled: each mode's tasks over all its seeds, paired over scenes, with two CIs: one that
  resamples scenes only (how sure the figure is for these checkpoints) and one that resamples the
  training seeds too, seed pairs drawn whole (how sure it is for the recipe: wide with few seeds).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

from con_bench.errors import ConBenchError, InvalidInput
from con_bench.evaluation.report import same_scenes
from con_bench.evaluation.results import load_results
from con_bench.evaluation.scoring import bootstrap_interval, paired_comparison, per_env_sums
from con_bench.files import write_json_atomic

BOOTSTRAP_SEED = 0
BOOTSTRAP_SAMPLES = 2000
FIGURES = ("success_rate", "steps_to_goal", "spl")


def pooled_comparison(
    stateful: list[list[dict]], stateless: list[list[dict]], scenes: list[int], stream_steps: int
) -> dict:
    """Stateless against stateful with every training seed's tasks pooled per mode: per figure both
    values, the difference and the ratio, each with a scene-resampling CI (``ci``) and a CI that
    resamples the seed pairs too (``ci_seeds``)."""
    if len(stateful) != len(stateless) or not stateful:
        raise InvalidInput(f"give as many stateless runs as stateful ones (got {len(stateful)} and {len(stateless)})")
    rng = np.random.default_rng(BOOTSTRAP_SEED)
    n_seeds, n_scenes = len(stateful), len(scenes)
    scene_draws = rng.integers(n_scenes, size=(BOOTSTRAP_SAMPLES, n_scenes))
    seed_draws = rng.integers(n_seeds, size=(BOOTSTRAP_SAMPLES, n_seeds))
    sums = [[per_env_sums(tasks, scenes, stream_steps) for tasks in mode] for mode in (stateful, stateless)]
    out: dict = {"training_seeds": n_seeds, "scenes": n_scenes}
    all_seeds = np.broadcast_to(np.arange(n_seeds), (BOOTSTRAP_SAMPLES, n_seeds))
    for figure in FIGURES:
        # [mode, training seed, scene] sums and counts
        num = np.array([[s[figure][0] for s in mode] for mode in sums])
        den = np.array([[s[figure][1] for s in mode] for mode in sums])
        with np.errstate(invalid="ignore", divide="ignore"):
            value = num.sum(axis=(1, 2)) / den.sum(axis=(1, 2))
            scenes_only = resampled_means(num, den, all_seeds, scene_draws)
            seeds_too = resampled_means(num, den, seed_draws, scene_draws)
            entry = {"stateful": float(value[0]), "stateless": float(value[1])}
            for label, combine in (("difference", np.subtract), ("ratio", np.divide)):
                entry[label] = {
                    "value": float(combine(value[1], value[0])),
                    "ci": interval(combine(scenes_only[1], scenes_only[0])),
                    "ci_seeds": interval(combine(seeds_too[1], seeds_too[0])),
                }
        out[figure] = entry
    return out


def resampled_means(num: np.ndarray, den: np.ndarray, seed_draws: np.ndarray, scene_draws: np.ndarray) -> np.ndarray:
    """[mode, replicate]: each bootstrap replicate's pooled figure, from [mode, seed, scene] sums and
    counts; a replicate's seeds and scenes are drawn once for both modes, so the pairing holds."""
    modes, replicates, n_seeds, n_scenes = 2, *seed_draws.shape, num.shape[2]
    scenes = np.broadcast_to(scene_draws[None, :, None, :], (modes, replicates, n_seeds, n_scenes))
    total = [np.take_along_axis(a[:, seed_draws], scenes, axis=3).sum(axis=(2, 3)) for a in (num, den)]
    return total[0] / total[1]


def interval(boot: np.ndarray) -> list[float]:
    return bootstrap_interval(boot[np.isfinite(boot)], confidence=0.95)


def load_pairs(stateful_paths: list[Path], stateless_paths: list[Path]) -> tuple[list[dict], list[dict], list[int]]:
    if len(stateful_paths) != len(stateless_paths) or not stateful_paths:
        raise InvalidInput(
            f"--stateful and --stateless take one results file per training seed, in the same order "
            f"(got {len(stateful_paths)} and {len(stateless_paths)})"
        )
    stateful = [load_results(p) for p in stateful_paths]
    stateless = [load_results(p) for p in stateless_paths]
    reference = stateful[0]
    for path, run in zip([*stateful_paths, *stateless_paths], [*stateful, *stateless]):
        why = same_scenes(reference, run)
        if why is not None:
            raise InvalidInput(f"{path} is not on the scenes of {stateful_paths[0]}: {why}")
        if not run["complete"]:
            raise InvalidInput(f"{path} is not a complete run")
    return stateful, stateless, list(reference.get("finished_seeds", reference["seeds"]))


def ci_text(entry: dict, signed: bool, key: str = "ci") -> str:
    low, high = entry[key]
    form = "+.3f" if signed else ".3f"
    return f"[{low:{form}}, {high:{form}}]"


def report(stateful: list[dict], stateless: list[dict], scenes: list[int], labels: list[str]) -> tuple[str, dict]:
    lines = ["stateless against stateful (difference = stateless - stateful, ratio = stateless / stateful):"]
    per_seed = []
    for label, a, b in zip(labels, stateful, stateless):
        paired = paired_comparison(a["tasks"], b["tasks"], scenes, a["protocol"]["steps"])
        per_seed.append({"label": label, **{f: paired[f] for f in FIGURES}})
        sr, steps, spl = (paired[f] for f in FIGURES)
        lines.append(
            f"  {label}: SR {sr['reference']:.3f} vs {sr['other']:.3f}, difference {sr['difference']['value']:+.3f} "
            f"{ci_text(sr['difference'], True)}; steps {steps['reference']:.1f} vs {steps['other']:.1f}, "
            f"ratio x{steps['ratio']['value']:.3f} {ci_text(steps['ratio'], False)}; "
            f"SPL difference {spl['difference']['value']:+.3f} {ci_text(spl['difference'], True)}"
        )
    pooled = pooled_comparison(
        [r["tasks"] for r in stateful], [r["tasks"] for r in stateless], scenes, stateful[0]["protocol"]["steps"]
    )
    lines.append(f"  pooled over the {len(stateful)} seeds (CI over scenes; CI over seeds and scenes):")
    for figure, name, kind in (
        ("success_rate", "SR", "difference"),
        ("steps_to_goal", "steps", "ratio"),
        ("spl", "SPL", "difference"),
    ):
        e, signed, digits = pooled[figure], kind == "difference", 1 if figure == "steps_to_goal" else 3
        value = f"{e[kind]['value']:+.3f}" if signed else f"x{e[kind]['value']:.3f}"
        lines.append(
            f"    {name} {e['stateful']:.{digits}f} vs {e['stateless']:.{digits}f}, {kind} {value} "
            f"{ci_text(e[kind], signed)}; {ci_text(e[kind], signed, 'ci_seeds')}"
        )
    return "\n".join(lines), {"per_seed": per_seed, "pooled": pooled}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--stateful", type=Path, nargs="+", required=True, help="one results file per seed")
    parser.add_argument("--stateless", type=Path, nargs="+", required=True, help="the twins', same seed order")
    parser.add_argument("--out", type=Path, help="also write the figures to this JSON file")
    args = parser.parse_args(argv)
    try:
        stateful, stateless, scenes = load_pairs(args.stateful, args.stateless)
    except ConBenchError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    labels = [
        f"pair {i} ({a.parent.name} / {b.parent.name})" for i, (a, b) in enumerate(zip(args.stateful, args.stateless))
    ]
    text, figures = report(stateful, stateless, scenes, labels)
    print(text)
    if args.out:
        write_json_atomic(args.out, figures)
    return 0


if __name__ == "__main__":
    sys.exit(main())
