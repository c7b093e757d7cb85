"""docs/lab-robot.md stays true to the code: every message its table explains is one the
code can print, and every check it lists is one ``baxter-pour doctor`` runs."""

from __future__ import annotations

import re
from pathlib import Path

from baxter_pour.commands.doctor import CHECKS

ROOT = Path(__file__).resolve().parents[1]
RUNBOOK = ROOT / "docs" / "lab-robot.md"


def _section(title: str) -> str:
    text = RUNBOOK.read_text()
    start = text.index(f"## {title}")
    end = text.find("\n## ", start + 1)
    return text[start:end if end > 0 else None]


def _first_cells(section: str) -> list[str]:
    rows = [line for line in section.splitlines() if line.startswith("| ")]
    return [row.split(" | ")[0].removeprefix("| ") for row in rows[2:]]  # no header, rule


def test_every_explained_message_is_in_the_code() -> None:
    source = "\n".join(p.read_text() for d in ("baxter_pour", "drivers")
                       for p in (ROOT / d).rglob("*.py"))
    cells = _first_cells(_section("10. What the messages mean"))
    assert len(cells) >= 10
    missing = [frag for cell in cells for frag in re.findall(r"`([^`]+)`", cell)
               if frag not in source]
    assert not missing, f"docs/lab-robot.md explains messages the code never prints: {missing}"


def test_the_doctor_table_is_the_doctors_checks() -> None:
    cells = _first_cells(_section("7. `baxter-pour doctor`"))
    assert [c.strip("`") for c in cells] == list(CHECKS)
