"""The evaluate sweep end to end on a small real store (procedural primitives): records and report,
the report recomputed from records.jsonl, resume after SIGKILL, bad input."""

from __future__ import annotations

import gzip
import lzma
import json
import os
import shutil
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from cgdb_mj.errors import CgdbInputError
from cgdb_mj.evaluate import (EvaluateConfig, judge, load_sweep, main, plot, query_family, query_scan, record_cross_test,
                              report, run)
from cgdb_mj.plan import SCAN
from cgdb_mj.ranking import TestModel, cross_test_order, cross_test_scores, verify_order
from tests.conftest import store_without_step

MODELS = ["box_000", "cylinder_000"]


@pytest.fixture(scope="module")
def store(tmp_path_factory):
    from cgdb_mj.build import main as build_main

    out = tmp_path_factory.mktemp("evaluate") / "prims.zarr"
    assert build_main(["--source", "primitives:1:2", "--out", str(out), "--workers", "2", "--quiet",
                       "--codebook-method", "kmeans", "--words", "64", "--planner-candidates", "60"]) == 0
    return out


def sweep_args(store, out, models=MODELS) -> list[str]:
    # Static only: resuming does not depend on the analyses, and the dynamic ones are tested above.
    return ["--db", str(store), "--out", str(out), "--models", *models, "--k", "2", "--top", "2", "--workers", "1",
            "--no-dynamic", "--verify", "0"]


@pytest.fixture(scope="module")
def static_sweep(store, tmp_path_factory):
    """An uninterrupted static sweep of both models (`sweep_args`): what an interrupted one must give."""
    out = tmp_path_factory.mktemp("static") / "sweep"
    assert main(sweep_args(store, out)) == 0
    return out


def test_a_sweep_writes_records_and_a_report_recomputable_from_them(store, tmp_path):
    config = EvaluateConfig(k=2, top=2)
    rep = run(str(store), tmp_path / "run", config, models=MODELS, workers=1, progress=False)
    lines = [json.loads(x) for x in (tmp_path / "run" / "records.jsonl").read_text().splitlines()]
    assert sorted((r["model"], r["view_set"]) for r in lines) == sorted((m, f) for m in MODELS for f in range(6))
    assert rep["models"] == 2 and rep["queries"] == 12
    again = report(sorted(lines, key=lambda r: (MODELS.index(r["model"]), r["view_set"])), config)
    assert again["success"] == rep["success"]
    for r in lines:
        if r["status"] == "ok":
            assert r["model"] not in r["neighbours"]
            assert sorted(r["orders"]["cross_test"]) == list(range(len(r["candidates"])))
            # The baselines are what they say: by the source model's own stored ε, best first, and
            # a permutation that is neither ranking.
            own = [c[3] for c in r["candidates"]]
            assert [own[j] for j in r["orders"]["own_epsilon"]] == sorted(own, reverse=True)
            assert sorted(r["orders"]["random"]) == list(range(len(own)))
            assert len(r["static"]) == len(r["candidates"])
            # The recorded cross-test and dynamic check give the recorded ranking and scores back.
            cands, table = record_cross_test(r)
            tried = r["verify"]["candidates"]
            assert len(r["verify"]["held"]) == len(tried)
            rows = {(cands[j].neighbour, cands[j].scale, cands[j].grasp): row for j, row in zip(tried, r["verify"]["held"])}
            models = [TestModel(n, s, np.eye(4), payload=i)
                      for i, (n, s) in enumerate(r["verify"]["models"] or r["cross_test"]["models"])]
            gate = models.pop(0) if models[0].name == SCAN else None

            def recorded(c, m):
                return bool(rows[(c.neighbour, c.scale, c.grasp)][m.payload]), 0.0

            order, again, _ = verify_order(cands, cross_test_order(cands, table), models, recorded, config.verify, gate,
                                        config.screen)
            assert again.tolist() == tried and order.tolist() == r["orders"]["cross_test"]
            assert np.array(r["scores"]).reshape(-1, 2).T.tolist() == [x.tolist() for x in cross_test_scores(cands, table)]
    assert any(r["verify"]["candidates"] for r in lines if r["status"] == "ok")
    # Not all orders alike: on a dozen queries a baseline that copied the cross-test would show.
    assert any(r["orders"]["own_epsilon"] != r["orders"]["cross_test"] for r in lines if r["status"] == "ok")
    for analysis, table in rep["success"].items():
        for order in ("cross_test", "own_epsilon", "random"):
            mean = table[order]["mean"]
            assert len(mean) == 2 and mean[0] <= mean[1] <= table["oracle"]["mean"][0] + 1e-12
    ok = [r for r in lines if r["status"] == "ok"]
    assert ok and all(len(r["dynamic_squeeze"]) == len(r["evaluated"]) == len(r["reason_paper"]) for r in ok)
    assert all(h == (why == "") for r in ok for h, why in zip(r["dynamic_paper"], r["reason_paper"]) if h is not None)
    assert (tmp_path / "run" / "evaluate.png").stat().st_size > 5_000
    saved = json.loads((tmp_path / "run" / "evaluate.json").read_text())
    assert saved["success"] == rep["success"] and saved["configuration"]["config"]["k"] == 2
    # Read back by users with the configuration it ran with, a model's records alone, a line a
    # kill cut short skipped but left in place (reading changes nothing), once archived (gzip).
    path = tmp_path / "run" / "records.jsonl"
    assert load_sweep(tmp_path / "run") == (lines, config)
    assert load_sweep(tmp_path / "run", models=[MODELS[1]])[0] == [r for r in lines if r["model"] == MODELS[1]]
    text = path.read_text()
    path.write_text(text + text[:50])  # the start of a line, no newline
    assert load_sweep(tmp_path / "run") == (lines, config) and path.read_text() != text
    path.write_text(text)
    path.unlink()
    for suffix, pack in ((".xz", lzma.compress), (".gz", gzip.compress)):
        archive = tmp_path / "run" / f"records.jsonl{suffix}"
        archive.write_bytes(pack(text.encode()))
        assert load_sweep(tmp_path / "run") == (lines, config), suffix
        archive.unlink()
    with pytest.raises(CgdbInputError, match="not a sweep's folder"):
        load_sweep(tmp_path)


def _record(model: str, view_set: int, static: list, orders: dict, dynamic: dict | None = None) -> dict:
    """A hand-made record: what `report` reads of one query."""
    n = len(static)
    rec = {"model": model, "view_set": view_set, "status": "ok", "static": static, "orders": orders,
           "seconds": {"query": 1.0}, "mj_collision_us": 10.0, "evaluated": sorted(dynamic or [])}
    for a in ("dynamic_paper", "dynamic_squeeze", "disturbance_paper", "disturbance_squeeze"):
        rec[a] = [(dynamic or {})[j] for j in rec["evaluated"]]
    for p in ("paper", "squeeze"):
        rec[f"reason_{p}"] = [None] * len(rec["evaluated"])
    assert all(sorted(o) == list(range(n)) for o in orders.values())
    return rec


def test_the_report_gives_the_share_grasped_within_the_first_n_on_records_of_known_shares():
    # View set 0: model a first succeeds at the cross-test's 2nd, own ε's 3rd, random's 1st
    # candidate; model b never (its oracle fails). View set 1: a at the cross-test's 1st (and
    # no other), b at its 3rd. Within the first n, averaged over the two view sets.
    recs = [
        _record("a", 0, [True, False, False], {"cross_test": [1, 0, 2], "own_epsilon": [2, 1, 0], "random": [0, 2, 1]}),
        _record("b", 0, [False, False, False], {"cross_test": [0, 1, 2], "own_epsilon": [0, 1, 2], "random": [2, 1, 0]}),
        _record("a", 1, [False, True, False], {"cross_test": [1, 0, 2], "own_epsilon": [2, 0, 1], "random": [2, 1, 0]}),
        _record("b", 1, [False, False, True], {"cross_test": [0, 1, 2], "own_epsilon": [2, 1, 0], "random": [0, 1, 2]}),
        {"model": "c", "view_set": 0, "status": "error", "reason": "no neighbour fits"},
    ]
    rep = report(recs, EvaluateConfig(top=3, dynamic=False))
    assert rep["models"] == 3 and rep["queries"] == 5 and rep["queries_failed"] == 1
    assert rep["errors"] == [{"model": "c", "view_set": 0, "reason": "no neighbour fits"}]
    s = rep["success"]["static"]
    # cross-test: set 0 [0, .5, .5], set 1 [.5, .5, 1]; own ε: set 0 [0, 0, .5], set 1 [.5, .5, 1];
    # random: set 0 [.5, .5, .5], set 1 [0, .5, 1].
    assert s["cross_test"]["mean"] == pytest.approx([0.25, 0.5, 0.75])
    assert s["cross_test"]["std"] == pytest.approx([0.25, 0.0, 0.25])
    assert s["own_epsilon"]["mean"] == pytest.approx([0.25, 0.25, 0.75])
    assert s["random"]["mean"] == pytest.approx([0.25, 0.5, 0.75])
    assert s["oracle"]["mean"] == pytest.approx([0.75] * 3)
    # A dynamic analysis reads its outcomes by candidate; one not simulated (after its order's
    # first success) counts as a failure.
    dyn = [_record("a", 0, [True, True], {"cross_test": [1, 0], "own_epsilon": [0, 1], "random": [1, 0]},
                   dynamic={0: False, 1: True}),
           _record("b", 0, [True, True], {"cross_test": [0, 1], "own_epsilon": [1, 0], "random": [0, 1]},
                   dynamic={0: True, 1: None})]
    d = report(dyn, EvaluateConfig(top=2))["success"]["dynamic_paper"]
    assert d["cross_test"]["mean"] == pytest.approx([1.0, 1.0])
    assert d["own_epsilon"]["mean"] == pytest.approx([0.0, 1.0])
    assert d["random"]["mean"] == pytest.approx([1.0, 1.0]) and d["oracle"]["mean"] == pytest.approx([1.0, 1.0])
    assert "scan_hull" not in d
    # The scan-hull baseline's grasps, in their own ε order: a's first holds, b's second (of two).
    dyn[0]["scan_hull"] = {"static": [True, False, True], "evaluated": [0, 1], "dynamic_paper": [True, False]}
    dyn[1]["scan_hull"] = {"static": [False, True], "evaluated": [0, 1], "dynamic_paper": [False, True]}
    for r in dyn:
        r["scan_hull"].update({k: r["scan_hull"]["dynamic_paper"] for k in
                               ("dynamic_squeeze", "disturbance_paper", "disturbance_squeeze")})
    both = report(dyn, EvaluateConfig(top=2))["success"]
    assert both["dynamic_paper"]["scan_hull"]["mean"] == pytest.approx([0.5, 1.0])
    assert both["static"]["scan_hull"]["mean"] == pytest.approx([0.5, 1.0])
    assert both["dynamic_paper"]["cross_test"] == d["cross_test"]  # the planner's figures as they were
    # In their own ε order, best first: a baseline whose best grasp closes succeeds at top 1.
    best_first = _record("c", 0, [True], {"cross_test": [0], "own_epsilon": [0], "random": [0]})
    best_first["scan_hull"] = {"static": [True, False], "evaluated": []}
    assert report([best_first], EvaluateConfig(top=2, dynamic=False))["success"]["static"]["scan_hull"]["mean"] == [1.0, 1.0]


def test_the_report_counts_only_each_orders_first_top_and_a_short_order_misses_the_rest():
    # top 2 of three candidates: the third's success is beyond it. top 3 of two: no third to succeed.
    beyond = _record("a", 0, [False, False, True], {"cross_test": [0, 1, 2], "own_epsilon": [0, 1, 2], "random": [2, 1, 0]})
    s = report([beyond], EvaluateConfig(top=2, dynamic=False))["success"]["static"]
    assert s["cross_test"]["mean"] == [0.0, 0.0] and s["random"]["mean"] == [1.0, 1.0]
    short = [_record("a", 0, [False, True], {o: [0, 1] for o in ("cross_test", "own_epsilon", "random")}),
             _record("b", 0, [False, False], {o: [0, 1] for o in ("cross_test", "own_epsilon", "random")})]
    s = report(short, EvaluateConfig(top=3, dynamic=False))["success"]["static"]
    assert s["cross_test"]["mean"] == [0.0, 0.5, 0.5] and s["oracle"]["mean"] == [0.5] * 3


def test_a_dynamic_oracle_is_that_analysis_own_and_the_speed_reference_is_the_median():
    # Both candidates close statically; neither holds dynamically: the dynamic oracle finds none.
    recs = [_record("a", 0, [True, True], {"cross_test": [0, 1], "own_epsilon": [1, 0], "random": [0, 1]},
                    dynamic={0: False, 1: False}) for _ in range(3)]
    for r, us in zip(recs, (10.0, 11.0, 30.0)):
        r["mj_collision_us"] = us
    rep = report(recs, EvaluateConfig(top=2))
    assert rep["success"]["static"]["oracle"]["mean"] == [1.0, 1.0]
    assert rep["success"]["dynamic_paper"]["oracle"]["mean"] == [0.0, 0.0]
    assert rep["seconds_per_query"]["reference_mj_collision_us"] == 11.0  # one slow query does not move it


# Barrett pre-grasps on the 6 x 6 x 10 cm box: out of reach (no contact), and two that close on
# it statically (the first too high for the paper's protocol to settle, the squeeze holds it).
FAR, HIGH, LOW, FAR2 = 0, 1, 2, 3
HEIGHTS = {FAR: 0.5, HIGH: 0.09, LOW: 0.051, FAR2: 0.4}


def test_static_judging_closes_each_orders_top_to_its_first_closure_and_the_others_for_the_oracle(hand, box):
    from cgdb_mj.evaluate import judge_static
    from cgdb_mj.grasping import static_grasp
    from tests.conftest import palm_above

    def close(j):
        return static_grasp(hand, box, palm_above(HEIGHTS[j]), np.zeros(4))

    # Neither of the top 2 closes: the oracle goes on to the first candidate that does, and stops.
    got = judge_static({"cross_test": np.array([FAR, FAR2, HIGH, LOW])}, 2, 4, close)
    assert sorted(got) == [FAR, HIGH, FAR2] and got[HIGH].form_closure and not got[FAR2].form_closure
    # Each order up to its first closure; one closed, the oracle is known.
    got = judge_static({"cross_test": np.array([HIGH, FAR, LOW, FAR2]), "random": np.array([FAR2, LOW, FAR, HIGH])},
                       2, 4, close)
    assert sorted(got) == [HIGH, LOW, FAR2]
    assert sorted(judge_static({"cross_test": np.array([HIGH, FAR, LOW, FAR2])}, 2, 4, close, every=True)) == [0, 1, 2, 3]


def test_dynamic_judging_simulates_each_protocol_on_its_own_to_its_first_grasp_held_everywhere(hand, box):
    from cgdb_mj.dynamics import UNTIL_FAILURE, dynamic_grasp
    from cgdb_mj.evaluate import judge_dynamic
    from cgdb_mj.grasping import static_grasp
    from tests.conftest import palm_above

    def simulate(j, protocol):
        T = palm_above(HEIGHTS[j])
        closed = static_grasp(hand, box, T, np.zeros(4)) if protocol == "squeeze" else None
        return dynamic_grasp(hand, box, T, np.zeros(4), protocol=protocol, disturb=True, closed=closed, config=UNTIL_FAILURE)

    orders, evaluated = {"cross_test": np.array([FAR, HIGH, LOW]), "random": np.array([HIGH, LOW, FAR])}, [FAR, HIGH, LOW]
    got = judge_dynamic(orders, 2, evaluated, simulate)
    # The paper's protocol: nothing holds in the cross-test's top 2, LOW does in the random order's.
    assert got["dynamic_paper"] == [False, False, True] and got["disturbance_paper"] == [False, False, True]
    assert got["reason_paper"] == ["no contacts", "not settled", ""]
    # The squeeze holds HIGH: both orders have their success, LOW is never simulated.
    assert got["dynamic_squeeze"] == [False, True, None] and got["disturbance_squeeze"] == [False, True, None]
    assert got["reason_squeeze"] == ["no contacts", "", None]
    every = judge_dynamic(orders, 2, evaluated, simulate, every=True)
    assert every["dynamic_squeeze"] == [False, True, True] and every["dynamic_paper"] == got["dynamic_paper"]


def test_the_six_queries_are_the_caps_round_the_viewpoints_nearest_the_box_faces():
    import trimesh

    from cgdb_mj.evaluate import query_views
    from cgdb_mj.views import viewpoints

    directions = viewpoints()
    queries = query_views(directions, trimesh.creation.box((0.06, 0.08, 0.10)))
    assert len(queries) == 6
    faces = np.vstack([np.eye(3), -np.eye(3)])
    # One query per face of the box, centred on the viewpoint nearest that face's normal.
    facing = [int(np.argmax(faces @ directions[c])) for c, _ in queries]
    assert sorted(facing) == list(range(6))
    for (centre, members), f in zip(queries, facing):
        assert centre == int(np.argmax(directions @ faces[f]))
        # Cap_π: a solid angle of π sr, the viewpoints within 60 degrees of the centre.
        near = directions @ directions[centre] / np.linalg.norm(directions, axis=1) / np.linalg.norm(directions[centre])
        assert members.tolist() == np.flatnonzero(near >= 0.5 - 1e-9).tolist() and centre in members


def test_resuming_keeps_every_whole_model_once_and_drops_a_cut_line_and_a_model_short_of_a_query(tmp_path):
    from cgdb_mj.evaluate import _read_records

    def lines(records):
        return "".join(json.dumps(r) + "\n" for r in records)

    path = tmp_path / "records.jsonl"
    whole = [{"model": "a", "view_set": v, "status": "ok"} for v in range(6)]
    short = [{"model": "b", "view_set": v, "status": "ok"} for v in range(5)]  # its last query lost
    path.write_text(lines(whole + short))
    assert _read_records(path) == whole and path.read_text() == lines(whole)
    # A line a kill cut short is dropped from the file too: the next model's lines start on a line of their own.
    path.write_text(lines(whole) + lines(whole[:1])[:20])
    assert _read_records(path) == whole and path.read_text() == lines(whole)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["records.jsonl"]
    # ... and a last line cut just before its newline, whole but unterminated, is ended.
    path.write_text(lines(whole)[:-1])
    assert _read_records(path) == whole and path.read_text() == lines(whole)
    # A failed query stays on record unless its model is to be tried again.
    failed = whole[:5] + [{"model": "a", "view_set": 5, "status": "error", "reason": "died"}]
    path.write_text(lines(failed))
    assert _read_records(path) == failed and _read_records(path, retry=["b"]) == failed
    assert _read_records(path, retry=["a"]) == [] and path.read_text() == ""


def test_comparing_two_sweeps_gives_each_ones_figures_and_an_interval_about_their_difference():
    from pathlib import Path

    from benchmarks.compare_sweeps import compare

    sweeps = Path(__file__).resolve().parents[1] / "benchmarks" / "results" / "evaluate"
    a, b = sweeps / "robot_primitives", sweeps / "robot_primitives_paper"
    res = compare(a, b, [1, 2, 5])
    assert res["models"] == 14 and res["queries"] == 84
    for side, folder in (("a", a), ("b", b)):
        # Every query of these sweeps ran: each side's share is its own report's.
        own = json.loads((folder / "evaluate.json").read_text())
        assert own["queries_failed"] == 0
        for analysis, rows in res["success"].items():
            assert list(rows) == ["top 1", "top 2", "top 5"], analysis
            for n in (1, 2, 5):
                figure = own["success"][analysis]["cross_test"]["mean"][n - 1]
                assert rows[f"top {n}"][side] == pytest.approx(figure, abs=1e-3)
    for rows in res["success"].values():
        for row in rows.values():
            lo, hi = row["95% interval"]
            assert row["b - a"] == pytest.approx(row["b"] - row["a"], abs=2e-3) and lo <= row["b - a"] <= hi
    # The models differ in how much the change costs them: the resampled interval has a width.
    lo, hi = res["success"]["dynamic_squeeze"]["top 1"]["95% interval"]
    assert lo < res["success"]["dynamic_squeeze"]["top 1"]["b - a"] < hi < 0  # the squeeze's drop is clear
    same = compare(a, a, [1])
    assert all(row["b - a"] == 0 and row["95% interval"] == [0, 0]
               for rows in same["success"].values() for row in rows.values())


def test_a_query_leaves_out_its_whole_ycb_family_and_only_it():
    names = ["025_mug", "065-a_cups", "065-b_cups", "065-j_cups", "072-a_toy_airplane", "box_000", "m1065"]
    assert query_family("065-b_cups", names) == ("065-a_cups", "065-b_cups", "065-j_cups")
    assert query_family("065-z_cups", names) == ("065-a_cups", "065-b_cups", "065-j_cups")  # an object from elsewhere
    assert query_family("025_mug", names) == ("025_mug",) and query_family("box_000", names) == ("box_000",)
    assert query_family("m1065", names) == ("m1065",) and query_family("026_sponge", names) == ()


def test_a_robot_scan_is_a_few_nearby_images_in_a_random_frame_and_its_grasps_are_judged_back_in_the_object(store):
    from cgdb_mj.database import Database
    from cgdb_mj.grasping import static_grasp
    from cgdb_mj.hands import load
    from cgdb_mj.sensor import random_frame, transform_scan

    db = Database(store)
    obj = db.object_model("box_000", 1.0)
    directions = db.root["views/directions"][:]
    robot = EvaluateConfig(sensor="robot", views=3)
    scan, T = query_scan(db, obj, directions[:12], robot, seed=7)
    assert scan.depth.shape[0] == 3 and np.array_equal(T, random_frame(7))
    # The same images in the object's frame, moved by T: the frame is the only difference.
    own, eye = query_scan(db, obj, directions[:12], EvaluateConfig(sensor="robot", views=3, frame="object"), seed=7)
    assert np.array_equal(eye, np.eye(4)) and np.allclose(transform_scan(own, T).points, scan.points)
    assert not np.allclose(own.points, scan.points, atol=0.05)
    # Three viewpoints about 25 degrees apart: the cameras' directions from the centre.
    eyes = own.T_frame_camera[:, :3, 3] - own.center
    eyes /= np.linalg.norm(eyes, axis=1, keepdims=True)
    assert 5 < np.degrees(np.arccos(np.clip(eyes[1:] @ eyes[0], -1, 1))).mean() < 60
    assert query_scan(db, obj, directions[:12], EvaluateConfig(), seed=7)[0].depth.shape[0] == 12
    # Stored grasps seen in that frame are judged in the object's: the stored closings come back.
    hand = load("barrett")
    g = db.grasps("box_000", 1.0)
    poses = [T @ P for P in g["T_object_palm"][:3]]
    back = np.linalg.inv(T)
    judged, _ = judge(hand, obj, None, [back @ P for P in poses], list(g["pregrasp_dofs"][:3]),
                   {"cross_test": np.arange(3)}, EvaluateConfig(top=3, dynamic=False, judge_all=True), 0.5)
    again = [static_grasp(hand, obj, P, d, mu=0.5).epsilon for P, d in zip(g["T_object_palm"][:3], g["pregrasp_dofs"][:3])]
    assert judged["static_epsilon"] == pytest.approx(again, abs=1e-6) and all(judged["static"])


def test_a_robot_sweep_with_the_scan_hull_baseline_records_and_reports_both(store, tmp_path):
    out = tmp_path / "robot"
    args = ["--db", str(store), "--out", str(out), "--models", MODELS[0], "--k", "2", "--top", "2", "--workers", "1",
            "--no-dynamic", "--verify", "0", "--sensor", "robot", "--hull-baseline", "60"]
    assert main(args) == 0
    lines = [json.loads(x) for x in (out / "records.jsonl").read_text().splitlines()]
    ok = [r for r in lines if r["status"] == "ok"]
    assert len(lines) == 6 and ok
    for r in ok:
        hull = r["scan_hull"]
        assert hull["epsilon"] == sorted(hull["epsilon"], reverse=True) and len(hull["static"]) == len(hull["epsilon"]) <= 15
        assert r["seconds"]["scan_hull"] == hull["seconds"] > 0
        T = np.array(r["T_frame"])
        assert np.allclose(T[:3, :3] @ T[:3, :3].T, np.eye(3), atol=1e-6) and not np.allclose(T, np.eye(4))
    rep = json.loads((out / "evaluate.json").read_text())
    assert set(rep["success"]["static"]) == {"cross_test", "own_epsilon", "random", "scan_hull", "oracle"}
    assert rep["seconds_per_query"]["scan_hull_median"] > 0 and rep["configuration"]["config"]["sensor"] == "robot"
    # The report names the command line and the commit that made its figures.
    assert rep["runs"][0]["command"] == ["python -m cgdb_mj.evaluate", *args]
    assert rep["runs"][0]["cgdb_mj_commit"] == rep["versions"]["cgdb_mj_commit"]
    # A random frame judged back in the object's: the candidates close as often as in the object's frame.
    assert rep["success"]["static"]["oracle"]["mean"][0] > 0.5


def test_judging_each_order_up_to_its_first_success_gives_the_figures_of_judging_every_candidate(store, tmp_path):
    # The planner's own dynamic check does not touch the judging: left out, the test is faster.
    config = EvaluateConfig(k=2, top=3, verify=0)
    first = run(str(store), tmp_path / "first", config, models=MODELS[:1], workers=1, progress=False)
    every = run(str(store), tmp_path / "every", EvaluateConfig(k=2, top=3, verify=0, judge_all=True), models=MODELS[:1],
                workers=1, progress=False)
    assert first["success"] == every["success"]
    lazy, full = (load_sweep(tmp_path / d)[0] for d in ("first", "every"))
    skipped = 0
    for a, b in zip(lazy, full):
        assert a["evaluated"] == b["evaluated"] and None not in b["static"]
        # Each order's candidates closed statically up to its first closure; the oracle known.
        assert all(x is None or x == y for x, y in zip(a["static"], b["static"]))
        assert any(x is True for x in a["static"]) == any(b["static"])
        for order in a["orders"].values():
            first_closure = next((i for i, j in enumerate(order[:3]) if b["static"][j]), 3)
            assert all(a["static"][j] is not None for j in order[: first_closure + 1][:3])
        for key in ("dynamic_paper", "dynamic_squeeze", "disturbance_paper", "disturbance_squeeze", "reason_paper"):
            assert None not in b[key]
            # What was simulated is what the full judging found; what was not comes after a success.
            assert all(x is None or x == y for x, y in zip(a[key], b[key]))
            skipped += a[key].count(None)
        for protocol in ("paper", "squeeze"):
            held = dict(zip(a["evaluated"], a[f"disturbance_{protocol}"]))
            for order in a["orders"].values():
                first_success = next((i for i, j in enumerate(order[:3]) if held[j]), 3)
                assert all(held[j] is not None for j in order[: first_success + 1][:3])
    assert skipped > 0  # on these easy shapes the first candidate often holds
    assert sum(r["static"].count(None) for r in lazy) > 0  # ... and closes
    sims = first["dynamic_simulations"]
    for protocol in ("paper", "squeeze"):
        assert sims[protocol] == sims["candidates"] - sum(r[f"dynamic_{protocol}"].count(None) for r in lazy)
    assert every["dynamic_simulations"] == {"candidates": sims["candidates"], "paper": sims["candidates"],
                                            "squeeze": sims["candidates"]}
    # The depth of judging is not part of a folder's identity: a fuller judging extends a sweep.
    assert run(str(store), tmp_path / "first", EvaluateConfig(k=2, top=3, verify=0, judge_all=True), models=MODELS[:1],
               workers=1, progress=False)["success"] == first["success"]


def test_a_killed_sweep_resumes_to_the_same_report(store, static_sweep, tmp_path):
    out = tmp_path / "killed"
    cmd = [sys.executable, "-m", "cgdb_mj.evaluate", *sweep_args(store, out)]
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
    records = out / "records.jsonl"
    deadline = time.time() + 300
    runs = out / "runs.jsonl"  # written just after the model's records
    while not (runs.exists() and records.read_text().count("\n") >= 6) and proc.poll() is None and time.time() < deadline:
        time.sleep(0.05)
    assert proc.poll() is None, "the sweep finished before it could be killed"
    os.killpg(proc.pid, signal.SIGKILL)
    proc.wait()
    assert records.read_text().count("\n") == 6  # the first model, and nothing of the second
    assert subprocess.run(cmd, stdout=subprocess.DEVNULL).returncode == 0
    lines = [json.loads(x) for x in records.read_text().splitlines()]
    assert len(lines) == 12 and len({(r["model"], r["view_set"]) for r in lines}) == 12
    fresh = json.loads((static_sweep / "evaluate.json").read_text())
    rep = json.loads((out / "evaluate.json").read_text())
    assert rep["success"] == fresh["success"]
    # The killed run's line counts its time to the model it wrote; the one that finished says what
    # it computed: the sweep's wall time is the sum.
    logged = rep["runs"]
    assert [(r["models_computed"], r["models_reused"], r["ended"]) for r in logged] == [(1, 0, False), (1, 1, True)]
    assert all(r["wall_seconds"] > 0 for r in logged)
    assert logged == [json.loads(x) for x in runs.read_text().splitlines()]


def test_a_sweep_of_more_models_in_the_same_folder_reuses_those_done(store, static_sweep, tmp_path):
    out = tmp_path / "grown"
    assert main(sweep_args(store, out, MODELS[:1])) == 0
    first = (out / "records.jsonl").read_text()
    assert first.count("\n") == 6
    assert main(sweep_args(store, out)) == 0
    both = (out / "records.jsonl").read_text()
    assert both.startswith(first) and both.count("\n") == 12  # the first model's lines untouched, not redone
    assert json.loads((out / "evaluate.json").read_text())["success"] == \
        json.loads((static_sweep / "evaluate.json").read_text())["success"]
    rep = json.loads((out / "evaluate.json").read_text())
    assert rep["models"] == 2 and rep["configuration"]["models"] == MODELS
    from cgdb_mj.database import Database

    assert rep["configuration"]["store_models"] == len(Database(store))  # the store's size, with the figures
    # Each run that computed models is on record with its wall time and speed reference.
    assert [(r["models_computed"], r["models_reused"]) for r in rep["runs"]] == [(1, 0), (1, 1)]
    assert all(r["wall_seconds"] > 0 and r["reference_mj_collision_us"] > 0 and r["workers"] == 1 for r in rep["runs"])
    # Other settings in the same folder are refused.
    assert main([*sweep_args(store, out), "--seed", "1"]) == 2
    # A folder from before sweeps could grow (its marker lists the models) grows the same way.
    marker = out / ".cgdb_mj-evaluate"
    marker.write_text(json.dumps({**json.loads(marker.read_text()), "models": MODELS[:1]}))
    assert main(sweep_args(store, out)) == 0
    assert (out / "records.jsonl").read_text() == both
    assert len(json.loads((out / "evaluate.json").read_text())["runs"]) == 2  # nothing computed, no run logged
    # ... and one from before the planner's dynamic check (no "verify") is a --verify 0 sweep.
    held = json.loads(marker.read_text())
    del held["config"]["verify"]
    marker.write_text(json.dumps(held))
    assert load_sweep(out)[1].verify == 0
    assert main(sweep_args(store, out)) == 0 and (out / "records.jsonl").read_text() == both
    assert main([a for a in sweep_args(store, out) if a not in ("--verify", "0")]) == 2
    # ... and one from before the stand-ins for unfit neighbours (no "reach") holds --reach 0 records.
    held = json.loads(marker.read_text())
    del held["config"]["reach"]
    marker.write_text(json.dumps(held))
    assert load_sweep(out)[1].reach == 0 and main(sweep_args(store, out)) == 2
    marker.write_text(json.dumps({**held, "config": {**held["config"], "reach": 3}}))
    # An archived sweep (xz or gzip) is extended the same way: nothing is computed again.
    for suffix, pack in ((".xz", lzma.compress), (".gz", gzip.compress)):
        (out / f"records.jsonl{suffix}").write_bytes(pack(both.encode()))
        (out / "records.jsonl").unlink()
        assert main(sweep_args(store, out, MODELS[:1])) == 0
        assert (out / "records.jsonl").read_text() == both and not (out / f"records.jsonl{suffix}").exists()


def test_a_model_with_a_query_missing_is_evaluated_again_and_a_failed_one_when_asked(store, static_sweep, tmp_path):
    out = tmp_path / "partial"
    shutil.copytree(static_sweep, out)
    records = out / "records.jsonl"
    fresh = json.loads((static_sweep / "evaluate.json").read_text())["success"]
    lines = records.read_text().splitlines(keepends=True)
    records.write_text("".join(lines[:9]))  # whole lines, but the second model's last 3 queries lost
    assert main(sweep_args(store, out)) == 0
    done = [json.loads(x) for x in records.read_text().splitlines()]
    assert sorted((r["model"], r["view_set"]) for r in done) == sorted((m, v) for m in MODELS for v in range(6))
    assert json.loads((out / "evaluate.json").read_text())["success"] == fresh
    # A failed query stays on record (resuming computes nothing twice) unless asked to retry it.
    done[0] = {**done[0], "status": "error", "reason": "its worker died while evaluating it"}
    records.write_text("".join(json.dumps(r) + "\n" for r in done))
    assert main([*sweep_args(store, out), "--models", *MODELS, MODELS[0]]) == 0  # a name twice is one model
    rep = json.loads((out / "evaluate.json").read_text())
    assert rep["queries_failed"] == 1 and rep["models"] == 2 and records.read_text().count("\n") == 12
    assert main([*sweep_args(store, out), "--retry-failed"]) == 0
    rep = json.loads((out / "evaluate.json").read_text())
    assert rep["queries_failed"] == 0 and rep["success"] == fresh and records.read_text().count("\n") == 12


def test_a_sweep_on_dask_workers_of_two_threads_gives_the_pools_report(store, static_sweep, tmp_path):
    distributed = pytest.importorskip("distributed")
    config = EvaluateConfig(k=2, top=2, dynamic=False, verify=0)
    # Two threads of one worker process evaluate both models at once: each keeps its own store,
    # hand and cached scenes.
    with distributed.LocalCluster(n_workers=1, threads_per_worker=2, processes=True, dashboard_address=None) as cluster:
        rep = run(str(store), tmp_path / "dask", config, models=MODELS, scheduler=cluster.scheduler_address, progress=False)
    assert rep["success"] == json.loads((static_sweep / "evaluate.json").read_text())["success"]
    assert rep["runs"][0]["scheduler"] == cluster.scheduler_address and rep["runs"][0]["workers"] is None


def test_bad_input_is_a_one_line_error(store, tmp_path, capsys):
    assert main(["--db", str(store), "--out", str(tmp_path / "a"), "--models", "no_such_model"]) == 2
    assert "unknown model" in capsys.readouterr().err
    assert main(["--db", str(store), "--out", str(tmp_path / "b"), "--top", "0"]) == 2
    assert "--top" in capsys.readouterr().err
    assert main(["--db", str(store), "--out", str(tmp_path / "b"), "--verify", "-1"]) == 2
    assert "--verify" in capsys.readouterr().err
    assert main(["--db", str(store), "--out", str(tmp_path / "b"), "--screen", "-1"]) == 2
    assert "--screen" in capsys.readouterr().err
    assert main(["--db", str(store), "--out", str(tmp_path / "b"), "--reach", "-1"]) == 2
    assert "--reach" in capsys.readouterr().err
    assert main(["--db", str(store), "--out", str(tmp_path / "b"), "--k", "50"]) == 2
    assert "--k 50" in capsys.readouterr().err
    assert main(["--db", str(store), "--out", str(tmp_path / "b"), "--hand", "robotiq"]) == 2
    assert "--hand 'robotiq': choose one of barrett, panda" in capsys.readouterr().err
    assert main(["--db", str(store), "--out", str(tmp_path / "b"), "--hand", "panda"]) == 2
    assert "not for the hand 'panda': add them with `python -m cgdb_mj.build --hand panda" in capsys.readouterr().err
    assert not (tmp_path / "b").exists()
    (tmp_path / "theirs").mkdir()
    (tmp_path / "theirs" / "notes.txt").write_text("mine")
    assert main(["--db", str(store), "--out", str(tmp_path / "theirs"), "--models", MODELS[0]]) == 2
    assert "did not make" in capsys.readouterr().err
    assert (tmp_path / "theirs" / "notes.txt").read_text() == "mine"
    # A store without grasps.
    copy = store_without_step(store, tmp_path / "nograsps.zarr", "grasps")
    assert main(["--db", str(copy), "--out", str(tmp_path / "c")]) == 2
    assert "no grasps" in capsys.readouterr().err


def test_a_sweep_plans_and_judges_with_a_labs_own_hand_from_its_description_file(store, tmp_path):
    """`build --hand FILE` adds a URDF gripper's grasps to a store, and `evaluate --hand FILE`
    plans, cross-tests and judges with that hand: its records are the jaw's (two DOFs)."""
    import shutil

    from cgdb_mj.build import main as build_main
    from cgdb_mj.database import Database
    from tests.test_hands import _jaw

    copy = tmp_path / "prims.zarr"
    shutil.copytree(store, copy)
    desc = _jaw(tmp_path)
    assert build_main(["--source", "primitives:1:2", "--out", str(copy), "--workers", "2", "--quiet", "--steps", "grasps",
                       "--codebook-method", "kmeans", "--words", "64", "--planner-candidates", "60", "--hand", str(desc)]) == 0
    assert Database(copy).hands == ("barrett", "jaw")
    out = tmp_path / "sweep"
    assert main([*sweep_args(copy, out), "--hand", str(desc)]) == 0
    records, config = load_sweep(out)
    assert config.hand == str(desc.resolve())
    planned = [r for r in records if r["status"] == "ok" and r["candidates"]]
    assert planned, [r.get("reason") for r in records]
    db = Database(copy)
    for r in planned:
        for neighbour, scale, row, eps in r["candidates"]:
            assert db.grasps(neighbour, scale, hand="jaw")["epsilon"][row] == eps


def test_a_hand_description_given_by_a_relative_path_is_kept_absolute(tmp_path, monkeypatch):
    # Workers, a Dask worker on another folder too, load the hand by this path.
    from tests.test_hands import _jaw

    _jaw(tmp_path)
    monkeypatch.chdir(tmp_path)
    assert EvaluateConfig(hand="jaw.toml").hand == str(tmp_path.resolve() / "jaw.toml")
    with pytest.raises(CgdbInputError, match="--hand nothere.toml: no such hand description file"):
        EvaluateConfig(hand="nothere.toml")


def test_a_sweep_whose_every_query_failed_still_reports_why(tmp_path):
    records = [{"model": "m", "view_set": f, "status": "error", "reason": "alignment failed"} for f in range(6)]
    rep = report(records, EvaluateConfig())
    assert rep["queries_failed"] == 6 and rep["never_evaluated"] == ["m"]
    assert {e["reason"] for e in rep["errors"]} == {"alignment failed"}
    plot(rep, tmp_path / "evaluate.png", 5)
    assert (tmp_path / "evaluate.png").stat().st_size > 0


def test_objects_the_store_has_never_seen_are_made_simulable_and_judged_on_their_own_geometry(store, tmp_path):
    # Other primitives (seed 7) than the store's (seed 2): same names, so each store namesake is left out.
    rep = run(str(store), tmp_path / "new", EvaluateConfig(k=2, top=2, dynamic=False, verify=0), objects="primitives:1:7",
              models=["sphere_000"], workers=1, progress=False)
    lines = [json.loads(x) for x in (tmp_path / "new" / "records.jsonl").read_text().splitlines()]
    assert rep["models"] == 1 and len(lines) == 6
    ok = [r for r in lines if r["status"] == "ok"]
    assert len(ok) >= 5 and all("sphere_000" not in r["neighbours"] for r in ok)
    # A sphere is grasped by nearly any borrowed pre-grasp: the oracle finds one in every query.
    assert rep["success"]["static"]["oracle"]["mean"][0] == 1.0
    with pytest.raises(CgdbInputError, match="unknown model"):
        run(str(store), tmp_path / "new2", EvaluateConfig(), objects="primitives:1:7", models=["nope"], progress=False)


def children(pid: int, only_workers: bool = False) -> set[int]:
    """The child processes of ``pid`` (with ``only_workers``, a spawned pool's workers alone)."""
    kids = set()
    for d in os.listdir("/proc"):
        try:
            if d.isdigit() and open(f"/proc/{d}/stat").read().rsplit(")", 1)[1].split()[1] == str(pid):
                if not only_workers or b"spawn_main" in open(f"/proc/{d}/cmdline", "rb").read():
                    kids.add(int(d))
        except OSError:
            pass
    return kids


def test_a_worker_killed_mid_sweep_costs_no_model(store, tmp_path):
    # As the kernel's OOM killer would: one pool worker dies, taking the pool with it. The models
    # the pool failed run again (one at a time until the one that kills its worker shows itself).
    out = tmp_path / "oom"
    cmd = [sys.executable, "-m", "cgdb_mj.evaluate", "--db", str(store), "--out", str(out), "--models", *MODELS,
           "--k", "2", "--top", "2", "--workers", "2", "--no-dynamic", "--verify", "0"]
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline = time.time() + 120
    while len(children(proc.pid, only_workers=True)) < 2 and proc.poll() is None and time.time() < deadline:
        time.sleep(0.1)
    time.sleep(2.0)  # the workers have their models
    assert proc.poll() is None, "the sweep finished before a worker could be killed"
    os.kill(min(children(proc.pid, only_workers=True)), signal.SIGKILL)
    assert proc.wait(timeout=600) == 0
    lines = [json.loads(x) for x in (out / "records.jsonl").read_text().splitlines()]
    assert sorted((r["model"], r["view_set"]) for r in lines) == sorted((m, v) for m in MODELS for v in range(6))
    assert all(r["status"] == "ok" for r in lines)


def test_a_sweep_stopped_with_sigterm_leaves_no_worker_running(store, tmp_path):
    out = tmp_path / "stopped"
    cmd = [sys.executable, "-m", "cgdb_mj.evaluate", "--db", str(store), "--out", str(out), "--models", *MODELS,
           "--workers", "2", "--no-dynamic"]
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline = time.time() + 120
    while len(children(proc.pid)) < 2 and proc.poll() is None and time.time() < deadline:
        time.sleep(0.1)
    workers = children(proc.pid)
    assert len(workers) >= 2 and proc.poll() is None
    proc.send_signal(signal.SIGTERM)
    proc.wait()
    def running(pid: int) -> bool:  # an exited worker nobody reaped yet is a zombie, not running
        try:
            return open(f"/proc/{pid}/stat").read().rsplit(")", 1)[1].split()[0] != "Z"
        except OSError:
            return False

    deadline = time.time() + 10
    while any(running(p) for p in workers) and time.time() < deadline:
        time.sleep(0.1)
    left = [open(f"/proc/{p}/cmdline").read().replace("\0", " ")[:120] for p in workers if running(p)]
    assert not left
