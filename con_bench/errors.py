"""The one family of errors a user can put right, and the one place the command line catches them.

Every error con_bench raises for something a user gave it (a flag, a setting, a file, an agent, a
submission) derives from ``ConBenchError``: its message says what was wrong, naming the value or
file, and ``con-bench`` shows it as one line, ``con-bench COMMAND: MESSAGE``, with exit status
``exit_code`` and no traceback. Anything else that escapes is a bug and keeps its traceback. Each
family member also derives from the built-in exception it replaced (``ValueError``,
``RuntimeError``, ``FileNotFoundError``), so code that caught those still catches them.
"""

from __future__ import annotations


class ConBenchError(Exception):
    """Something a user can put right; shown as one line by the command line."""

    exit_code = 2


class InvalidInput(ConBenchError, ValueError):
    """A setting, flag, argument or file content that cannot be used."""


class MissingFile(ConBenchError, FileNotFoundError):
    """A file a command was pointed at does not exist."""


class MissingPackage(ConBenchError, ImportError):
    """An optional package a feature needs is not installed (made by ``missing_package``)."""


def missing_package(
    feature: str, package: str, extra: str | None, error: BaseException | None = None
) -> MissingPackage:
    """The one message for a missing optional package: what needs it, the import error, and the pip line
    (the extra of con-bench that brings it, as README installs: ``pip install -e '.[EXTRA]'``)."""
    install = f"pip install -e '.[{extra}]'" if extra else f"pip install {package}"
    return MissingPackage(f"{feature} needs {package}{f' ({error})' if error else ''}: {install}")
