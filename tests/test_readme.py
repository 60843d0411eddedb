"""The README's figures are the committed results': its headline table is the one
`benchmarks/headline.py` writes from `benchmarks/results/evaluate/robot_headline.json`."""

from __future__ import annotations

import json
from pathlib import Path

from benchmarks.headline import RESULTS, markdown
from tests.conftest import table_figures

README = Path(__file__).resolve().parent.parent / "README.md"


def test_the_readme_headline_table_is_the_committed_one():
    made = markdown(json.loads((RESULTS / "robot_headline.json").read_text())).splitlines()
    text = README.read_text()
    start = text.index(made[0])  # the header, as headline.py writes it
    shown = text[start:].split("\n\n")[0].splitlines()
    assert len(shown) == len(made)
    for got, want in zip(table_figures(shown[2:]), table_figures(made[2:]), strict=True):
        assert got == want, (got, want)
