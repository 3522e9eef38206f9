"""Results files of ``con-bench evaluate``: the journal written as streams finish, and results.json.

Both live in the run's output folder:

- ``journal.jsonl``: a header line (what is being evaluated), then one line per finished stream,
  appended and fsynced as each stream ends. A killed run loses at most the streams in flight; a
  re-run with the same ``--out`` resumes from it. A torn last line (the process died mid-write) is
  dropped; anything else malformed is an error naming the file and line.
- ``results.json``: the whole run (see docs/evaluation.md), always replaced atomically.
"""

from __future__ import annotations

import json
import os
from pathlib import Path

from con_bench.evaluation.scoring import DEFAULT_CONTEXT_BIN, LATER_FIGURES, score
from con_bench.files import FileFormatError, check_output_folder, naming, read_json
from con_bench.streams.runner import TASK_FIELDS

RESULTS_FORMAT = "con-bench-results"
RESULTS_FORMAT_VERSION = 1


class ResultsError(FileFormatError):
    """A results or journal file is malformed; the message names the file and the problem."""


class Journal:
    def __init__(self, path: Path):
        self.path = Path(path)

    def read(self) -> tuple[dict | None, dict[int, list[dict]]]:
        """(header, {env_seed: task records}) of what the journal holds; (None, {}) if absent."""
        check_output_folder(self.path.parent)
        if not self.path.exists():
            return None, {}
        if not self.path.is_file():
            raise ResultsError(f"journal {self.path} is not a file")
        try:
            text = self.path.read_text(encoding="utf-8")
        except UnicodeDecodeError:
            raise ResultsError(f"journal {self.path} is not a con-bench journal (it is not text)") from None
        *lines, torn_tail = text.split("\n")  # every complete entry ends with a newline
        if torn_tail:  # the process died mid-write: drop the partial entry
            with open(self.path, "r+") as f:
                f.truncate(len(text.encode()) - len(torn_tail.encode()))
        entries = []
        for number, line in enumerate(lines, start=1):
            try:
                entries.append(json.loads(line))
            except json.JSONDecodeError as error:
                raise ResultsError(f"{self.path}: line {number} is not valid JSON ({error.msg})") from error
        if not entries:
            return None, {}
        header, streams = entries[0], {}
        if not isinstance(header, dict) or header.get("kind") != "header":
            raise ResultsError(f"{self.path}: line 1 is not a journal header")
        for number, entry in enumerate(entries[1:], start=2):
            if (
                not isinstance(entry, dict)
                or entry.get("kind") != "stream"
                or not isinstance(entry.get("env_seed"), int)
                or not isinstance(entry.get("tasks"), list)
            ):
                raise ResultsError(f"{self.path}: line {number} is not a stream entry")
            streams[entry["env_seed"]] = entry["tasks"]
        return header, streams

    def start(self, header: dict) -> None:
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._append({"kind": "header", **header})

    def add_stream(self, env_seed: int, tasks: list[dict]) -> None:
        self._append({"kind": "stream", "env_seed": env_seed, "tasks": tasks})

    def _append(self, entry: dict) -> None:
        with naming(self.path), open(self.path, "a") as f:
            f.write(json.dumps(entry, allow_nan=False) + "\n")
            f.flush()
            os.fsync(f.fileno())


def load_results(path: str | Path) -> dict:
    """Read and check a results.json; raise ResultsError naming the file and field on any problem."""
    path = Path(path)
    data = read_json(path, "results file", ResultsError)
    if not isinstance(data, dict) or data.get("format") != RESULTS_FORMAT:
        raise ResultsError(f"results file {path} is not a con-bench results file (field 'format')")
    if data.get("format_version") != RESULTS_FORMAT_VERSION:
        raise ResultsError(f"results file {path}: unsupported format_version {data.get('format_version')!r}")
    for field, kind in (
        ("agent", dict),
        ("env", dict),
        ("protocol", dict),
        ("seeds", list),
        ("tasks", list),
        ("summary", dict),
        ("curves", dict),
        ("complete", bool),
    ):
        if not isinstance(data.get(field), kind):
            raise ResultsError(f"results file {path}: field '{field}' is missing or not a {kind.__name__}")
    for i, task in enumerate(data["tasks"]):
        missing = [f for f in TASK_FIELDS if not isinstance(task, dict) or f not in task]
        if missing:
            raise ResultsError(f"results file {path}: tasks[{i}] lacks {', '.join(missing)}")
    return data


def with_current_scores(results: dict) -> dict:
    """The results, with summary and curves rescored from the task records if the file predates a
    figure of the current scorer (``scoring.LATER_FIGURES``); the same dict if it does not."""
    if all(figure in results["summary"] for figure in LATER_FIGURES):
        return results
    context_bin = results["curves"].get("context_bin", DEFAULT_CONTEXT_BIN)
    rescored = score(
        results["tasks"], results.get("finished_seeds", results["seeds"]), results["protocol"]["steps"], context_bin
    )
    return {**results, "summary": rescored["summary"], "curves": rescored["curves"]}
