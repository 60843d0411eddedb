"""The quick start's command, `python -m cgdb_mj` (what `bash scripts/demo.sh` runs after installing)."""

from __future__ import annotations

import functools
import re
import subprocess
import sys

import numpy as np
import pytest

from cgdb_mj.demo import DEFAULT_DATABASE, main, show_neighbours


@pytest.fixture(scope="module")
def quick_start():
    """`python -m cgdb_mj --n 10`; it also leaves the mug's convex parts in the session's coacd
    cache, so that the tests running the demo in this process do not decompose it again."""
    return subprocess.run([sys.executable, "-m", "cgdb_mj", "--n", "10"], capture_output=True, text=True, timeout=300)


def test_the_quick_start_grasps_the_mug_and_shows_its_neighbours(quick_start):
    out = quick_start
    assert out.returncode == 0, out.stderr[-2000:]
    text = out.stdout
    assert text.startswith("025_mug: ")
    closed = re.search(r"(\d+) pre-grasps closed in [\d.]+ s; (\d+) in form closure", text)
    assert closed and closed.group(1) == "10" and int(closed.group(2)) >= 3, text  # 8 of 10 with seed 0
    eps = float(re.search(r"epsilon = ([\d.]+)", text).group(1))
    assert 0.05 < eps <= 1.0
    assert "T_object_palm =" in text and "final DOFs" in text
    # Then the mug's nearest models in the default database, cups, with their stored grasps.
    assert f"({69} YCB objects)" in text and DEFAULT_DATABASE.is_dir()
    neighbours = re.findall(r"^  (\S+) +Jaccard distance ([\d.]+) \(best view \d+\); 15 stored grasps", text, re.M)
    assert len(neighbours) == 3 and "025_mug" not in [n for n, _ in neighbours]
    assert sum(n.endswith("_cups") for n, _ in neighbours) >= 2, neighbours
    distances = [float(d) for _, d in neighbours]
    assert distances == sorted(distances) and distances[0] < 0.9


def test_the_quick_start_refuses_unknown_objects_in_one_line():
    out = subprocess.run([sys.executable, "-m", "cgdb_mj", "--object", "mugg"], capture_output=True, text=True, timeout=120)
    assert out.returncode == 2 and out.stdout == ""
    assert out.stderr.strip() == "error: --object 'mugg' is not a YCB object: did you mean 025_mug?"


@functools.cache
def _barrett_and_mug():
    from cgdb_mj.collections import ycb
    from cgdb_mj.hands import load
    from cgdb_mj.objects import ObjectModel

    return load("barrett"), ObjectModel.from_mesh(ycb()["025_mug"].load_mesh(), "025_mug")


def _mug_grasps(n: int, seed: int) -> list:
    """The demo's grasps recomputed with the library: the Barrett on the YCB mug."""
    from cgdb_mj.grasping import sample_pregrasps, static_grasp

    hand, obj = _barrett_and_mug()
    return hand, [static_grasp(hand, obj, T, d) for T, d in sample_pregrasps(hand, obj, n, seed)]


def _run_demo(argv: list[str], capsys) -> tuple[int, str, str]:
    saved = np.get_printoptions()
    try:
        rc = main(argv)
    finally:
        np.set_printoptions(**saved)  # the demo sets numpy's print options for its output
    out = capsys.readouterr()
    return rc, out.out, out.err


def test_the_quick_start_prints_the_best_of_the_closures_it_counts(quick_start, capsys):
    # The command's own run (seed 0): its ε is the best of its pre-grasps'.
    _, seed0 = _mug_grasps(10, 0)
    shown = float(re.search(r"epsilon = ([\d.]+)", quick_start.stdout).group(1))
    assert shown == pytest.approx(max(r.epsilon for r in seed0 if r.form_closure), abs=1e-4)
    # Another seed, other pre-grasps: 4 of 6 close, the best is neither the first nor the last.
    hand, results = _mug_grasps(6, 1)
    closures = [r for r in results if r.form_closure]
    assert 0 < len(closures) < len(results)
    best = max(closures, key=lambda r: r.epsilon)
    assert best is not closures[0] and best is not closures[-1]
    rc, text, err = _run_demo(["--n", "6", "--seed", "1"], capsys)
    assert rc == 0, err
    assert "barrett: 6 pre-grasps closed in " in text and f"; {len(closures)} in form closure (ε > 0)" in text
    assert f"epsilon = {best.epsilon:.4f}, GWS volume = {best.volume:.3e}" in text
    rows = text.split("T_object_palm =\n")[1].splitlines()[:4]
    T = np.array([[float(x) for x in row.strip().strip("[]").split()] for row in rows])
    assert T == pytest.approx(best.T_object_palm, abs=1e-4)
    dofs = lambda values: ", ".join(f"{n}={v:.3f}" for n, v in zip(hand.dof_names, values))  # noqa: E731
    assert f"  pre-grasp DOFs {dofs(best.pregrasp_dofs)}\n" in text
    assert f"  final DOFs     {dofs(best.dofs)}\n" in text
    assert f"  contacts {best.n_contacts} on {sorted(set(best.contact_link_names))}" in text


def test_the_quick_start_takes_no_pre_grasps_but_refuses_a_negative_count(quick_start, capsys):
    rc, text, err = _run_demo(["--n", "0"], capsys)
    assert rc == 0 and err == "", err
    assert "barrett: 0 pre-grasps closed in " in text and "; 0 in form closure" in text
    assert "best grasp" not in text
    rc, text, err = _run_demo(["--n", "-1"], capsys)
    assert rc == 2 and text == ""
    assert err.strip() == "error: --n -1: give a number of pre-grasps >= 0"


def test_the_quick_starts_neighbours_are_the_mugs_nearest_by_jaccard_distance(capsys):
    from cgdb_mj.database import Database

    db = Database(DEFAULT_DATABASE)
    capsets = np.asarray(db.capsets(np.pi))
    i = db.index("025_mug")
    bits = lambda x: np.unpackbits(x.view(np.uint8), axis=-1).sum(axis=-1)  # noqa: E731
    cap = capsets[i, 0]  # the mug's Cap around view 0, against every view of every model
    distance = (1 - bits(capsets & cap) / bits(capsets | cap)).min(axis=1)
    distance[i] = np.inf  # the mug itself left out
    nearest = np.argsort(distance, kind="stable")[:3]
    show_neighbours("025_mug")
    text = capsys.readouterr().out
    assert "(69 YCB objects) to 025_mug's Cap_pi around view 0:" in text
    shown = re.findall(r"^  (\S+) +Jaccard distance ([\d.]+) \(best view \d+\); (\d+) stored grasps at scale 1.0, best ε ([\d.]+)$",
                       text, re.M)
    assert [name for name, *_ in shown] == [db.names[j] for j in nearest]
    for (name, d, count, eps), j in zip(shown, nearest):
        assert float(d) == pytest.approx(distance[j], abs=6e-4), name
        g = db.grasps(int(j), 1.0)
        assert int(count) == len(g["epsilon"]) and eps == f"{max(g['epsilon']):.4f}", name
