"""The notebooks run top to bottom on the default database (users start from them)."""

from __future__ import annotations

import json
from pathlib import Path

import matplotlib
import pytest

NOTEBOOKS = sorted((Path(__file__).resolve().parents[1] / "notebooks").glob("*.ipynb"))


def _check_neighbours_and_alignment(ns: dict) -> None:
    # What the notebook shows: the left-out object is not among its neighbours, its own model
    # aligns to within 20 degrees and 2 cm, and a top-4 grasp closes on the true object.
    assert ns["name"] not in ns["plan"].neighbours.names
    assert ns["own_error_deg"] < 20 and ns["own_error_mm"] < 20 and ns["own"].fitness > 0.8
    assert any(ns["top_closed"])
    page = ns["plan_page"]  # the 3D page: the plan's ranked candidates, the best first
    assert page.meta["items"][0]["label"] == f"rank 1 of {len(ns['plan'].candidates)} (best)" and len(page.html) < 5e6


def _check_explore_database(ns: dict) -> None:
    # What the notebook shows: all 60 depth views of the mug, each a picture of it; the view's
    # neighbours are cups (the mug left out), and so are the soup can scan's after the other can;
    # the stored grasps re-simulate to their stored ε; the grasp picture shows the hand on the mug.
    import numpy as np

    depth = ns["depth"]
    assert depth.shape[0] == 60 and (depth > 0).any(axis=(1, 2)).all()
    assert len(ns["fig"].axes) == 6  # the last figure drawn: the scan's three images and three neighbours
    assert "025_mug" not in ns["view_neighbours"]
    assert all(n.endswith("_cups") for n in ns["view_neighbours"]), ns["view_neighbours"]
    found = ns["found"]
    assert ns["scanned"] not in found.names and found.names[0] == "002_master_chef_can", found.names
    assert all(n.endswith("_cups") or n in ("025_mug", "002_master_chef_can") for n in found.names), found.names
    assert len(ns["resimulated"]) == 5
    for stored, again in ns["resimulated"]:
        assert again == pytest.approx(stored, abs=1e-4)
    rgb = ns["grasp_picture"]
    assert rgb.shape == (360, 480, 3)
    hand_orange = (rgb[..., 0] > 150) & (rgb[..., 1] < 130) & (rgb[..., 2] < 80)
    assert 0.05 < hand_orange.mean() < 0.6  # the hand fills part of the picture
    assert np.ptp(rgb.reshape(-1, 3), axis=0).min() > 100
    page = ns["grasps_page"]  # the 3D page: one item per stored grasp of the mug
    assert len(page.meta["items"]) == len(ns["db"].grasps("025_mug", 1.0)["epsilon"]) and len(page.html) < 5e6


def _check_sweep_records(ns: dict) -> None:
    # What the notebook shows: the committed sweep's report comes back from its records alone, the
    # library's rule gives every recorded order back from the recorded cross-test, a rule written in
    # the notebook agrees with the report where it is the library's, and a model run again
    # reproduces its records.
    assert ns["recomputed"]
    assert ns["recorded_order_agrees"] == len(ns["ok"]) > 400
    static = ns["rep"]["success"]["static"]["cross_test"]["mean"]
    assert ns["static_by_rule"]["cross-test (the library)"].tolist() == pytest.approx([static[0], static[1], static[3]], abs=1e-3)
    assert not ns["replay_differences"], f"025_mug run again differs from its records at (view set, field): {ns['replay_differences']}"
    assert ns["replay_agrees"]


def _check_hands(ns: dict) -> None:
    # What the notebook shows: every shipped hand has grasps in the store, each hand's best stored
    # grasp re-simulates to its stored ε, and each hand plans from the scan of an object left out
    # of the store, its nearest models' grasps of that hand closing on the true object.
    from cgdb_mj import hands

    assert set(ns["counts"]) == set(hands.names())
    assert {h for h, *_ in ns["resimulated"]} == set(hands.names())
    for h, model, stored, again in ns["resimulated"]:
        assert again == pytest.approx(stored, abs=1e-4), (h, model)
    for h, plan in ns["plans"].items():
        assert ns["name"] not in plan.neighbours.names and plan.candidates, h
        assert any(ns["top_closed"][h]), (h, ns["top_closed"][h])


CHECKS = {"neighbours_and_alignment.ipynb": _check_neighbours_and_alignment,
          "hands.ipynb": _check_hands,
          "explore_database.ipynb": _check_explore_database,
          "sweep_records.ipynb": _check_sweep_records}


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
    CHECKS.get(path.name, lambda ns: None)(namespace)


def test_notebooks_are_committed_with_their_outputs():
    for path in NOTEBOOKS:
        if path.name in CHECKS:
            cells = [c for c in json.loads(path.read_text())["cells"] if c["cell_type"] == "code"]
            assert all(c.get("outputs") for c in cells), f"{path.name} has cells without outputs: run it before committing"
