"""The notebooks run top to bottom on the default database (users start from them)."""

from __future__ import annotations

import json
from pathlib import Path

import matplotlib
import pytest

NOTEBOOKS = sorted((Path(__file__).resolve().parents[1] / "notebooks").glob("*.ipynb"))


def test_there_are_notebooks():
    assert NOTEBOOKS, "notebooks/ holds no .ipynb"


@pytest.mark.parametrize("path", NOTEBOOKS, ids=lambda p: p.name)
def test_notebook_runs(path, monkeypatch):
    matplotlib.use("Agg")  # no display; figures are drawn and discarded
    monkeypatch.chdir(path.parent)  # notebooks open files relative to their folder
    cells = [c for c in json.loads(path.read_text())["cells"] if c["cell_type"] == "code"]
    namespace: dict = {"__name__": "__main__"}
    try:
        for i, cell in enumerate(cells):
            exec(compile("".join(cell["source"]), f"{path.name} cell {i}", "exec"), namespace)
    finally:
        import matplotlib.pyplot as plt

        plt.close("all")
