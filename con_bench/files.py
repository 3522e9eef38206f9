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
- **Locks.** ``hold_lock`` is an OS file lock (``flock``) with the holder's PID written in its lock
  file: a leaderboard's writers queue on one (``Leaderboard``), and each long command holds one on its
  output folder for the whole run (``holding_output_folder``), so a second run into a folder in use is
  refused at once, naming the holder. The OS drops a lock when its process ends, killed or not, so a
  stale lock file is simply taken over.
- **A full disk.** Writes through this module name the file in the ``OSError`` a full disk raises
  (``no_space``), so the command line can say in one line what could not be written.
"""

from __future__ import annotations

import errno
import functools
import hashlib
import json
import os
import sys
import tempfile
import time
from collections.abc import Callable, Iterable, Iterator, Mapping
from contextlib import contextmanager
from pathlib import Path
from typing import Any

from con_bench.errors import InvalidInput

if sys.platform == "win32":
    import msvcrt
else:
    import fcntl


class FileFormatError(InvalidInput):
    """A file con-bench reads is missing, malformed or belongs to another run; the message names it."""


class OutputFolderTaken(FileFormatError):
    """``--out`` holds another run (other settings) or is not a folder."""


class LockHeld(FileFormatError):
    """Another process holds the lock on a leaderboard or an output folder; the message names it."""


NO_SPACE = (errno.ENOSPC, errno.EDQUOT)


def no_space(error: BaseException) -> bool:
    """Whether ``error`` is the device (or the user's quota) being full."""
    return isinstance(error, OSError) and error.errno in NO_SPACE


@contextmanager
def naming(path: str | Path) -> Iterator[None]:
    """Re-raise a full disk's ``OSError`` with ``path`` as its file name: ``write`` and ``fsync``
    raise it without one, and a temporary file's name would mean nothing to the user."""
    try:
        yield
    except OSError as error:
        if not no_space(error) or error.filename == str(path):
            raise
        raise OSError(error.errno, error.strerror, str(path)) from error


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
        with naming(path):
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


LOCK_POLL_SECONDS = 0.05


def _try_lock(fd: int) -> bool:
    try:
        if sys.platform == "win32":
            msvcrt.locking(fd, msvcrt.LK_NBLCK, 1)  # byte 0; the holder's line starts at byte 1
        else:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except OSError as error:
        if error.errno in (errno.EAGAIN, errno.EACCES, errno.EWOULDBLOCK, errno.EDEADLK):
            return False
        raise
    return True


def lock_holder(lock_path: str | Path) -> str:
    """Who holds (or last held) the lock: "process PID (its command line)" as its lock file says."""
    try:
        with open(lock_path, "rb") as f:
            f.seek(1)
            line = f.read(4096).decode("utf-8", "replace").strip()
    except OSError:
        line = ""
    pid, _, command = line.partition(" ")
    if not pid.isdigit():
        return "another process (it has not written its PID yet)"
    return f"process {pid}" + (f" ({command})" if command else "")


def _still_there(fd: int, lock_path: Path) -> bool:
    """Whether the file locked through ``fd`` is still the one at ``lock_path``: its last holder removes
    it on release, so a process that locked the old file just then must lock the new one instead."""
    try:
        there = os.stat(lock_path)
    except FileNotFoundError:
        return False
    mine = os.fstat(fd)
    return (mine.st_dev, mine.st_ino) == (there.st_dev, there.st_ino)


@contextmanager
def hold_lock(lock_path: str | Path, what: str, timeout: float = 0.0, advice: str = "") -> Iterator[None]:
    """Hold an exclusive OS lock on ``lock_path`` for the ``with`` block, waiting up to ``timeout``
    seconds for another holder to finish; then ``LockHeld`` names ``what`` and the holder. The lock
    file is created, and removed on release (a killed holder's file stays, and is simply taken over).
    Not re-entrant: a process that takes the same lock twice waits for itself."""
    lock_path = Path(lock_path)
    deadline = time.monotonic() + timeout
    while True:
        fd = os.open(lock_path, os.O_RDWR | os.O_CREAT, 0o666 & ~_UMASK)
        try:
            if _try_lock(fd) and _still_there(fd, lock_path):
                break
        except BaseException:
            os.close(fd)
            raise
        os.close(fd)
        if time.monotonic() >= deadline:
            waited = f", still after {timeout:g} s" if timeout > 0 else ""
            raise LockHeld(
                f"{what} is in use by {lock_holder(lock_path)} (it holds the lock {lock_path}{waited})"
                + (f"; {advice}" if advice else "")
            )
        time.sleep(LOCK_POLL_SECONDS)
    try:
        command = " ".join([Path(sys.argv[0]).name, *sys.argv[1:]]) if sys.argv and sys.argv[0] else "python"
        line = f"{os.getpid()} {command}"[:4000].encode("utf-8", "replace") + b"\n"
        os.ftruncate(fd, 0)
        os.write(fd, b" " + line)  # byte 0 is the one Windows locks; readers skip it
        yield
    finally:
        try:
            os.unlink(lock_path)  # while still held, so that a waiter sees the file it locked is gone
        except OSError:  # Windows keeps an open file
            pass
        os.close(fd)  # closing the descriptor releases the lock


OUTPUT_LOCK = ".con-bench.lock"


@contextmanager
def output_folder_lock(out: str | Path) -> Iterator[None]:
    """Hold ``out``'s lock for a run: refused at once, naming the holder, while another run holds it.
    The folder is made if absent; one this run made and left empty is removed again."""
    out = check_output_folder(out)
    made = not out.exists()
    out.mkdir(parents=True, exist_ok=True)
    try:
        with hold_lock(out / OUTPUT_LOCK, f"--out {out}", advice="wait for that run to end, or use another --out"):
            yield
    finally:
        if made:
            try:
                out.rmdir()  # only if empty: a run refused before it wrote anything leaves no folder
            except OSError:
                pass


def holding_output_folder(folder_of: Callable[..., str | Path | None]):
    """Decorate a long command's function to hold the lock of its output folder (``folder_of`` its
    arguments; None: take no lock, for the helper processes of a multi-process run) while it runs."""

    def decorate(run: Callable) -> Callable:
        @functools.wraps(run)
        def held(*args, **kwargs):
            folder = folder_of(*args, **kwargs)
            if folder is None:
                return run(*args, **kwargs)
            with output_folder_lock(folder):
                return run(*args, **kwargs)

        return held

    return decorate
