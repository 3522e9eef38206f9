"""docs/leaderboard.md's prefilled table is a contract: each row is an entry of leaderboard/leaderboard.json
with the figures the board holds, its agent file is the one the entry was run with, and the rows of an
env are in the order of their public SR as the page says."""

import hashlib
import json
from pathlib import Path

from con_bench.evaluation.report import figure

ROOT = Path(__file__).resolve().parent.parent
PAGE = ROOT / "docs" / "leaderboard.md"
BOARD = ROOT / "leaderboard" / "leaderboard.json"


def prefilled_rows() -> list[dict]:
    lines = PAGE.read_text().split("## Prefilled entries", 1)[1].splitlines()
    table = [line for line in lines if line.startswith("| Con")]
    rows = []
    for line in table:
        cells = [cell.strip() for cell in line.strip().strip("|").split("|")]
        env, entry, agent_file, sr, steps, spl, hidden, goals, memory = cells
        privileged = entry.endswith(", privileged")
        rows.append(
            {
                "env": env,
                "name": entry.removesuffix(", privileged"),
                "privileged": privileged,
                "agent_file": agent_file.strip("`"),
                "sr": sr,
                "steps": steps,
                "spl": spl,
                "hidden": hidden,
                "goals": goals,
                "memory": memory,
            }
        )
    return rows


def as_on_the_page(metric: dict, digits: int) -> str:
    """The scorer's figure, less a CI that is one point at this precision (the page leaves those out)."""
    one_point = len({f"{bound:.{digits}f}" for bound in (metric["value"], *metric["ci"])}) == 1
    return figure(metric, digits, ci=not one_point)


def memory_page_cells(record: dict) -> tuple[str, str]:
    """The hidden goals per 1000 steps and the memory dividend (steps wiped / kept) as the table shows them."""
    goals = record["hidden"].get("goals_per_1000_steps")
    memory = record.get("memory")
    if memory is None:
        dividend = "old record"
    elif not memory["measured"]:
        dividend = "not measured"
    else:
        ratio = memory["paired"]["steps_to_goal"]["ratio"]
        dividend = f"x{ratio['value']:.2f} [{ratio['ci'][0]:.2f}, {ratio['ci'][1]:.2f}]"
    return ("old record" if goals is None else f"{goals['value']:.2f}"), dividend


def test_every_board_entry_has_one_row_and_every_row_an_entry():
    entries = {(e["env_id"], e["name"]) for e in json.loads(BOARD.read_text())["entries"]}
    rows = [(row["env"], row["name"]) for row in prefilled_rows()]
    assert len(rows) == len(set(rows)), "a row appears twice"
    assert set(rows) == entries


def test_each_row_shows_its_entrys_figures_and_agent_file():
    entries = {(e["env_id"], e["name"]): e for e in json.loads(BOARD.read_text())["entries"]}
    for row in prefilled_rows():
        entry = entries[(row["env"], row["name"])]
        summary, verification = entry["summary"], entry["verification"]
        where = f"{row['env']} {row['name']}"
        assert row["privileged"] == entry["privileged"], where
        assert row["sr"] == as_on_the_page(summary["success_rate"], 3), where
        assert row["steps"] == as_on_the_page(summary["steps_to_goal"], 1), where
        assert row["spl"] == f"{summary['spl']['value']:.3f}", where
        assert verification and verification["verdict"] == "verified", f"{where}: not verified"
        assert row["hidden"] == f"{verification['hidden']['success_rate']['value']:.3f} verified", where
        assert row["goals"] == memory_page_cells(verification)[0], where
        assert row["memory"] == memory_page_cells(verification)[1], where
        agent_bytes = (ROOT / row["agent_file"]).read_bytes()
        assert hashlib.sha256(agent_bytes).hexdigest() == entry["agent_sha256"], where


def test_unprivileged_rows_of_an_env_are_in_public_sr_order():
    rows = prefilled_rows()
    for env in {row["env"] for row in rows}:
        rates = [float(row["sr"].split()[0]) for row in rows if row["env"] == env and not row["privileged"]]
        assert rates == sorted(rates, reverse=True), env
