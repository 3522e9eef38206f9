"""leaderboard/index.html in headless Chromium (Debian's chromium + chromium-driver, via Selenium)."""

import copy
import functools
import http.server
import json
import os
import shutil
import subprocess
import sys
import threading
import urllib.request
from pathlib import Path

import pytest

from con_bench.leaderboard.board import Leaderboard
from con_bench.leaderboard.integrity import key_id

REPO_BOARD = Path(__file__).resolve().parent.parent / "leaderboard"
XSS_NAME = "<img src=x onerror=alert(1)>"
CHROMIUM, CHROMEDRIVER = shutil.which("chromium"), shutil.which("chromedriver")
# CI installs the browser (.ci/run), so there a missing one fails instead of skipping.
needs_browser = pytest.mark.skipif(
    not (CHROMIUM and CHROMEDRIVER) and not os.environ.get("CI"),
    reason="needs Debian's chromium and chromium-driver (apt-get install chromium chromium-driver)",
)


def _entries() -> list[dict]:
    template = json.loads((REPO_BOARD / "leaderboard.json").read_text())["entries"][0]
    out = []
    for name, sr, steps, privileged in [
        ("alpha", 0.6, 200.0, False),
        (XSS_NAME, 0.4, 100.0, False),
        ("gamma", 0.5, 300.0, False),
        ("oracle", 1.0, 15.0, True),
    ]:
        entry = copy.deepcopy(template)
        entry.update(name=name, privileged=privileged, results_sha256=f"{len(out):064x}", verification=None)
        entry["results_file"] = f"results/{entry['results_sha256']}.json"
        entry["summary"]["success_rate"] = {"value": sr, "ci": [sr - 0.1, sr + 0.1]}
        entry["summary"]["steps_to_goal"] = {"value": steps, "ci": [steps - 10, steps + 10]}
        out.append(entry)
    return out


KEY, OTHER_KEY = b"k" * 16, b"o" * 16


def _memory(hidden: dict, steps_ratio: float) -> dict:
    """A measured memory dividend whose wiped run takes ``steps_ratio`` times the hidden steps."""
    wiped = {m: copy.deepcopy(hidden[m]) for m in ("success_rate", "steps_to_goal", "spl", "goals_per_1000_steps")}
    wiped["steps_to_goal"]["value"] = round(hidden["steps_to_goal"]["value"] * steps_ratio, 6)
    paired = {"environments": hidden["environments"]}
    for m, figure in wiped.items():
        ratio = round(figure["value"] / hidden[m]["value"], 6) if hidden[m]["value"] else None
        paired[m] = {
            "reference": hidden[m]["value"],
            "other": figure["value"],
            "difference": {"value": round(figure["value"] - hidden[m]["value"], 6), "ci": [-1.0, 1.0]},
            "ratio": {"value": ratio, "ci": None if ratio is None else [ratio - 0.2, ratio + 0.2]},
        }
    wiped.update(environments=hidden["environments"], tasks=hidden["tasks"])
    return {"measured": True, "wipe": "forget", "wiped": wiped, "paired": paired}


def _verify(entry: dict, hidden_sr: float, key: bytes = KEY, platform: str = "p", memory=None) -> None:
    """Attach a signed record with hidden SR ``hidden_sr`` (other hidden figures as the public ones);
    ``memory``: a steps ratio for a measured memory dividend, a reason for one not measured."""
    from con_bench.leaderboard.verify import build_record

    rerun = {
        "chosen_streams": [2000000],
        "streams": 1,
        "identical_streams": 1,
        "tasks": 3,
        "identical_tasks": 3,
        "platform": platform,
        "submitted_platform": "p",
        "judged": platform == "p",
        "pass": True,
    }
    hidden = copy.deepcopy(entry["summary"])
    hidden["success_rate"] = {"value": hidden_sr, "ci": [hidden_sr - 0.05, hidden_sr + 0.05]}
    results = {"agent": {"sha256": entry["agent_sha256"]}, "env": {"id": entry["env_id"]}, "summary": entry["summary"]}
    dividend = None
    if isinstance(memory, float):
        dividend = _memory(hidden, memory)
    elif isinstance(memory, str):
        dividend = {"measured": False, "reason": memory}
    entry["verification"] = build_record(results, entry["results_sha256"], rerun, hidden, key, memory=dividend)


def _ranked_entries() -> list[dict]:
    """alpha, the XSS name and gamma verified; on the hidden scenes the order is gamma, XSS, alpha
    (the reverse of the public one); the oracle unverified."""
    entries = _entries()
    for entry, hidden_sr in ((entries[0], 0.52), (entries[1], 0.53), (entries[2], 0.55)):
        _verify(entry, hidden_sr)
    return entries


def _mixed_entries() -> list[dict]:
    """alpha verified (hidden SR 0.55, re-run on another platform), gamma failed (hidden SR 0.05),
    the XSS name verified with another key, the oracle unverified."""
    entries = _entries()
    _verify(entries[0], 0.55, platform="q")
    _verify(entries[2], 0.05)
    _verify(entries[1], 0.45, key=OTHER_KEY)
    return entries


def _serve_entries(tmp_path, entries, schema_version=4):
    from con_bench.leaderboard.integrity import key_id

    for name in ("index.html", "leaderboard.js", "schema.json"):
        shutil.copy(REPO_BOARD / name, tmp_path / name)
    data = {"schema_version": schema_version, "entries": entries}
    if schema_version >= 3:
        data["ranking_key_id"] = key_id(KEY)
    (tmp_path / "leaderboard.json").write_text(json.dumps(data))
    assert len(Leaderboard(tmp_path).load()) == len(entries)  # the fixture itself follows the schema
    handler = functools.partial(http.server.SimpleHTTPRequestHandler, directory=str(tmp_path))
    handler.log_message = lambda *args: None
    server = http.server.ThreadingHTTPServer(("127.0.0.1", 0), handler)
    threading.Thread(target=server.serve_forever, daemon=True).start()
    return server


def _url(server) -> str:
    return f"http://127.0.0.1:{server.server_address[1]}/index.html"


def _serving(tmp_path, entries, schema_version=4):
    server = _serve_entries(tmp_path, entries, schema_version)
    yield _url(server)
    server.shutdown()
    server.server_close()


@pytest.fixture
def served(tmp_path):
    yield from _serving(tmp_path, _ranked_entries())


@pytest.fixture
def served_mixed(tmp_path):
    yield from _serving(tmp_path, _mixed_entries())


@pytest.fixture
def served_memory(tmp_path):
    """alpha's memory dividend measured (steps x1.3 when wiped), gamma's not measured, the XSS name's
    record made before the dividend was measured."""
    entries = _entries()
    _verify(entries[0], 0.52, memory=1.3)
    _verify(entries[1], 0.53)
    _verify(entries[2], 0.55, memory="agent has act_batch but no forget(streams) method")
    yield from _serving(tmp_path, entries)


@pytest.fixture
def served_old(tmp_path):
    yield from _serving(tmp_path, _entries(), schema_version=1)  # an old file: nothing verified


@pytest.fixture
def browser(tmp_path):
    from selenium import webdriver
    from selenium.webdriver.chrome.service import Service

    options = webdriver.ChromeOptions()
    options.binary_location = CHROMIUM or "/usr/bin/chromium"
    for flag in (
        "--headless=new",
        "--no-sandbox",
        "--disable-gpu",
        "--disable-dev-shm-usage",
        "--disable-quic",
        "--no-first-run",
        "--disable-background-networking",
        "--disable-component-update",
        "--disable-sync",
        f"--user-data-dir={tmp_path / 'profile'}",
    ):
        options.add_argument(flag)
    driver = webdriver.Chrome(service=Service(CHROMEDRIVER or "/usr/bin/chromedriver"), options=options)
    yield driver
    driver.quit()


def _names(driver, table_class):
    from selenium.webdriver.common.by import By

    return [
        row.get_attribute("data-name") for row in driver.find_elements(By.CSS_SELECTOR, f"table.{table_class} tbody tr")
    ]


def _load(browser, url):
    from selenium.webdriver.common.by import By
    from selenium.webdriver.support.ui import WebDriverWait

    browser.get(url)
    WebDriverWait(browser, 20).until(lambda d: d.find_element(By.TAG_NAME, "body").get_attribute("data-ready"))
    assert browser.find_element(By.TAG_NAME, "body").get_attribute("data-ready") == "true"


def _column(browser, table_class, title):
    """The cells (their lines) of the column headed ``title`` in the table of ``table_class``."""
    from selenium.webdriver.common.by import By

    headers = [th.text for th in browser.find_elements(By.CSS_SELECTOR, f"table.{table_class} th")]
    n = headers.index(title) + 1
    cells = browser.find_elements(By.CSS_SELECTOR, f"table.{table_class} tbody td:nth-child({n})")
    return [c.text.split("\n") for c in cells]


@pytest.mark.slow
@needs_browser
def test_page_ranks_by_the_hidden_figures_sorts_and_shows_names_as_text(served, browser):
    from selenium.common.exceptions import NoAlertPresentException
    from selenium.webdriver.common.by import By

    _load(browser, served)
    assert _names(browser, "ranked") == ["gamma", XSS_NAME, "alpha"]  # by hidden SR (public: alpha, gamma, XSS)
    assert _names(browser, "bounds") == ["oracle"]
    ranks = [c.text for c in browser.find_elements(By.CSS_SELECTOR, "table.ranked tbody td.rank")]
    assert ranks == ["1", "2", "3"]
    assert [c[0] for c in _column(browser, "ranked", "Hidden SR")] == ["0.550", "0.530", "0.520"]
    assert [c[0] for c in _column(browser, "ranked", "Public SR")] == ["0.500", "0.400", "0.600"]
    assert browser.find_element(By.ID, "ranking-key").text == key_id(KEY)

    header = next(th for th in browser.find_elements(By.CSS_SELECTOR, "table.ranked th") if th.text == "Public steps")
    header.click()
    assert _names(browser, "ranked") == [XSS_NAME, "alpha", "gamma"]  # fewest steps first
    header.click()
    assert _names(browser, "ranked") == ["gamma", "alpha", XSS_NAME]

    cells = [c.text for c in browser.find_elements(By.CSS_SELECTOR, "table.ranked td.name")]
    assert XSS_NAME in cells  # shown literally
    assert not browser.find_elements(By.CSS_SELECTOR, "#boards img")
    with pytest.raises(NoAlertPresentException):
        browser.switch_to.alert.text  # noqa: B018 - reading it raises when there is no alert

    assert len(browser.find_elements(By.CSS_SELECTOR, "svg polyline")) == 4  # every entry is ticked
    browser.find_element(By.CSS_SELECTOR, "table.ranked tbody tr input").click()
    assert len(browser.find_elements(By.CSS_SELECTOR, "svg polyline")) == 3


@pytest.mark.slow
@needs_browser
def test_page_lists_unverified_other_key_and_failed_entries_apart(served_mixed, browser):
    from selenium.webdriver.common.by import By

    _load(browser, served_mixed)
    assert _names(browser, "ranked") == ["alpha"]
    assert _names(browser, "awaiting") == [XSS_NAME]  # verified, but with another key
    assert _names(browser, "failed") == ["gamma"]
    assert _names(browser, "bounds") == ["oracle"]  # privileged, unverified
    assert _column(browser, "ranked", "Hidden SR") == [["0.550", "[0.500, 0.600]"]]
    assert _column(browser, "ranked", "Verification") == [["✓ verified", "public re-run not judged: other platform"]]
    assert _column(browser, "awaiting", "Verification") == [["✓ verified", f"other key ({key_id(OTHER_KEY)})"]]
    assert _column(browser, "failed", "Hidden SR")[0][0] == "0.050"
    assert _column(browser, "failed", "Verification") == [["✗ failed"]]
    assert _column(browser, "bounds", "Verification") == [["unverified"]]
    assert browser.find_element(By.CSS_SELECTOR, "table.failed tbody td.rank").text == "–"


@pytest.mark.slow
@needs_browser
def test_page_shows_the_memory_dividend_and_the_goal_rate(served_memory, browser):
    from selenium.webdriver.common.by import By

    _load(browser, served_memory)
    assert _names(browser, "ranked") == ["gamma", XSS_NAME, "alpha"]  # the dividend does not change the order
    memory = _column(browser, "ranked", "Memory: steps × when wiped")
    assert memory == [["—", "not measured"], ["—", "old record"], ["×1.30", "[1.10, 1.50]"]]
    cells = browser.find_elements(By.CSS_SELECTOR, "table.ranked tbody tr td.num.hidden")
    titles = [c.get_attribute("title") for c in cells if c.get_attribute("title")]
    assert any(t.startswith("memory wiped at every task start (by forget())") for t in titles)
    gammas = browser.find_elements(By.CSS_SELECTOR, "table.ranked tbody tr[data-name='gamma'] td")
    assert any(c.get_attribute("title") == "agent has act_batch but no forget(streams) method" for c in gammas)
    goals = _column(browser, "ranked", "Hidden goals / 1000 steps")
    expected = json.loads((REPO_BOARD / "leaderboard.json").read_text())["entries"][0]["summary"]
    assert goals[0][0] == f"{expected['goals_per_1000_steps']['value']:.2f}"


@pytest.mark.slow
@needs_browser
def test_page_ranks_nothing_on_an_old_unverified_board(served_old, browser):
    _load(browser, served_old)
    assert _names(browser, "ranked") == []
    assert sorted(_names(browser, "awaiting")) == sorted(["alpha", "gamma", XSS_NAME])


def test_leaderboard_serve_serves_the_page():
    process = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "con_bench.cli",
            "leaderboard",
            "--serve",
            "--port",
            "0",
            "--leaderboard",
            str(REPO_BOARD),
        ],
        stdout=subprocess.PIPE,
        text=True,
    )
    try:
        line = ""
        while "serving" not in line:
            line = process.stdout.readline()
            assert line, "the server exited"
        url = line.split(" at ")[1].split(" ")[0]
        assert url.startswith("http://127.0.0.1:")
        page = urllib.request.urlopen(url + "index.html", timeout=10).read().decode()
        assert "leaderboard.js" in page
        data = json.loads(urllib.request.urlopen(url + "leaderboard.json", timeout=10).read())
        assert data == json.loads((REPO_BOARD / "leaderboard.json").read_text())
    finally:
        process.terminate()
        process.wait(timeout=10)


@pytest.fixture
def served_committed():
    """The committed board as it is: its real (long) entry names."""
    handler = functools.partial(http.server.SimpleHTTPRequestHandler, directory=str(REPO_BOARD))
    handler.log_message = lambda *args: None
    server = http.server.ThreadingHTTPServer(("127.0.0.1", 0), handler)
    threading.Thread(target=server.serve_forever, daemon=True).start()
    yield _url(server)
    server.shutdown()
    server.server_close()


# Per table box: how far its table overflows it; per name or authors cell: its text and how many
# line boxes each of its words takes (a word broken inside itself takes two or more).
LAYOUT = """
return {
  page: document.documentElement.scrollWidth - document.documentElement.clientWidth,
  boxes: Array.from(document.querySelectorAll('.table-box')).map(b => b.scrollWidth - b.clientWidth),
  cells: Array.from(document.querySelectorAll('td.name')).map(td => ({
    text: td.textContent,
    lines: Array.from(td.querySelectorAll('span.word')).map(w => w.getClientRects().length),
  })),
};
"""


@pytest.mark.slow
@needs_browser
def test_names_read_whole_and_the_tables_fit_a_1280_px_window(served_committed, browser):
    entries = json.loads((REPO_BOARD / "leaderboard.json").read_text())["entries"]
    names = {e["name"] for e in entries}
    for width, tables_fit in ((1280, True), (900, False)):
        browser.set_window_size(width, 1600)
        _load(browser, served_committed)
        layout = browser.execute_script(LAYOUT)
        assert layout["page"] <= 0, f"{width} px: the page scrolls sideways"
        assert all(overflow <= 0 for overflow in layout["boxes"]) == tables_fit, (width, layout["boxes"])
        shown = {cell["text"] for cell in layout["cells"]}
        assert names <= shown  # every name whole, as text
        broken = [cell["text"] for cell in layout["cells"] if any(n != 1 for n in cell["lines"])]
        assert broken == [], f"{width} px: names broken inside a word: {broken}"
        assert any(len(cell["lines"]) > 1 for cell in layout["cells"])  # several words were checked
