"""The leaderboard: ``leaderboard/leaderboard.json``, checked against ``leaderboard/schema.json``.

``submit`` accepts a results file only if it is a complete run of the official protocol on the
``test`` seeds and every figure in it is what the scorer recomputes from its own task records. The
full results file is stored as ``leaderboard/results/<sha256>.json`` beside the entry, so anyone can
re-score an entry (``con-bench leaderboard check``). Both files are replaced atomically, results
file first, so the JSON never names a file that is not there.

Writes are serialised: every change (submit, attach, rotate_key, migrate) holds the board's OS lock
(``.leaderboard.lock`` beside ``leaderboard.json``) from the read to the atomic replace, so writers
started together queue and each change lands on the board the one before it left. A results file no
entry names (an orphan: a submit that died between its two writes) is reported by ``check``.

Ranking (``rank``, ``standing``): only entries verified with the key the board names
(``ranking_key_id``) are ranked, and by their **hidden-split** figures (success rate, then SPL, then
fewer steps to goal; an exact tie keeps the earlier submission first), because those are the figures
no agent can know in advance. Unverified entries and entries verified with another key wait apart;
privileged entries (they read ground truth), human baselines and failed verifications are listed
apart as today.

Schema version 3 names ``ranking_key_id``, the id of the maintainers' key whose hidden scenes rank
the board (``null`` until the first record is attached). Every entry has a ``verification`` field:
null until the maintainers run ``con-bench verify`` with that key, then the signed record
(``con_bench.leaderboard.verify``). Version 4 adds goals reached per 1000 steps to each entry's
summary and curve, rescored from the stored results files. Older files are read as version 4
(``con-bench leaderboard migrate`` rewrites them).
"""

from __future__ import annotations

import textwrap
from collections.abc import Iterator
from contextlib import contextmanager
from datetime import datetime, timezone
from pathlib import Path

import jsonschema

from con_bench.envs.splits import OFFICIAL, Protocol, official_protocol
from con_bench.errors import InvalidInput
from con_bench.evaluation.report import aligned, figure
from con_bench.evaluation.results import load_results, with_current_scores
from con_bench.evaluation.scoring import DEFAULT_CONTEXT_BIN, GOALS_RATE, LATER_FIGURES, PAIRED_FIGURES, score
from con_bench.files import bytes_sha256, file_sha256, hold_lock, read_json, write_bytes_atomic, write_json_atomic
from con_bench.leaderboard.integrity import judge, key_id, signature_valid

SCHEMA_VERSION = 4
DEFAULT_DIR = Path("leaderboard")
LOCK_FILE = ".leaderboard.lock"
LOCK_TIMEOUT_SECONDS = 120.0  # a change holds the lock for well under a second; a queue of them clears in this


class LeaderboardError(InvalidInput):
    """A leaderboard file or a submission is not acceptable; the message says which part and why."""


def _expected_protocol(results: dict, origin: str) -> Protocol:
    """The official protocol; for a human baseline, the official one on its first n test scenes
    with streams of at most the official length (people play fewer steps)."""
    env_id = results["env"]["id"]
    try:
        official = official_protocol(env_id)
    except ValueError as error:
        raise LeaderboardError(f"{origin}: {error}") from None
    if not results["agent"].get("human"):
        return official
    played = results["protocol"]
    n_envs, steps = played.get("n_envs"), played.get("steps")
    if not (isinstance(n_envs, int) and 1 <= n_envs <= official.n_envs and isinstance(steps, int)):
        raise LeaderboardError(f"{origin}: a human baseline plays 1 to {official.n_envs} official test scenes")
    if not 1 <= steps <= official.steps:
        raise LeaderboardError(f"{origin}: a human baseline plays at most {official.steps} steps per stream")
    return Protocol(env_id, "test", n_envs, steps, official.task_max_steps, 0)


def check_results(results: dict, origin: str) -> None:
    """Refuse anything but a complete official run (or human baseline) whose figures match its own
    task records."""
    env_id = results["env"]["id"]
    official = _expected_protocol(results, origin)
    if not results["agent"].get("human") and not results["agent"].get("sha256"):
        raise LeaderboardError(
            f"{origin}: the run names no agent file (an agent object evaluated from Python): evaluate the "
            "agent file with con-bench evaluate, so the maintainers can verify it"
        )
    if results["agent"].get("forget"):
        raise LeaderboardError(
            f"{origin}: the run wiped the agent's memory on a schedule ({results['agent']['forget']}); "
            "such a run is a memory analysis, not an entry: evaluate without --forget-every/--forget-at-task-start"
        )
    if results["protocol"] != official.to_dict():
        raise LeaderboardError(
            f"{origin}: protocol {results['protocol']} is not the official one for {env_id} ({official.to_dict()})"
        )
    if results["seeds"] != official.seeds() or results.get("finished_seeds") != official.seeds():
        raise LeaderboardError(f"{origin}: seeds are not the official test seeds of {env_id}")
    if not results["complete"] or results.get("error"):
        raise LeaderboardError(f"{origin}: the run is incomplete ({results.get('error') or 'streams missing'})")
    _check_streams(results, origin, official.steps, official.task_max_steps)
    context_bin = results["curves"].get("context_bin", DEFAULT_CONTEXT_BIN)
    rescored = score(results["tasks"], results["seeds"], official.steps, context_bin)
    for part in ("summary", "curves"):
        expected = _as_written_then(rescored[part], results[part])
        if expected != results[part]:
            field = _first_difference(expected, results[part], part)
            raise LeaderboardError(f"{origin}: '{field}' does not match what its task records score to")


def _as_written_then(rescored, stored):
    """The rescored figures without those the scorer added after ``stored`` was written
    (``scoring.LATER_FIGURES``): an older results file is checked on the figures it holds."""
    if isinstance(rescored, dict) and isinstance(stored, dict):
        return {
            k: _as_written_then(v, stored.get(k)) for k, v in rescored.items() if k in stored or k not in LATER_FIGURES
        }
    if isinstance(rescored, list) and isinstance(stored, list) and len(rescored) == len(stored):
        return [_as_written_then(a, b) for a, b in zip(rescored, stored)]
    return rescored


def _check_streams(results: dict, origin: str, steps: int, cap: int) -> None:
    """Task records must tile each stream: consecutive, capped, only the last one cut off."""
    by_seed: dict[int, list[dict]] = {}
    for task in results["tasks"]:
        by_seed.setdefault(task["env_seed"], []).append(task)
    for seed in results["seeds"]:
        tasks = by_seed.get(seed, [])
        step = 0
        for k, task in enumerate(tasks):
            where = f"{origin}: env seed {seed} task {k}"
            if task["task_index"] != k or task["start_step"] != step:
                raise LeaderboardError(f"{where}: tasks do not follow one another")
            if not 1 <= task["steps"] <= cap or (task["timeout"] and task["steps"] != cap):
                raise LeaderboardError(f"{where}: {task['steps']} steps is impossible with a cap of {cap}")
            if task["success"] + task["timeout"] + task["cut_off"] != 1 or (task["cut_off"] and k != len(tasks) - 1):
                raise LeaderboardError(
                    f"{where}: a task ends in exactly one of success, timeout or cut off (last only)"
                )
            step += task["steps"]
        if step > steps or (tasks and tasks[-1]["cut_off"] and step != steps):
            raise LeaderboardError(f"{origin}: env seed {seed}: tasks cover {step} steps of a {steps}-step stream")


def _first_difference(a, b, path: str) -> str:
    if isinstance(a, dict) and isinstance(b, dict):
        for key in sorted(set(a) | set(b)):
            if a.get(key) != b.get(key):
                return _first_difference(a.get(key), b.get(key), f"{path}.{key}")
    if isinstance(a, list) and isinstance(b, list) and len(a) == len(b):
        for i, (x, y) in enumerate(zip(a, b)):
            if x != y:
                return _first_difference(x, y, f"{path}[{i}]")
    return path


def migrate(data: dict) -> dict:
    """A leaderboard file of schema version 1 or 2 as version 3 (unchanged if 3 or later); version 3
    to 4 needs the results files (``Leaderboard.load``)."""
    if not (isinstance(data, dict) and isinstance(data.get("entries"), list)):
        return data
    if data.get("schema_version") == 1:
        entries = [{**e, "human": False, "verification": None} if isinstance(e, dict) else e for e in data["entries"]]
        data = {"schema_version": 2, "entries": entries}
    if data.get("schema_version") == 2:
        # Version 2 named no ranking key: take the one key every record was made with, if there is one.
        ids = {
            (e.get("verification") or {}).get("key_id")
            for e in data["entries"]
            if isinstance(e, dict) and isinstance(e.get("verification"), dict)
        }
        ranking = ids.pop() if len(ids) == 1 else None
        data = {"schema_version": 3, "ranking_key_id": ranking, "entries": data["entries"]}
    return data


def check_verification(entry: dict, where: str, key: bytes | None = None) -> str | None:
    """A verification record must belong to its entry and its verdict follow from its own figures;
    with the key, its signature must be the maintainers'. Returns a note when the record was made with
    another key than ``key`` (a key rotation, not a forgery: its signature cannot be checked here)."""
    record = entry["verification"]
    if record is None:
        return None
    for field in ("results_sha256", "agent_sha256", "env_id"):
        if record[field] != entry[field]:
            raise LeaderboardError(f"{where}: verification.{field} is not the entry's")
    public = {m: entry["summary"][m] for m in ("success_rate", "steps_to_goal", "spl")}
    if record["public"] != public:
        raise LeaderboardError(f"{where}: verification.public does not match the entry's figures")
    if record["hidden"] is None or record["checks"] is None or record["key_id"] is None:
        raise LeaderboardError(f"{where}: verification has no hidden-scene figures (a --public-only record)")
    if record["checks"] != judge(public, record["hidden"]):
        raise LeaderboardError(f"{where}: verification.checks do not follow from its figures and the rule")
    rerun, judged = record["public_rerun"], rerun_judged(record)
    if rerun.get("judged", judged) != judged:
        raise LeaderboardError(f"{where}: verification.public_rerun.judged does not follow from its platforms")
    if rerun["pass"] != (rerun["identical_streams"] == rerun["streams"] or not judged):
        raise LeaderboardError(f"{where}: verification.public_rerun.pass does not follow from its counts")
    _check_memory(record, where)
    passed = rerun["pass"] and all(c["pass"] for c in record["checks"].values())
    if record["verdict"] != ("verified" if passed else "failed"):
        raise LeaderboardError(f"{where}: verification.verdict {record['verdict']!r} does not follow from its checks")
    if key is None:
        return None
    if record["key_id"] != key_id(key):
        return f"{where}: verified with another key ({record['key_id']}); not ranked until re-verified with this one"
    if not signature_valid(record, key):
        raise LeaderboardError(f"{where}: verification.signature is not valid: the record was changed or forged")
    return None


def _check_memory(record: dict, where: str) -> None:
    """The memory dividend's paired figures must be the hidden run's (kept) and the wiped run's."""
    memory = record.get("memory")
    if memory is None or not memory["measured"]:
        return
    paired = memory["paired"]
    if (
        paired["environments"] != record["hidden"]["environments"]
        or memory["wiped"]["environments"] != paired["environments"]
    ):
        raise LeaderboardError(f"{where}: verification.memory is not on the hidden run's scenes")
    for figure_name in PAIRED_FIGURES:
        for side, source in (("reference", record["hidden"]), ("other", memory["wiped"])):
            if figure_name not in source:
                continue
            stated, value = paired[figure_name][side], source[figure_name]["value"]
            if (stated is None) != (value is None) or (stated is not None and abs(stated - value) > 1e-6):
                raise LeaderboardError(
                    f"{where}: verification.memory.paired.{figure_name}.{side} is not the "
                    f"{'hidden' if side == 'reference' else 'wiped'} run's figure"
                )


def rerun_judged(record: dict) -> bool:
    """Whether the public re-run was judged: only a re-run on the submission's platform must be
    identical (format-1 records do not say, so it is read off their platforms)."""
    rerun = record["public_rerun"]
    return rerun["submitted_platform"] == rerun["platform"]


def make_entry(
    results: dict,
    sha256: str,
    name: str,
    authors: list[str],
    url: str,
    date: str | None = None,
    verification: dict | None = None,
) -> dict:
    results = with_current_scores(results)
    curve = [
        {k: b[k] for k in ("start", "end", "tasks", "success_rate", "steps_to_goal", "spl", GOALS_RATE)}
        for b in results["curves"]["by_context"]
    ]
    return {
        "name": name,
        "authors": list(authors),
        "url": url,
        "env_id": results["env"]["id"],
        "env_version": results["env"]["version"],
        "protocol": results["protocol"],
        "con_bench_version": results["con_bench_version"],
        "date": date or datetime.now(timezone.utc).date().isoformat(),
        "privileged": results["agent"]["privileged"],
        "human": bool(results["agent"].get("human", False)),
        "agent_sha256": results["agent"]["sha256"],
        "summary": results["summary"],
        "curve": curve,
        "results_sha256": sha256,
        "results_file": f"results/{sha256}.json",
        "verification": verification,
    }


RANKED = "ranked"
STANDINGS = {  # every entry is in exactly one group; the table and the page list them in this order
    RANKED: "ranked (verified; ordered by the hidden scenes)",
    "awaiting verification": "awaiting verification (not ranked)",
    "awaiting re-verification": "awaiting re-verification with the current key (not ranked)",
    "privileged": "reference bounds (privileged, not ranked)",
    "human": "human baseline (not ranked)",
    "failed": "failed verification (not ranked)",
}


def standing(entry: dict, ranking_key_id: str | None) -> str:
    """Which group of the board an entry is listed in (a key of ``STANDINGS``)."""
    record = entry["verification"]
    if record is not None and record["verdict"] == "failed":
        return "failed"
    if entry["human"]:
        return "human"
    if entry["privileged"]:
        return "privileged"
    if record is None or record["verdict"] != "verified":
        return "awaiting verification"
    if record["key_id"] != ranking_key_id:
        return "awaiting re-verification"
    return RANKED


def ranking_figures(entry: dict) -> dict:
    """The figures an entry is ordered by: its hidden-scene ones once verified, else its public ones
    (only the unranked groups hold unverified entries)."""
    record = entry["verification"]
    return record["hidden"] if record is not None and record["hidden"] is not None else entry["summary"]


def rank(entries: list[dict]) -> list[dict]:
    """Success rate, then SPL, then fewer steps to goal (of ``ranking_figures``). The sort is stable,
    so an exact tie keeps the leaderboard file's order: the earlier submission first."""

    def key(e: dict):
        s = ranking_figures(e)
        value = lambda m, default: default if s[m]["value"] is None else s[m]["value"]  # noqa: E731
        return (-value("success_rate", -1.0), -value("spl", -1.0), value("steps_to_goal", float("inf")))

    return sorted(entries, key=key)


class Leaderboard:
    def __init__(self, directory: str | Path = DEFAULT_DIR, lock_timeout: float = LOCK_TIMEOUT_SECONDS):
        self.directory = Path(directory)
        self.path = self.directory / "leaderboard.json"
        self.schema_path = self.directory / "schema.json"
        self.lock_timeout = lock_timeout
        self.orphans: list[Path] = []

    @contextmanager
    def _locked(self) -> Iterator[None]:
        """Hold the board's lock: what is read inside is what the write inside replaces."""
        self._check_folder()
        with hold_lock(
            self.directory / LOCK_FILE,
            f"leaderboard {self.path}",
            self.lock_timeout,
            advice="run the command again once it has finished",
        ):
            yield

    def _check_folder(self) -> None:
        if not self.directory.is_dir():
            raise LeaderboardError(f"leaderboard folder {self.directory} does not exist (pass --leaderboard DIR)")

    def _validator(self) -> jsonschema.Draft202012Validator:
        schema = read_json(self.schema_path, "leaderboard schema", LeaderboardError)
        return jsonschema.Draft202012Validator(schema)

    def load(self) -> list[dict]:
        """The entries, each checked against the schema; a clear error names the entry and field. A
        folder without ``leaderboard.json`` is a board with no entries yet; a missing folder is an error
        (a typo or a command run outside a checkout must not look like an empty board)."""
        self._check_folder()
        self.ranking_key_id, self.migrated, self.notes = None, False, []
        if not self.path.exists():
            return []
        data = read_json(self.path, "leaderboard", LeaderboardError)
        self.migrated = isinstance(data, dict) and data.get("schema_version") != SCHEMA_VERSION
        data = migrate(data)
        if isinstance(data, dict) and data.get("schema_version") == 3:
            data = self._rescored(data)
        errors = sorted(self._validator().iter_errors(data), key=lambda e: list(e.absolute_path))
        if errors:
            raise LeaderboardError(_describe_schema_error(self.path, data, errors[0]))
        self.ranking_key_id = data["ranking_key_id"]
        return data["entries"]

    def _rescored(self, data: dict) -> dict:
        """A version-3 file as version 4: each entry's summary and curve as its results file scores
        to the current format (they gain goals reached per 1000 steps; every other figure is unchanged)."""
        entries = []
        for i, entry in enumerate(data["entries"]):
            scored_already = isinstance(entry, dict) and GOALS_RATE in (entry.get("summary") or {})
            if isinstance(entry, dict) and isinstance(entry.get("results_file"), str) and not scored_already:
                path = self.directory / entry["results_file"]
                if not path.is_file():
                    raise LeaderboardError(
                        f"{self.path}: entry {i} ({entry.get('name')!r}): results file {path} is missing, so the "
                        f"version-3 entry cannot be read as version {SCHEMA_VERSION}"
                    )
                scored = make_entry(load_results(path), "0" * 64, "x", [], "")
                entry = {**entry, "summary": scored["summary"], "curve": scored["curve"]}
            entries.append(entry)
        return {**data, "schema_version": SCHEMA_VERSION, "entries": entries}

    def check(self, key: bytes | None = None) -> list[dict]:
        """Load, then verify every entry's stored results file: present, same SHA-256, and scoring to
        the entry's figures; and its verification record (signatures too, given the key). Records made
        with another key than ``key`` are listed in ``self.notes``, not refused; results files that no
        entry names in ``self.orphans`` (read under the lock, so a submit in progress is not one)."""
        entries = self.load()
        if key is not None and self.ranking_key_id not in (None, key_id(key)):
            raise LeaderboardError(
                f"{self.path} ranks by key {self.ranking_key_id}, not by the key given ({key_id(key)}): "
                "pass that key, or rotate the board to this one with con-bench leaderboard rotate-key"
            )
        notes = []
        for i, entry in enumerate(entries):
            where = f"{self.path}: entry {i} ({entry['name']!r})"
            path = self.directory / entry["results_file"]
            if not path.exists():
                raise LeaderboardError(f"{where}: results file {path} is missing")
            if file_sha256(path) != entry["results_sha256"]:
                raise LeaderboardError(f"{where}: results file {path} does not match results_sha256")
            results = load_results(path)
            check_results(results, str(path))
            expected = make_entry(
                results,
                entry["results_sha256"],
                entry["name"],
                entry["authors"],
                entry["url"],
                entry["date"],
                entry["verification"],
            )
            if expected != entry:
                raise LeaderboardError(
                    f"{where}: field '{_first_difference(expected, entry, 'entry')}' differs from its results file"
                )
            note = check_verification(entry, where, key)
            if note:
                notes.append(note)
        with self._locked():
            named = {entry["results_file"] for entry in self.load()}
            self.orphans = sorted(
                path
                for path in (self.directory / "results").glob("*.json")
                if path.relative_to(self.directory).as_posix() not in named
            )
        self.notes = notes
        return entries

    def _write(self, entries: list[dict], ranking_key_id: str | None) -> None:
        new = {"schema_version": SCHEMA_VERSION, "ranking_key_id": ranking_key_id, "entries": entries}
        errors = list(self._validator().iter_errors(new))
        if errors:
            raise LeaderboardError(_describe_schema_error(self.path, new, errors[0]))
        write_json_atomic(self.path, new)

    def migrate(self) -> bool:
        """Rewrite the file in the current schema version; whether it needed it."""
        with self._locked():
            entries = self.load()
            if self.migrated:
                self._write(entries, self.ranking_key_id)
            return self.migrated

    def rotate_key(self, key: bytes) -> list[dict]:
        """Rank the board by ``key`` from now on: entries verified with the old key wait for
        re-verification with this one (``con-bench verify ... --leaderboard``). The entries whose
        record is made with another key."""
        with self._locked():
            entries = self.load()
            self._write(entries, key_id(key))
        self.ranking_key_id = key_id(key)
        return [e for e in entries if e["verification"] is not None and e["verification"]["key_id"] != key_id(key)]

    def attach(self, record: dict, key: bytes) -> dict:
        """Store a verification record (made with ``key``) in the entry of its results file. The first
        record names the board's ranking key; a record of another key is refused (rotate first)."""
        with self._locked():
            return self._attach(record, key)

    def _attach(self, record: dict, key: bytes) -> dict:
        entries = self.load()
        ranking = self.ranking_key_id or key_id(key)
        if key_id(key) != ranking:
            raise LeaderboardError(
                f"{self.path} ranks by key {ranking}, not by the key given ({key_id(key)}): to change keys, "
                "run con-bench leaderboard rotate-key --key-file NEW first (see docs/leaderboard.md)"
            )
        for i, entry in enumerate(entries):
            if entry["results_sha256"] == record["results_sha256"]:
                updated = {**entry, "verification": record}
                where = f"{self.path}: entry {i} ({entry['name']!r})"
                if check_verification(updated, where, key):
                    raise LeaderboardError(f"{where}: the record was made with another key ({record['key_id']})")
                entries[i] = updated
                self._write(entries, ranking)
                return updated
        raise LeaderboardError(f"{self.path}: no entry holds results file {record['results_sha256'][:12]}...")

    def submit(
        self, results_path: str | Path, name: str, authors: list[str], url: str = "", date: str | None = None
    ) -> dict:
        results_path = Path(results_path)
        try:
            raw = results_path.read_bytes()
        except OSError as error:
            raise LeaderboardError(f"cannot read results file {results_path}: {error}") from None
        results = load_results(results_path)
        check_results(results, str(results_path))
        sha = bytes_sha256(raw)
        entry = make_entry(results, sha, name, authors, url, date)
        with self._locked():
            entries = self.load()
            for other in entries:
                if other["results_sha256"] == sha:
                    raise LeaderboardError(f"{results_path} is already on the leaderboard as {other['name']!r}")
                if other["name"] == name and other["env_id"] == entry["env_id"]:
                    raise LeaderboardError(f"an entry named {name!r} for {entry['env_id']} already exists")
            new = {
                "schema_version": SCHEMA_VERSION,
                "ranking_key_id": self.ranking_key_id,
                "entries": [*entries, entry],
            }
            errors = list(self._validator().iter_errors(new))
            if errors:
                raise LeaderboardError(_describe_schema_error(self.path, new, errors[0]))
            stored = self.directory / entry["results_file"]
            stored.parent.mkdir(parents=True, exist_ok=True)
            orphan_before = stored.exists()
            write_bytes_atomic(stored, raw)
            try:
                self._write(new["entries"], self.ranking_key_id)
            except BaseException:  # a full disk, say: leave no orphan results file behind
                if not orphan_before:
                    stored.unlink(missing_ok=True)
                raise
        return entry


def _describe_schema_error(path: Path, data: dict, error: jsonschema.ValidationError) -> str:
    location = list(error.absolute_path)
    if len(location) >= 2 and location[0] == "entries" and isinstance(location[1], int):
        entry = data["entries"][location[1]]
        name = entry.get("name") if isinstance(entry, dict) else None
        field = ".".join(str(p) for p in location[2:]) or "(the entry itself)"
        return f"{path}: entry {location[1]} ({name!r}): field '{field}': {error.message}"
    field = ".".join(str(p) for p in location) or "(top level)"
    return f"{path}: field '{field}': {error.message}"


__all__ = ["Leaderboard", "LeaderboardError", "check_results", "leaderboard_table", "make_entry", "rank", "standing"]


def _hidden_cells(entry: dict) -> list[str]:
    """Hidden-scene SR, SPL and steps with their CIs; the entry's status where it has none."""
    record = entry["verification"]
    if record is None or record["hidden"] is None:
        return ["unverified", "", ""]
    hidden = record["hidden"]
    return [figure(hidden["success_rate"], 3), figure(hidden["spl"], 3), figure(hidden["steps_to_goal"], 1)]


def memory_cell(entry: dict) -> str:
    """The memory dividend as the board shows it: steps to goal wiped / kept, with its paired CI."""
    record = entry["verification"]
    if record is None or record["hidden"] is None:
        return ""
    memory = record.get("memory")
    if memory is None:
        return "— (old record)"
    if not memory["measured"]:
        return "— (no forget)"
    return "x" + figure(memory["paired"]["steps_to_goal"]["ratio"], 2)


def _goals_cell(entry: dict) -> str:
    record = entry["verification"]
    if record is None or record["hidden"] is None or GOALS_RATE not in record["hidden"]:
        return ""
    return figure(record["hidden"][GOALS_RATE], 2)


def _verification_note(entry: dict, ranking_key_id: str | None) -> str:
    record = entry["verification"]
    if record is None:
        return ""
    notes = ["verified" if record["verdict"] == "verified" else "FAILED"]
    if record["key_id"] != ranking_key_id:
        notes.append(f"key {record['key_id']}")
    if not rerun_judged(record):
        notes.append("public re-run not judged: other platform")
    return ", ".join(notes)


LEGEND = (
    "hidden: the agent re-run by the maintainers (con-bench verify) on as many hidden scenes as the protocol has "
    "test scenes, drawn with the key the board ranks by; these figures rank the board. public: the official test "
    "scenes of the submitted results file. Ties keep the earlier submission first; overlapping CIs do not change "
    "the order (they say the gap may be chance). goals/1000 steps: goals reached per 1000 stream steps, "
    "success and speed in one figure. memory (the memory dividend): the hidden scenes run again with the agent's "
    "memory wiped at every task start; steps to goal wiped / kept, with a 95% CI paired over the same scenes. Above 1 "
    "with the CI: wiping slows the agent by that factor, so what it remembers from earlier tasks earns its speed; 1 "
    "within the CI: no gain from memory shows. It does not change the order."
)


def leaderboard_table(entries: list[dict], env_id: str | None = None, ranking_key_id: str | None = None) -> str:
    blocks = []
    for env in sorted({e["env_id"] for e in entries} if env_id is None else {env_id}):
        mine = [e for e in entries if e["env_id"] == env]
        protocol = OFFICIAL.get(env)  # None for an env without an official protocol
        title = (
            env
            if protocol is None
            else (
                f"{env}: {protocol.n_envs} test envs x {protocol.steps} steps, "
                f"tasks capped at {protocol.task_max_steps}"
            )
        )
        lines = [title]
        for group, heading in STANDINGS.items():
            members = [e for e in mine if standing(e, ranking_key_id) == group]
            if not members:
                continue
            rows = [
                [
                    "#",
                    "agent",
                    "hidden SR [95% CI]",
                    "hidden SPL [95% CI]",
                    "hidden steps [95% CI]",
                    "hidden goals/1000 steps",
                    "memory: steps x when wiped",
                    "public SR [95% CI]",
                    "public steps [95% CI]",
                    "verification",
                    "date",
                ]
            ]
            for i, e in enumerate(rank(members), start=1):
                s = e["summary"]
                rows.append(
                    [
                        str(i) if group == RANKED else "-",
                        e["name"],
                        *_hidden_cells(e),
                        _goals_cell(e),
                        memory_cell(e),
                        figure(s["success_rate"], 3),
                        figure(s["steps_to_goal"], 1),
                        _verification_note(e, ranking_key_id),
                        e["date"],
                    ]
                )
            lines.append(f"  {heading}:")
            lines.extend(aligned(rows, indent="    "))
        if len(lines) == 1:
            lines.append("  no entries")
        blocks.append("\n".join(lines))
    if not blocks:
        return "the leaderboard is empty"
    key_line = f"ranking key: {ranking_key_id}" if ranking_key_id else "ranking key: none yet (no entry verified)"
    return "\n\n".join(blocks) + f"\n\n{key_line}\n" + textwrap.fill(LEGEND, 110)
