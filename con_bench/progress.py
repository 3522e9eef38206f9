"""Progress bars for long commands: tqdm in a terminal, a few plain lines in a log.

Outside a terminal (CI, ``nohup``, a file) tqdm still redraws its line about ten times a second with
carriage returns, so a 20,000-step evaluation leaves ~190 KB of redraws in its log. ``progress_bar``
keeps tqdm where the output is a terminal and otherwise prints one whole line each ``LOG_FRACTION`` of
the total (or each ``LOG_SECONDS`` when that is slow, or when there is no total), then the last line.
"""

from __future__ import annotations

import sys
import time

from tqdm import tqdm

LOG_FRACTION = 0.05
LOG_SECONDS = 60.0


class LogProgress(tqdm):
    """A tqdm that writes whole lines, few of them: for output that is not a terminal."""

    def __init__(self, *args, **kwargs):
        self._logged_n, self._logged_t = None, 0.0
        # tqdm's monitor thread would force a redraw every maxinterval seconds; the gate below decides.
        kwargs.setdefault("maxinterval", float("inf"))
        kwargs.setdefault("mininterval", 1.0)
        super().__init__(*args, **kwargs)

    def _due(self) -> bool:
        if self._logged_n is None or self.disable:  # the first line, and the last (close() disables first)
            return True
        now = time.monotonic()
        if now - self._logged_t >= LOG_SECONDS:
            return True
        return bool(self.total) and self.n - self._logged_n >= LOG_FRACTION * self.total

    def display(self, msg=None, pos=None):
        if msg == "":  # tqdm clearing its line: nothing to clear in a log
            return True
        if not self._due():
            return True
        self._logged_n, self._logged_t = self.n, time.monotonic()
        closing = self.disable  # close() writes the final newline itself
        self.fp.write((self.__str__() if msg is None else msg) + ("" if closing else "\n"))
        self.fp.flush()
        return True


def progress_bar(*args, file=None, **kwargs) -> tqdm:
    """``tqdm(*args, **kwargs)`` on a terminal; ``LogProgress`` when ``file`` (default stderr) is not one."""
    stream = sys.stderr if file is None else file
    interactive = getattr(stream, "isatty", lambda: False)()
    return (tqdm if interactive else LogProgress)(*args, file=stream, **kwargs)
