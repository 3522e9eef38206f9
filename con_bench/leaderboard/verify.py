"""``con-bench verify``: check that a results file was earned by navigating, not by knowing the scenes.

1. The agent file's SHA-256 must be the one in the results file.
2. ``k`` public streams, chosen from the results file's own hash, are run again and their task records
   compared with the submitted ones. For a batched agent the whole lockstep group of each chosen
   stream is re-run (a stream's batch is part of its computation). Re-runs on the same platform must
   be identical; across platforms the count is reported, not judged.
3. With the maintainers' key, the results file's protocol is run on as many hidden scenes
   (``integrity.hidden_seeds``) and the consistency rule (``integrity.judge``) compares the hidden
   success rate and steps to goal with the public ones.

4. The memory dividend: the hidden scenes are run again with the agent's memory wiped at every task
   start (its ``forget(streams)``, or ``reset()`` for a single-stream agent without it), and the
   record holds the wiped run's figures and the paired comparison of the two runs (wiped against
   kept, with bootstrap CIs that resample the same scenes in both). A batched agent without
   ``forget`` cannot be wiped stream by stream: its record says "not measured" and why. The
   dividend is shown on the board; it does not enter the verdict or the ranking.

The verdict is ``verified`` when every check passes, ``failed`` otherwise; the record (with the
public re-run counts, the hidden figures and CIs, the memory dividend, the rule, the date and the
con-bench version) is signed with the key. The hidden scenes' seeds and task records are never
written anywhere.
"""

from __future__ import annotations

import hashlib
import tempfile
from dataclasses import dataclass
from datetime import datetime, timezone
from pathlib import Path

import con_bench
from con_bench.envs.splits import Protocol
from con_bench.errors import InvalidInput
from con_bench.evaluation.evaluator import (
    DEFAULT_BATCH_SIZE,
    DEFAULT_STEP_TIME_LIMIT,
    EvalSettings,
    EvaluationError,
    NotForgettable,
    batch_groups,
    evaluate,
)
from con_bench.evaluation.forgetting import ForgetSchedule
from con_bench.evaluation.isolation import ISOLATION_TEXT, Isolation
from con_bench.evaluation.report import figure, signed_figure
from con_bench.evaluation.results import ResultsError, load_results
from con_bench.evaluation.scoring import GOALS_RATE, METRICS, PAIRED_FIGURES, paired_comparison
from con_bench.files import file_sha256
from con_bench.leaderboard.integrity import (
    RULE_TEXT,
    SR_MARGIN,
    STEPS_FACTOR,
    IntegrityError,
    hidden_seeds,
    judge,
    key_id,
    sign,
)
from con_bench.parallel.base import ParallelFields

VERIFICATION_FORMAT = "con-bench-verification"
# 2: public_rerun.judged says whether the re-run could be judged; 3: isolation says how the agent ran;
# 4: memory holds the memory dividend, hidden the goals reached per 1000 steps
VERIFICATION_VERSION = 4
WIPE_AT_TASK_START = ForgetSchedule(at_task_start=True)
DEFAULT_RERUN_STREAMS = 2


@dataclass(frozen=True)
class VerifySettings(ParallelFields):
    """One verification; ``workers``, ``backend`` and ``ray_address`` (keywords) say where the re-runs run
    (``ParallelFields``; on Ray as Ray tasks)."""

    results_path: Path
    agent_path: Path
    key: bytes | None  # None: steps 1 and 2 only (no verdict on the hidden scenes)
    rerun_streams: int = DEFAULT_RERUN_STREAMS
    # The agent always runs in a confined process of its own (con_bench.evaluation.isolation); these
    # are its limits. A call over the time limit, or an agent over the memory limit, fails the run.
    step_time_limit: float | None = DEFAULT_STEP_TIME_LIMIT
    isolation: Isolation = Isolation()


def rerun_choice(results_sha256: str, seeds: list[int], k: int) -> list[int]:
    """The ``k`` public streams to re-run: ordered by a hash of the results file and the seed, so the
    submitter cannot know in advance which ones (short of trying every edit of the file)."""
    order = sorted(seeds, key=lambda s: hashlib.sha256(f"{results_sha256}:{s}".encode()).hexdigest())
    return sorted(order[:k], key=seeds.index)


def _whole_groups(chosen: list[int], seeds: list[int], batch_size: int | None) -> list[int]:
    """The chosen scenes, widened to the whole lockstep groups they sit in (a batched agent's streams
    depend on their group's other streams)."""
    if not batch_size:
        return chosen
    return [s for g in batch_groups(seeds, batch_size) if any(c in g for c in chosen) for s in g]


def _run(
    settings: VerifySettings,
    protocol: Protocol,
    scenes: list[int],
    batch_size: int | None,
    show: bool,
    forget: ForgetSchedule | None = None,
) -> dict:
    with tempfile.TemporaryDirectory(prefix="con-bench-verify-") as work:
        return evaluate(
            EvalSettings(
                agent_path=settings.agent_path,
                protocol=protocol,
                out_dir=Path(work),
                workers=settings.workers,
                batch_size=batch_size or DEFAULT_BATCH_SIZE,
                scene_seeds=tuple(scenes),
                backend=settings.backend,
                ray_address=settings.ray_address,
                step_time_limit=settings.step_time_limit,
                isolation=settings.isolation,
                forget=forget,
            ),
            show_progress=show,
        )


def _hidden_run(settings, protocol, scenes, batch_size, show, forget=None, what="the hidden scenes") -> dict:
    try:
        return _run(settings, protocol, scenes, batch_size, show, forget)
    except EvaluationError as error:  # say which hidden scene by its index: its seed stays secret
        message = str(error).split("\n")[0]
        for i, seed in enumerate(scenes):
            message = message.replace(str(seed), f"<hidden scene {i}>")
        raise IntegrityError(f"the agent failed on {what}, so it cannot be verified: {message}") from None


def memory_dividend(kept: dict, wiped: dict, stream_steps: int) -> dict:
    """The record's ``memory`` field from the two runs on the hidden scenes: the wiped run's figures
    and the paired comparison, wiped against kept (difference = wiped - kept, ratio = wiped / kept)."""
    seeds = kept["seeds"]
    if wiped["seeds"] != seeds:
        raise InvalidInput("the wiped run is not on the kept run's scenes")
    summary = wiped["summary"]
    return {
        "measured": True,
        "wipe": wiped["agent"]["forget"]["wiped_by"],
        "wiped": {
            "environments": summary["environments"],
            "tasks": summary["tasks"],
            **{m: summary[m] for m in PAIRED_FIGURES},
        },
        "paired": paired_comparison(kept["tasks"], wiped["tasks"], seeds, stream_steps),
    }


def verify(settings: VerifySettings, show_progress: bool = True) -> dict:
    """Run the checks; the verification record. Raises IntegrityError or ResultsError (and writes
    nothing) on input that cannot be verified."""
    if settings.rerun_streams < 1:
        raise IntegrityError(f"rerun_streams must be >= 1, got {settings.rerun_streams}")
    results_path, agent_path = Path(settings.results_path), Path(settings.agent_path)
    results = load_results(results_path)
    if not results["tasks"]:
        raise ResultsError(f"results file {results_path} holds no task records: there is nothing to verify")
    if not results["complete"]:
        raise ResultsError(f"results file {results_path} is an incomplete run ({results.get('error')})")
    if not agent_path.is_file():
        raise IntegrityError(f"agent file {agent_path} does not exist")
    if file_sha256(agent_path) != results["agent"]["sha256"]:
        raise IntegrityError(
            f"agent file {agent_path} is not the one that made {results_path} "
            f"(SHA-256 {file_sha256(agent_path)[:12]}..., results file: {results['agent']['sha256'][:12]}...)"
        )
    results_sha = file_sha256(results_path)
    try:
        protocol = Protocol(**results["protocol"])
    except (TypeError, ValueError) as error:  # a results file edited by hand
        raise IntegrityError(f"results file {results_path}: its protocol is not one con-bench runs ({error})") from None
    seeds, batch_size = results["seeds"], results["agent"].get("batch_size")

    chosen = rerun_choice(results_sha, seeds, min(settings.rerun_streams, len(seeds)))
    scenes = _whole_groups(chosen, seeds, batch_size)
    rerun = _run(settings, protocol, scenes, batch_size, show_progress)
    submitted = {s: [t for t in results["tasks"] if t["env_seed"] == s] for s in scenes}
    again = {s: [t for t in rerun["tasks"] if t["env_seed"] == s] for s in scenes}
    identical_tasks = sum(a == b for s in scenes for a, b in zip(submitted[s], again[s]))
    same_platform = results.get("run", {}).get("platform") == rerun["run"]["platform"]
    public_rerun = {
        "chosen_streams": chosen,
        "streams": len(scenes),
        "identical_streams": sum(submitted[s] == again[s] for s in scenes),
        "tasks": sum(len(submitted[s]) for s in scenes),
        "identical_tasks": identical_tasks,
        "platform": rerun["run"]["platform"],
        "submitted_platform": results.get("run", {}).get("platform"),
        # Floating-point libraries differ across platforms, so only a same-platform re-run is judged.
        "judged": same_platform,
    }
    public_rerun["pass"] = public_rerun["identical_streams"] == len(scenes) or not same_platform
    isolation = rerun["run"]["isolation"]
    if settings.key is None:
        return build_record(results, results_sha, public_rerun, None, None, isolation)
    scenes = hidden_seeds(settings.key, len(seeds))
    hidden = _hidden_run(settings, protocol, scenes, batch_size, show_progress)
    try:
        wiped = _hidden_run(
            settings, protocol, scenes, batch_size, show_progress, WIPE_AT_TASK_START, "the hidden scenes wiped"
        )
    except NotForgettable as error:  # a batched agent without forget(streams): its memory cannot be wiped
        memory = {"measured": False, "reason": str(error).split(" (see ")[0]}
    else:
        memory = memory_dividend(hidden, wiped, protocol.steps)
    return build_record(results, results_sha, public_rerun, hidden["summary"], settings.key, isolation, memory)


def build_record(
    results: dict,
    results_sha: str,
    public_rerun: dict,
    hidden_summary: dict | None,
    key: bytes | None,
    isolation: str | None = None,
    memory: dict | None = None,
) -> dict:
    """The verification record of a results file, from its public re-run and (with the key) the
    scorer's summary of the hidden scenes; signed with the key. ``isolation``: how the agent ran
    (``Isolation`` levels; None for a record made before verify isolated agents); ``memory``: the
    memory dividend (``memory_dividend``, or not measured and why)."""
    metrics = METRICS
    record = {
        "format": VERIFICATION_FORMAT,
        "format_version": VERIFICATION_VERSION,
        "results_sha256": results_sha,
        "agent_sha256": results["agent"]["sha256"],
        "env_id": results["env"]["id"],
        "public_rerun": public_rerun,
        "public": {m: results["summary"][m] for m in metrics},
        "hidden": None,
        "rule": {"text": RULE_TEXT, "sr_margin": SR_MARGIN, "steps_factor": STEPS_FACTOR},
        "checks": None,
        "key_id": None,
        "date": datetime.now(timezone.utc).date().isoformat(),
        "con_bench_version": con_bench.__version__,
        "verdict": "unverified",
        "signature": None,
    }
    if isolation is not None:
        record["isolation"] = isolation
    if hidden_summary is None or key is None:
        return record
    record["hidden"] = {
        "environments": hidden_summary["environments"],
        "tasks": hidden_summary["tasks"],
        **{m: hidden_summary[m] for m in (*metrics, GOALS_RATE) if m in hidden_summary},
    }
    if memory is not None:
        record["memory"] = memory
    record["checks"] = judge(results["summary"], hidden_summary)
    passed = public_rerun["pass"] and all(c["pass"] for c in record["checks"].values())
    record["verdict"] = "verified" if passed else "failed"
    record["key_id"] = key_id(key)
    record["signature"] = sign(record, key)
    return record


def memory_line(memory: dict | None) -> str:
    """The memory dividend in one line: how much worse the agent does with its memory wiped at every
    task start, on the same hidden scenes."""
    if memory is None:
        return "memory dividend: not measured (a record made before con-bench measured it)"
    if not memory["measured"]:
        return f"memory dividend: not measured ({memory['reason']})"
    paired = memory["paired"]
    return (
        f"memory dividend (wiped at every task start by {memory['wipe']}(), paired over "
        f"{paired['environments']} hidden scenes): steps to goal x{figure(paired['steps_to_goal']['ratio'], 2)} "
        f"wiped/kept, SR {signed_figure(paired['success_rate']['difference'])}, "
        f"SPL {signed_figure(paired['spl']['difference'])}, "
        f"goals per 1000 steps {signed_figure(paired[GOALS_RATE]['difference'], 2)} (wiped - kept)"
    )


def verification_table(record: dict) -> str:
    """The verdict and what it rests on, for the terminal."""
    rerun = record["public_rerun"]
    platform_note = (
        "same platform as the submission"
        if rerun["submitted_platform"] == rerun["platform"]
        else f"submitted on {rerun['submitted_platform'] or 'an unrecorded platform'}, re-run on {rerun['platform']}: "
        "counted, not judged"
    )
    lines = [
        f"agent file: SHA-256 matches ({record['agent_sha256'][:12]}...)",
        f"public re-run: {rerun['identical_streams']}/{rerun['streams']} streams and "
        f"{rerun['identical_tasks']}/{rerun['tasks']} task records identical ({platform_note})",
    ]
    if record["hidden"] is None:
        lines.append("hidden scenes: not run (no key)")
    else:
        public, checks = record["public"], record["checks"]
        for metric, label, digits in (("success_rate", "SR", 3), ("steps_to_goal", "steps to goal", 1)):
            check = checks[metric]
            relation = ">=" if metric == "success_rate" else "<="
            value = public[metric]["value"]
            lines.append(
                f"{label}: public {value:.{digits}f}, hidden {check['hidden']:.{digits}f} "
                f"(needs {relation} {check['bound']:.{digits}f}): {'pass' if check['pass'] else 'FAIL'}"
                if check["hidden"] is not None and check["bound"] is not None and value is not None
                else f"{label}: no figure: FAIL"
            )
        lines.append(f"rule: {record['rule']['text']}")
        if GOALS_RATE in record["hidden"]:
            lines.append(f"hidden goals per 1000 steps: {figure(record['hidden'][GOALS_RATE], 2)}")
        lines.append(memory_line(record.get("memory")))
    isolation = record.get("isolation")
    if isolation is not None:
        lines.append(f"agent isolation: {isolation} ({ISOLATION_TEXT.get(isolation.split('+')[0], '')})")
    lines.append(f"verdict: {record['verdict']}")
    return "\n".join(lines)
