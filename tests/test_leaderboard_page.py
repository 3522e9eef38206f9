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

from con_bench.leaderboard import Leaderboard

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


def _verified_entries() -> list[dict]:
    """alpha verified (hidden SR 0.55), gamma failed (hidden SR 0.05), the rest unverified."""
    from con_bench.verify import build_record

    entries = _entries()
    rerun = {
        "chosen_streams": [2000000],
        "streams": 1,
        "identical_streams": 1,
        "tasks": 3,
        "identical_tasks": 3,
        "platform": "p",
        "submitted_platform": "p",
        "pass": True,
    }
    for entry, hidden_sr in ((entries[0], 0.55), (entries[2], 0.05)):
        hidden = copy.deepcopy(entry["summary"])
        hidden["success_rate"]["value"] = hidden_sr
        results = {
            "agent": {"sha256": entry["agent_sha256"]},
            "env": {"id": entry["env_id"]},
            "summary": entry["summary"],
        }
        entry["verification"] = build_record(results, entry["results_sha256"], rerun, hidden, b"k" * 16)
    return entries


def _serve_entries(tmp_path, entries, schema_version=2):
    for name in ("index.html", "leaderboard.js", "schema.json"):
        shutil.copy(REPO_BOARD / name, tmp_path / name)
    (tmp_path / "leaderboard.json").write_text(json.dumps({"schema_version": schema_version, "entries": entries}))
    assert len(Leaderboard(tmp_path).load()) == len(entries)  # the fixture itself follows the schema
    handler = functools.partial(http.server.SimpleHTTPRequestHandler, directory=str(tmp_path))
    handler.log_message = lambda *args: None
    server = http.server.ThreadingHTTPServer(("127.0.0.1", 0), handler)
    threading.Thread(target=server.serve_forever, daemon=True).start()
    return server


@pytest.fixture
def served(tmp_path):
    server = _serve_entries(tmp_path, _entries(), schema_version=1)  # an old file: read as version 2
    yield f"http://127.0.0.1:{server.server_address[1]}/index.html"
    server.shutdown()
    server.server_close()


@pytest.fixture
def served_verified(tmp_path):
    server = _serve_entries(tmp_path, _verified_entries())
    yield f"http://127.0.0.1:{server.server_address[1]}/index.html"
    server.shutdown()
    server.server_close()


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


@pytest.mark.slow
@needs_browser
def test_page_ranks_sorts_and_shows_names_as_text(served, browser):
    from selenium.common.exceptions import NoAlertPresentException
    from selenium.webdriver.common.by import By
    from selenium.webdriver.support.ui import WebDriverWait

    browser.get(served)
    WebDriverWait(browser, 20).until(lambda d: d.find_element(By.TAG_NAME, "body").get_attribute("data-ready"))
    assert browser.find_element(By.TAG_NAME, "body").get_attribute("data-ready") == "true"

    assert _names(browser, "ranked") == ["alpha", "gamma", XSS_NAME]  # by success rate
    assert _names(browser, "bounds") == ["oracle"]
    ranks = [c.text for c in browser.find_elements(By.CSS_SELECTOR, "table.ranked tbody td.rank")]
    assert ranks == ["1", "2", "3"]

    header = next(
        th for th in browser.find_elements(By.CSS_SELECTOR, "table.ranked th") if th.text.startswith("Steps to goal")
    )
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
def test_page_shows_the_hidden_sr_and_lists_failed_entries_apart(served_verified, browser):
    from selenium.webdriver.common.by import By
    from selenium.webdriver.support.ui import WebDriverWait

    browser.get(served_verified)
    WebDriverWait(browser, 20).until(lambda d: d.find_element(By.TAG_NAME, "body").get_attribute("data-ready"))
    assert _names(browser, "ranked") == ["alpha", XSS_NAME]
    assert _names(browser, "failed") == ["gamma"]
    hidden = [c.text.split("\n") for c in browser.find_elements(By.CSS_SELECTOR, "table.ranked tbody td:nth-child(6)")]
    assert hidden == [["0.550", "✓ verified"], ["unverified"]]
    failed = browser.find_element(By.CSS_SELECTOR, "table.failed tbody td:nth-child(6)").text.split("\n")
    assert failed == ["0.050", "✗ failed"]
    assert browser.find_element(By.CSS_SELECTOR, "table.failed tbody td.rank").text == "–"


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
