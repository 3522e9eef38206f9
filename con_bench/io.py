"""Files, the one way: atomic replacement, SHA-256 of files, JSON reading with errors that name the
file, and the output-folder claim every long command makes before it writes.

- **Atomic.** A file is written to a temporary file in the same folder, fsynced, renamed over the
  target, and the folder fsynced: a reader (or a crash) sees the old file or the new one, never half
  of one.
  ``save_atomic`` does the same for a writer that wants a path (``torch.save``, SB3's ``model.save``).
- **Errors.** ``FileFormatError`` is the base of every "this file is missing, damaged or someone
  else's" error (results, datasets, checkpoints, leaderboards); the message names the file and what is
  wrong with it, so a CLI prints it as it is.
- **The output-folder claim.** ``claim_output_folder`` is what ``evaluate``, ``play``, ``generate``,
  ``train`` and ``train-rl`` check before they write into ``--out``: the path is a folder (or absent),
  and the run it already holds, if any, is this one (same settings, apart from the fields a resumed run
  may change). A folder holding another run is refused, never overwritten.
"""

from __future__ import annotations

import hashlib
import json
import os
import tempfile
from collections.abc import Callable, Iterable, Mapping
from pathlib import Path
from typing import Any


class FileFormatError(ValueError):
    """A file con-bench reads is missing, malformed or belongs to another run; the message names it."""


class OutputFolderTaken(FileFormatError):
    """``--out`` holds another run (other settings) or is not a folder."""


def _read_umask() -> int:
    # Once, at import: os.umask can only be read by setting it, and a thread creating a file while it is
    # 0 would make a world-writable file.
    mask = os.umask(0)
    os.umask(mask)
    return mask


_UMASK = _read_umask()


def save_atomic(path: str | Path, write: Callable[[Path], Any], suffix: str = ".tmp") -> None:
    """Call ``write(tmp)`` to produce the file at a temporary path beside ``path``, fsync it, and rename
    it over ``path``. ``suffix`` is the temporary file's ending, for writers that insist on one
    (SB3 appends ``.zip`` to a path without it)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp_name = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=suffix)
    os.close(fd)
    tmp = Path(tmp_name)
    try:
        os.chmod(tmp, 0o666 & ~_UMASK)  # mkstemp makes 0600 files; outputs are meant to be shared
        write(tmp)
        with open(tmp, "rb") as f:
            os.fsync(f.fileno())
        os.replace(tmp, path)
        _fsync_folder(path.parent)  # the rename itself survives a crash only once its folder is on disk
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


def _fsync_folder(folder: Path) -> None:
    try:
        fd = os.open(folder, os.O_RDONLY)
    except OSError:  # a platform without folder handles (Windows): the rename is as durable as it gets
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


def write_bytes_atomic(path: str | Path, data: bytes) -> None:
    save_atomic(path, lambda tmp: tmp.write_bytes(data))


def write_json_atomic(path: str | Path, data: Any) -> None:
    write_bytes_atomic(path, (json.dumps(data, indent=1, allow_nan=False) + "\n").encode())


def bytes_sha256(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()


def file_sha256(path: str | Path) -> str:
    return bytes_sha256(Path(path).read_bytes())


def read_json(path: str | Path, what: str, error: type[Exception] = FileFormatError) -> Any:
    """Parse a JSON file; a missing or malformed one raises ``error`` naming it (as ``what``)."""
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise error(f"{what} {path} does not exist") from None
    except IsADirectoryError:
        raise error(f"{what} {path} is a folder, not a file") from None
    except UnicodeDecodeError:
        raise error(f"{what} {path} is not a JSON file (it is not text)") from None
    except OSError as problem:
        raise error(f"{what} {path} cannot be read: {problem.strerror}") from None
    if not text.strip():
        raise error(f"{what} {path} is empty")
    try:
        return json.loads(text)
    except json.JSONDecodeError as problem:
        raise error(f"{what} {path} is not valid JSON: {problem.msg} at line {problem.lineno}") from None


def check_output_folder(out: str | Path) -> Path:
    """``out`` as a Path; refused if it exists and is not a folder."""
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise OutputFolderTaken(f"--out {out} is a file, not a folder")
    return out


def claim_output_folder(
    record: str | Path,
    held: Mapping | None,
    wanted: Mapping,
    what: str,
    may_change: Iterable[str] = (),
    error: type[Exception] = OutputFolderTaken,
    advice: str = "use another --out, or delete it to start over",
) -> None:
    """Refuse to write into a folder whose ``record`` (a journal header, manifest, config) says it holds
    another run: ``held`` is what the record holds (None: no run yet), ``wanted`` this run's settings;
    every key of ``wanted`` not in ``may_change`` must be equal. The message names the record, the
    first differing field and both values."""
    if held is None:
        return
    skip = set(may_change)
    for key, value in wanted.items():
        if key not in skip and held.get(key) != value:
            raise error(f"{record} holds {what} with another {key} ({held.get(key)!r}; this run: {value!r}); {advice}")
