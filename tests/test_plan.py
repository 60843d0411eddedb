"""The planner on the default database: transfer is exact, the ranking is the cross-test's, the
simulate hook sees the aligned models, bad input is one CgdbInputError, and the CLI writes its files."""

from __future__ import annotations

import json

import numpy as np
import pytest

from cgdb_mj import CgdbInputError
from cgdb_mj.database import Database
from cgdb_mj.demo import DEFAULT_DATABASE
from cgdb_mj.plan import (SCAN, PlanOptions, dynamic_check, find_neighbours, main, no_candidate_reason, plan_from_scan,
                          scan_hull, transfer)
from cgdb_mj.ranking import TestModel, cross_test_order, in_model_frame
from cgdb_mj.sensor import nearby_directions, normalize_sensor_views, simulated_scan
from tests.conftest import store_without_step


@pytest.fixture(scope="module")
def db():
    return Database(DEFAULT_DATABASE)


@pytest.fixture(scope="module")
def scan(db):
    return simulated_scan(db.object_model("006_mustard_bottle", 1.0), nearby_directions(3, 0.4, 4), seed=4, params=db.config.views)


@pytest.fixture(scope="module")
def plan(db, scan, hand):
    return plan_from_scan(scan, db, hand, k=3, exclude="006_mustard_bottle")


def test_plan_leaves_the_excluded_model_out_and_ranks_by_cross_test(db, plan):
    assert "006_mustard_bottle" not in plan.neighbours.names and len({m.name for m in plan.models}) == 3
    assert 0 < len(plan.candidates) <= 90
    stored = sorted(db.scales)
    for name in plan.neighbours.names:
        # Paper, footnote 2: the stored scales on either side of the estimated size, or the end one.
        r, chosen = plan.relative_size[name], plan.scales[name]
        assert set(chosen) <= set(stored)
        if len(chosen) == 2:
            assert chosen[0] <= r <= chosen[1] and not any(chosen[0] < s < chosen[1] for s in stored)
        else:
            assert (chosen == (stored[0],) and r <= stored[0] or chosen == (stored[-1],) and r >= stored[-1]
                    or chosen == (r,))
    # The cross-test's rank, but for the one candidate the dynamic check moved to the front.
    static = cross_test_order(plan.transferred, plan.table).tolist()
    assert plan.order[0] in plan.verified and plan.order[1:].tolist() == [j for j in static if j != plan.order[0]]
    assert plan.verified.tolist() == static[: len(plan.verified)] and plan.candidates[0].dynamic_votes is not None
    votes = [c.votes for c in plan.candidates[1:]]
    assert votes == sorted(votes, reverse=True)
    assert set(plan.seconds) >= {"neighbours", "scale", "align", "cross_test", "verify", "total"}


def test_the_dynamic_check_ranks_first_the_first_candidate_that_holds_on_every_other_neighbour(db, scan, hand):
    from cgdb_mj.masses import dynamic_object

    paper = plan_from_scan(scan, db, hand, k=3, exclude="006_mustard_bottle", verify=0)
    assert paper.order.tolist() == cross_test_order(paper.transferred, paper.table).tolist() and len(paper.verified) == 0
    key = lambda c: (c.neighbour, c.scale, c.grasp)
    third = int(paper.order[2])
    calls = []

    def simulate(c, m):
        calls.append(m)
        return key(c) == key(paper.transferred[third]), 0.2

    p = plan_from_scan(scan, db, hand, k=3, exclude="006_mustard_bottle", verify=5, verify_simulate=simulate,
                       verify_scan=False)
    assert p.verified.tolist() == paper.order[:3].tolist()
    assert p.order.tolist() == [third] + [j for j in paper.order.tolist() if j != third]
    others = {m.name for m in p.models} - {p.candidates[0].neighbour}
    assert p.candidates[0].dynamic_votes == len(others) and p.candidates[1].dynamic_votes == 0
    assert p.candidates[3].dynamic_votes is None
    # Simulated on the other neighbours' models at the masses of the dynamic analysis.
    assert calls and all(m.payload.mass == pytest.approx(dynamic_object(db, m.name, m.scale).mass) for m in calls)
    # With the scan's hull as a gate (the default): the two that fail it are simulated on it only,
    # and ranked last.
    calls.clear()
    gated = plan_from_scan(scan, db, hand, k=3, exclude="006_mustard_bottle", verify=5, verify_simulate=simulate)
    dropped = paper.order[:2].tolist()
    assert gated.order.tolist() == [third] + [j for j in paper.order.tolist() if j not in dropped + [third]] + dropped
    assert gated.verified.tolist() == p.verified.tolist()
    assert gated.verify_table.models[0] == SCAN and gated.candidates[0].dynamic_votes == len(others) + 1
    assert [m.name for m in calls[:2]] == [SCAN, SCAN] and calls[2].name == SCAN and SCAN not in {m.name for m in calls[3:]}
    # The object's mass unknown, its neighbours' median stands for it.
    median = np.median([dynamic_object(db, m.name, m.scale).mass for m in gated.models])
    assert calls[0].payload.mass == pytest.approx(median)
    with pytest.raises(CgdbInputError, match="verify"):
        plan_from_scan(scan, db, hand, verify=-1)


def test_transfer_is_exact_up_to_the_back_off_along_the_approach(db, plan):
    for c in plan.transferred:
        model = next(m for m in plan.models if (m.name, m.scale) == (c.neighbour, c.scale))
        stored = db.grasps(c.neighbour, c.scale)
        expected = stored["T_object_palm"][c.grasp].copy()
        expected[:3, 3] -= c.backoff * expected[:3, 2]
        assert 0.0 <= c.backoff <= 0.05
        np.testing.assert_allclose(in_model_frame(c, model), expected, atol=1e-9)
        np.testing.assert_allclose(c.pregrasp_dofs, stored["pregrasp_dofs"][c.grasp])
        assert c.own_epsilon == pytest.approx(float(stored["epsilon"][c.grasp]))


def test_transfer_moves_each_stored_pregrasp_by_the_alignment_and_keeps_its_source(db):
    from scipy.spatial.transform import Rotation

    g = db.grasps("025_mug", 1.25)
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = Rotation.from_rotvec([0.3, -1.2, 0.5]).as_matrix(), [0.4, -0.2, 0.9]
    cands = transfer(T, g, "025_mug", 1.25)
    assert len(cands) == len(g["epsilon"]) > 0
    for i, c in enumerate(cands):
        np.testing.assert_allclose(c.T_sensor_palm, T @ g["T_object_palm"][i], atol=1e-12)
        assert (c.neighbour, c.scale, c.grasp, c.own_epsilon, c.backoff) == ("025_mug", 1.25, i, float(g["epsilon"][i]), 0.0)
        np.testing.assert_array_equal(c.pregrasp_dofs, g["pregrasp_dofs"][i])


def test_the_options_are_checked_once_and_kept_in_the_plan(db, scan, plan):
    assert plan.options == PlanOptions() and plan.to_dict()["options"]["verify"] == 5
    for bad, match in (({"k": 0}, "k=0"), ({"verify": -1}, "verify=-1"), ({"clearance": float("nan")}, "clearance"),
                       ({"verify_scan": "yes"}, "verify_scan"), ({"align_params": {}}, "align_params")):
        with pytest.raises(CgdbInputError, match=match):
            PlanOptions(**bad)
    # The stand-ins come after the k nearest, the excluded model never among them.
    nb = find_neighbours(scan, db, PlanOptions(k=3, reach=2), exclude="006_mustard_bottle")
    assert len(nb.names) == 5 and "006_mustard_bottle" not in nb.names
    assert find_neighbours(scan, db, PlanOptions(k=3, reach=0), exclude="006_mustard_bottle").names == nb.names[:3]
    # No check asked: the cross-test's order stands and nothing is simulated.
    order = np.arange(4)[::-1]
    got, verified, table, votes = dynamic_check(None, db, plan.transferred[:4], order, list(plan.models), None,
                                                PlanOptions(verify=0))
    assert got is order and len(verified) == 0 and table is None and votes == {}


def test_a_pregrasp_inside_or_touching_the_scan_is_backed_out_just_clear_of_it(db, hand):
    from cgdb_mj.grasping import static_scene
    from cgdb_mj.hands.barrett import joint_angles
    from cgdb_mj.objects import ObjectModel
    from cgdb_mj.plan import clear_of_scan
    from cgdb_mj.ranking import Candidate

    mesh = db.mesh("005_tomato_soup_can", 1.0)  # convex: the scan's hull is the can
    points = np.vstack([mesh.vertices, mesh.sample(4000, seed=0)])
    g = db.grasps("005_tomato_soup_can", 1.0)
    T, dofs = g["T_object_palm"][0], g["pregrasp_dofs"][0]  # approached to contact when planned
    pushed, away = T.copy(), T.copy()
    pushed[:3, 3] += 0.01 * T[:3, 2]  # 1 cm into the can
    away[:3, 3] -= 0.02 * T[:3, 2]
    cands = [Candidate(P, dofs, "can", 1.0, 0, 0.1) for P in (pushed, away)]
    moved, kept = clear_of_scan(hand, scan_hull(points), cands)
    assert kept is cands[1] and kept.backoff == 0.0
    assert 0.009 <= moved.backoff <= 0.014  # the centimetre in, the 1 mm gap, the bisection's millimetre
    np.testing.assert_allclose(moved.T_sensor_palm[:3, 3], pushed[:3, 3] - moved.backoff * T[:3, 2], atol=1e-12)
    hull = mesh.convex_hull
    sc = static_scene(hand, ObjectModel.from_parts(hull, ((np.asarray(hull.vertices), np.asarray(hull.faces, np.int32)),), "hull"))
    sc.set_joint_angles(joint_angles(dofs))
    sc.set_palm_pose(moved.T_sensor_palm)
    assert sc.link_distances().min() >= 0.001  # clear by the gap (beyond the 1 mm contact band: inf)
    sc.set_palm_position(moved.T_sensor_palm[:3, 3] + 0.0015 * T[:3, 2])
    assert sc.link_distances().min() < 0.001  # and no further back than the gap and the bisection need
    with pytest.raises(CgdbInputError, match="clearance"):
        plan_from_scan(simulated_scan(db.object_model("025_mug", 1.0), nearby_directions(2, 0.3, 0), seed=0,
                                      params=db.config.views), db, hand, clearance=-1.0)


@pytest.mark.parametrize("name", ["025_mug", "005_tomato_soup_can"])
def test_a_top_ranked_grasp_closes_on_the_true_object(db, hand, name):
    from cgdb_mj.grasping import static_grasp

    # (The noisy mustard-bottle scan above is a hard case: none of its top 8 closes, as 11% of
    # the default database's queries miss within 5 in docs/evaluate.md.)
    obj = db.object_model(name, 1.0)  # the scan's frame is the object's
    scan = simulated_scan(obj, nearby_directions(3, 0.4, 0), seed=0, params=db.config.views)
    plan = plan_from_scan(scan, db, hand, k=3, exclude=name)
    closed = [static_grasp(hand, obj, c.T_sensor_palm, c.pregrasp_dofs).form_closure for c in plan.candidates[:4]]
    assert any(closed)


def test_the_simulate_hook_gets_every_other_neighbours_aligned_model(db, scan):
    calls = []

    def simulate(candidate, model):
        calls.append((candidate.neighbour, model.name, model.scale, type(model.payload).__name__))
        return False, -1.0

    p = plan_from_scan(scan, db, k=2, exclude="006_mustard_bottle", simulate=simulate)
    assert calls and all(c[0] != c[1] and c[3] == "ObjectModel" for c in calls)
    assert len(calls) == int(p.table.tested.sum())
    assert all(c.votes == 0 for c in p.candidates)


def test_a_neighbour_that_does_not_fit_is_replaced_by_the_next_nearest_model(db, scan, hand):
    from cgdb_mj.align import AlignParams
    from cgdb_mj.neighbours import nearest_models

    match = nearest_models(db, scan, 6, exclude="006_mustard_bottle").names
    strict = AlignParams(min_fitness=0.33)  # between this scan's alignment fitnesses (0.28-0.36)
    paper = plan_from_scan(scan, db, hand, exclude="006_mustard_bottle", verify=0, align_params=strict, reach=0)
    assert paper.neighbours.names == match[:3]
    fitted = {m.name for m in paper.models}
    assert 0 < len(fitted) < 3
    p = plan_from_scan(scan, db, hand, exclude="006_mustard_bottle", verify=0, align_params=strict, reach=3)
    tried = p.neighbours.names
    assert tried == match[: len(tried)] and len(tried) > 3 and fitted < {m.name for m in p.models}
    # Models are tried in match order until 3 fit, or 3 more than k have been tried.
    fits = [any(a.ok for (n, _), a in p.alignments.items() if n == name) for name in tried]
    assert sum(fits) == 3 and fits[-1] or len(tried) == 6
    assert sum(fits[:-1]) < 3
    assert {c.neighbour for c in p.candidates} == {m.name for m in p.models}
    # Nothing fits: every model within reach is tried, and the plan is empty, not an error.
    none = plan_from_scan(scan, db, hand, exclude="006_mustard_bottle", verify=0, align_params=AlignParams(min_fitness=1.0),
                          reach=2)
    assert none.neighbours.names == match[:5] and not none.candidates and len(none.skipped) >= 5
    reason = no_candidate_reason(none)
    assert reason.startswith("no candidate: none of the 5 models tried") and all(n in reason for n in match[:5])


def test_a_simulation_pool_gives_the_plan_made_in_one_process(db, hand):
    """Two worker processes make the same cross-test table entry for entry, and the same dynamic
    check (the gate looking two candidates ahead; on this drill it tries 11 of its 15 and stops
    mid-batch), so the same order; a pool of another hand is refused, and a closed pool says so."""
    from cgdb_mj.hands import load
    from cgdb_mj.simulation_pool import SimulationPool

    drill = simulated_scan(db.object_model("035_power_drill", 1.0), nearby_directions(3, 0.4, 4), seed=4,
                           params=db.config.views)
    plan = plan_from_scan(drill, db, hand, k=3, exclude="035_power_drill")
    with SimulationPool(db, hand, workers=2) as pool:
        pooled = plan_from_scan(drill, db, hand, k=3, exclude="035_power_drill", pool=pool)
        assert pool.static([]) == []
        # The workers' models are the check's: the dynamic mass for a dynamic analysis.
        from cgdb_mj.masses import dynamic_object
        from cgdb_mj.ranking import Candidate, TestModel, dynamic_simulate

        from cgdb_mj.plan import _cache

        mug = TestModel("025_mug", 1.0, np.eye(4), _cache(db).dynamic_model("025_mug", 1.0))  # its published mass
        assert mug.payload.mass != db.object_model("025_mug", 1.0).mass
        g = db.grasps("025_mug", 1.0)
        pairs = [(Candidate(T, d, "x", 1.0, i, 0.0), mug) for i, (T, d) in enumerate(zip(g["T_object_palm"][:4], g["pregrasp_dofs"]))]
        here = dynamic_simulate(hand, mu=db.config.planner.mu)
        assert pool.dynamic(pairs) == [here(c, t) for c, t in pairs]
        # A store model's name with another payload would be simulated as the store's: refused.
        other = TestModel("025_mug", 1.0, np.eye(4), dynamic_object(db, "025_mug", 1.0))
        with pytest.raises(CgdbInputError, match="025_mug ×1 has a payload other than the store's own"):
            pool.dynamic([(pairs[0][0], other)])
        with pytest.raises(CgdbInputError, match="the simulation pool's store .* does not hold the plan's model"):
            plan_from_scan(drill, Database(DEFAULT_DATABASE), hand, k=3, exclude="035_power_drill", pool=pool)
    np.testing.assert_array_equal(pooled.order, plan.order)
    for a, b in ((pooled.table, plan.table), (pooled.verify_table, plan.verify_table)):
        np.testing.assert_array_equal(a.closed, b.closed)
        np.testing.assert_array_equal(a.tested, b.tested)
        np.testing.assert_array_equal(a.epsilon, b.epsilon)
        assert a.models == b.models and a.scales == b.scales
    np.testing.assert_array_equal(pooled.verified, plan.verified)
    assert 2 < len(plan.verified) < plan.options.screen and len(plan.verified) % 2  # stopped inside a batch of 2
    with pytest.raises(CgdbInputError, match="this SimulationPool is closed"):
        pool.static([(plan.transferred[0], plan.models[0])])
    with SimulationPool(db, load("panda"), workers=1) as other, \
            pytest.raises(CgdbInputError, match="the simulation pool simulates panda .*the plan barrett"):
        plan_from_scan(drill, db, hand, k=3, exclude="035_power_drill", pool=other)
    with pytest.raises(CgdbInputError, match="workers=0"):
        SimulationPool(db, hand, workers=0)


def test_a_pool_whose_workers_cannot_open_the_store_says_so_when_it_starts(tmp_path, hand):
    import shutil

    from cgdb_mj.simulation_pool import SimulationPool

    shutil.copytree(DEFAULT_DATABASE, tmp_path / "db.zarr")
    gone = Database(tmp_path / "db.zarr")
    shutil.rmtree(tmp_path / "db.zarr")
    with pytest.raises(CgdbInputError, match="SimulationPool: the workers could not start on .*db.zarr with barrett"):
        SimulationPool(gone, hand, workers=1)


def test_the_model_cache_bounds_each_kind_apart_so_light_entries_outlive_heavy_ones(db):
    """A plan touches about 30 entries: with one shared bound the compiled models pushed out the
    grasps and surfaces every few plans. Past its bound a kind drops its least recently used entry,
    and only its own."""
    from cgdb_mj.plan import _ModelCache

    cache = _ModelCache(db, sizes={"object": 2})
    names = db.names[:3]
    grasps = cache.grasps(names[0], 1.0, "barrett")
    first = cache.object_model(names[0], 1.0)
    assert cache.object_model(names[0], 1.0) is first
    cache.object_model(names[1], 1.0)
    cache.object_model(names[0], 1.0)  # used again: now the most recent
    cache.object_model(names[2], 1.0)  # past the bound: names[1] goes, not names[0]
    assert cache.object_model(names[0], 1.0) is first
    assert cache.grasps(names[0], 1.0, "barrett") is grasps
    assert list(cache._items["object"]) == [(names[2], 1.0), (names[0], 1.0)]


def test_bad_input_is_one_clear_error(db, scan, tmp_path):
    with pytest.raises(CgdbInputError, match="k=70"):
        plan_from_scan(scan, db, k=70)
    with pytest.raises(CgdbInputError, match="unknown|no such"):
        plan_from_scan(scan, db, exclude="no_such_model")
    with pytest.raises(CgdbInputError, match="screen=-1"):
        plan_from_scan(scan, db, screen=-1)
    with pytest.raises(CgdbInputError, match="reach=-1"):
        plan_from_scan(scan, db, reach=-1)
    # A flat wall: a constant depth image has no SIFT feature, so its Cap is empty.
    K = np.array([[300.0, 0, 159.5], [0, 300.0, 119.5], [0, 0, 1]])
    wall = normalize_sensor_views(np.full((1, 240, 320), 0.5, np.float32), K, np.eye(4)[None], params=db.config.views)
    with pytest.raises(CgdbInputError, match="empty"):
        plan_from_scan(wall, db)
    with pytest.raises(CgdbInputError, match="fewer than"):
        normalize_sensor_views(np.zeros((1, 240, 320), np.float32), K, np.eye(4)[None])
    # A store without grasps.
    copy = store_without_step(DEFAULT_DATABASE, tmp_path / "nograsps.zarr", "grasps")
    with pytest.raises(CgdbInputError, match="holds grasps for inspire, panda, not for the hand 'barrett': add them"):
        plan_from_scan(scan, Database(copy))


def test_cli_writes_plan_json_and_png(db, tmp_path):
    from cgdb_mj.views import DepthRenderer, look_at

    obj = db.object_model("025_mug", 1.0)
    from cgdb_mj.sensor import SENSOR

    poses = np.stack([look_at(obj.center_of_mass + 0.45 * np.asarray(d) / np.linalg.norm(d), obj.center_of_mass)
                      for d in ([1.0, 0.2, 0.5], [0.9, 0.5, 0.6])])
    with DepthRenderer(obj, params=SENSOR) as r:
        depths = [r.render(T) for T in poses]
    for i, d in enumerate(depths):
        np.save(tmp_path / f"d{i}.npy", d)
    np.save(tmp_path / "poses.npy", poses)
    fx, cx = SENSOR.K[0, 0], SENSOR.K[0, 2]
    out = tmp_path / "out"
    rc = main(["--depth", str(tmp_path / "d0.npy"), str(tmp_path / "d1.npy"), "--intrinsics", f"{fx},{fx},{cx},{SENSOR.K[1, 2]}",
               "--poses", str(tmp_path / "poses.npy"), "--out", str(out), "--exclude", "025_mug"])
    assert rc == 0
    plan = json.loads((out / "plan.json").read_text())
    assert plan["candidates"] and len(plan["neighbours"]) >= 3
    assert (out / "plan.png").stat().st_size > 10_000
    assert plan["dynamic_check"]["models"][0] == SCAN and len(plan["dynamic_check"]["held"]) == len(plan["verified"])
    assert main(["--depth", str(tmp_path / "d0.npy"), str(tmp_path / "d1.npy"), "--intrinsics", f"{fx},{fx},{cx},{SENSOR.K[1, 2]}",
                 "--poses", str(tmp_path / "poses.npy"), "--out", str(out), "--exclude", "025_mug", "--no-verify-scan",
                 "--html"]) == 0
    page = (out / "plan.html").read_text()
    assert "rank 1 of" in page and "(best)" in page and "scan points" in page
    assert SCAN not in json.loads((out / "plan.json").read_text())["dynamic_check"]["models"]
    assert main(["--depth", str(tmp_path / "missing.npy"), "--intrinsics", "1,1,1,1", "--poses", str(tmp_path / "poses.npy"),
                 "--out", str(out)]) == 2
    assert main(["--depth", str(tmp_path / "d0.npy"), "--intrinsics", "1,1,1,1", "--poses", str(tmp_path / "poses.npy"),
                 "--out", str(tmp_path / "poses.npy")]) == 2


def test_the_ranked_candidates_are_the_transferred_ones_as_cleared_in_rank_order(plan):
    """What a user executes is ``plan.candidates``: each the transferred candidate it ranks, with
    the pose as backed out of the scan (not as transferred) and how far it was moved."""
    assert any(c.backoff > 0 for c in plan.candidates)  # some were moved: the check below means something
    for c, i in zip(plan.candidates, plan.order, strict=True):
        t = plan.transferred[i]
        np.testing.assert_array_equal(c.T_sensor_palm, t.T_sensor_palm)
        np.testing.assert_array_equal(c.pregrasp_dofs, t.pregrasp_dofs)
        assert (c.neighbour, c.scale, c.grasp, c.own_epsilon, c.backoff) == (t.neighbour, t.scale, t.grasp, t.own_epsilon,
                                                                             t.backoff)
    assert [d["backoff"] for d in plan.to_dict()["candidates"]] == [c.backoff for c in plan.candidates]


def test_the_clearance_option_bounds_the_back_off(db, scan, hand, plan):
    assert max(c.backoff for c in plan.transferred) > 0.01  # the default 5 cm moves some further
    short = plan_from_scan(scan, db, hand, k=3, exclude="006_mustard_bottle", verify=0, clearance=0.005)
    backoffs = [c.backoff for c in short.transferred]
    assert max(backoffs) <= 0.005 and any(b > 0 for b in backoffs)
    none = plan_from_scan(scan, db, hand, k=3, exclude="006_mustard_bottle", verify=0, clearance=0.0)
    assert all(c.backoff == 0.0 for c in none.transferred)


def test_the_shipped_planner_tries_up_to_three_stand_ins(db, scan):
    # Module docstring, step 3: up to ``reach`` (3) more models tried for those that do not fit.
    nb = find_neighbours(scan, db, PlanOptions(), exclude="006_mustard_bottle")
    assert len(nb.names) == 3 + 3


def _check_without_gate(db, hand, cands, models):
    """`dynamic_check` of ``cands`` on ``models`` with no scan hull, every simulation held:
    (order, verified, table, votes) and the (candidate's neighbour, model) pairs simulated."""
    calls = []

    def simulate(c, m):
        calls.append((c.neighbour, m.name))
        return True, 0.1

    got = dynamic_check(hand, db, cands, np.arange(len(cands)), models, None, PlanOptions(verify=5, verify_scan=False),
                        verify_simulate=simulate)
    return got, calls


def test_the_dynamic_check_runs_with_two_neighbours_and_no_gate(db, hand, plan):
    """Two neighbours that fit give each candidate one other to be checked on: the check runs
    without the scan's hull too (``verify_scan=False``)."""
    names = sorted({m.name for m in plan.models})
    two = [next(m for m in plan.models if m.name == n) for n in names[:2]]
    cands = [c for c in plan.transferred if c.neighbour in names[:2]]
    (got, verified, table, votes), calls = _check_without_gate(db, hand, cands, two)
    other = next(n for n in names[:2] if n != cands[0].neighbour)
    assert verified.tolist() == [0] and votes == {0: 1.0} and calls == [(cands[0].neighbour, other)]
    assert got.tolist() == list(range(len(cands)))  # the first held on the other: it stays first


def test_one_neighbour_at_two_scales_has_no_other_to_check_on(db, hand, plan):
    """Two scales of one model are not two neighbours: without the scan's hull there is nothing to
    check a candidate on, so the check is skipped rather than run on nothing."""
    name = plan.models[0].name
    scales = [TestModel(name, s, plan.models[0].T_sensor_model, plan.models[0].payload) for s in (0.75, 1.25)]
    cands = [c for c in plan.transferred if c.neighbour == name]
    (got, verified, table, votes), calls = _check_without_gate(db, hand, cands, scales)
    assert got.tolist() == list(range(len(cands))) and verified.tolist() == [] and table is None
    assert votes == {} and calls == []


def test_the_model_cache_tells_hands_and_alignment_settings_apart(db):
    """One store planned with two hands, or aligned with other settings, must not get the other's
    cached grasps or surface."""
    from cgdb_mj.align import AlignParams
    from cgdb_mj.plan import _ModelCache

    cache = _ModelCache(db)
    barrett = cache.grasps("025_mug", 1.0, "barrett")
    panda = cache.grasps("025_mug", 1.0, "panda")
    np.testing.assert_array_equal(panda["pregrasp_dofs"], db.grasps("025_mug", 1.0, hand="panda")["pregrasp_dofs"])
    assert panda["pregrasp_dofs"].shape[1] != barrett["pregrasp_dofs"].shape[1]
    assert len(cache.surface("025_mug", AlignParams()).samples) == AlignParams().samples
    assert len(cache.surface("025_mug", AlignParams(samples=3000)).samples) == 3000


def test_a_simulation_pool_simulates_at_its_own_friction_and_a_plan_at_another_is_refused(db, hand, scan):
    from cgdb_mj.plan import _cache
    from cgdb_mj.ranking import Candidate, TestModel, static_simulate
    from cgdb_mj.simulation_pool import SimulationPool

    g = db.grasps("025_mug", 1.0)
    mug = TestModel("025_mug", 1.0, np.eye(4), _cache(db).object_model("025_mug", 1.0))
    pairs = [(Candidate(T, d, "x", 1.0, i, 0.0), mug) for i, (T, d) in enumerate(zip(g["T_object_palm"][:3], g["pregrasp_dofs"]))]
    at = {mu: [static_simulate(hand, mu=mu)(c, m) for c, m in pairs] for mu in (0.3, db.config.planner.mu)}
    assert at[0.3] != at[db.config.planner.mu]  # ε depends on μ
    with SimulationPool(db, hand, workers=1, mu=0.3) as pool:
        assert pool.mu == 0.3 and pool.static(pairs) == at[0.3]
        with pytest.raises(CgdbInputError, match="the simulation pool simulates barrett at μ 0.3, the plan barrett at μ 0.5"):
            plan_from_scan(scan, db, hand, k=3, exclude="006_mustard_bottle", pool=pool)
