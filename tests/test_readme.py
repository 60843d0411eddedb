"""The README's figures are the committed results': its headline table is the one
`benchmarks/headline.py` writes from `benchmarks/results/evaluate/robot_headline.json`."""

from __future__ import annotations

import json
from pathlib import Path

from benchmarks.headline import RESULTS, markdown

README = Path(__file__).resolve().parent.parent / "README.md"


def _figures(rows: list[str]) -> list[list[str]]:
    """The figure cells (bold kept) of markdown table rows, the set and planner columns dropped."""
    return [[c.strip() for c in row.strip().strip("|").split("|")][2:] for row in rows]


def test_the_readme_headline_table_is_the_committed_one():
    made = markdown(json.loads((RESULTS / "robot_headline.json").read_text())).splitlines()
    text = README.read_text()
    start = text.index(made[0])  # the header, as headline.py writes it
    shown = text[start:].split("\n\n")[0].splitlines()
    assert len(shown) == len(made)
    for got, want in zip(_figures(shown[2:]), _figures(made[2:]), strict=True):
        assert got == want, (got, want)
