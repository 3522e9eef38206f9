"""Progress bars: whole lines, a few of them, when the output is a log rather than a terminal."""

import io

from con_bench.progress import LogProgress, progress_bar


class Terminal(io.StringIO):
    def isatty(self):
        return True


def test_a_log_gets_a_line_every_few_percent_and_no_carriage_returns():
    log = io.StringIO()
    with progress_bar(total=20_000, desc="evaluate", unit="step", file=log) as bar:
        assert isinstance(bar, LogProgress)
        for _ in range(2000):
            bar.update(10)
            bar.set_postfix(streams="1/16")
    text = log.getvalue()
    lines = text.splitlines()
    assert "\r" not in text
    assert 2 <= len(lines) <= 1 / 0.05 + 2  # the first line, one per 5%, the last
    assert "20000/20000" in lines[-1] and text.endswith("\n")
    assert len(text) < 3000


def test_a_terminal_keeps_tqdm():
    bar = progress_bar(total=10, file=Terminal())
    assert not isinstance(bar, LogProgress)
    bar.close()


def test_a_disabled_bar_writes_nothing():
    log = io.StringIO()
    with progress_bar(total=10, file=log, disable=True) as bar:
        bar.update(10)
    assert log.getvalue() == ""
