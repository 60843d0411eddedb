"""The stochastic grasp planner: distinct, reproducible form-closure grasps, and objects the hand
cannot hold reported instead of failing."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from cgdb_mj import CgdbInputError, static_grasp
from cgdb_mj.grasping import static_scene
from cgdb_mj.hands.barrett import joint_angles
from cgdb_mj.planner import PlannerConfig, plan_grasps, pose_distances
from tests.conftest import make_object

# A small budget keeps the file fast; the box reaches 15 distinct grasps well within it.
CONFIG = PlannerConfig(max_candidates=300, seed=3)


@pytest.fixture(scope="module")
def planned(hand, box):
    return plan_grasps(hand, box, CONFIG)


def test_graspable_box_gets_at_least_five_grasps_best_first(planned):
    n = planned.n_grasps
    assert CONFIG.min_wanted <= n <= CONFIG.max_grasps
    assert planned.reason == ""
    assert planned.candidates <= CONFIG.max_candidates
    assert planned.T_object_palm.shape == (n, 4, 4) and planned.pregrasp_dofs.shape == (n, 4)
    assert planned.dofs.shape == (n, 4) and planned.n_contacts.shape == (n,)
    assert np.all(planned.epsilon > 0) and np.all(np.diff(planned.epsilon) <= 0)
    assert np.all(planned.volume > 0)
    assert not planned.epsilon.flags.writeable


def test_every_grasp_resimulated_from_its_pregrasp_gives_the_same_closure(hand, box, planned):
    for i in range(planned.n_grasps):
        r = static_grasp(hand, box, planned.T_object_palm[i], planned.pregrasp_dofs[i], mu=CONFIG.mu)
        assert r.form_closure
        assert r.epsilon == planned.epsilon[i]
        np.testing.assert_array_equal(r.dofs, planned.dofs[i])
        assert r.n_contacts == planned.n_contacts[i]
        assert r.volume == pytest.approx(planned.volume[i], rel=1e-9)


def test_no_two_grasps_closer_than_the_stated_distance(planned):
    d_pos, d_ang = planned.pose_distances()
    dup = (d_pos < CONFIG.min_position_distance) & (d_ang < CONFIG.min_angle_distance)
    np.fill_diagonal(dup, False)
    assert not dup.any()
    np.testing.assert_allclose(np.diag(d_ang), 0.0, atol=1e-6)


def test_grasps_spread_over_the_object_not_one_approach(planned):
    # Refinement alone would crowd the 15 places with variants of the best approach.
    z = planned.T_object_palm[:, :3, 2]
    apart = []
    for i in range(len(z)):
        if all(z[i] @ z[j] < np.cos(np.deg2rad(45)) for j in apart):
            apart.append(i)
    assert len(apart) >= 3


def test_pregrasps_are_open_postures_backed_off_from_touch(hand, box, planned):
    lo, hi = CONFIG.standoff_range
    assert np.all((planned.standoff >= lo) & (planned.standoff <= hi))
    fingers = planned.pregrasp_dofs[:, 1:]
    assert np.all(fingers == fingers[:, :1])  # EG2: the three fingers together
    assert np.all(fingers <= CONFIG.max_pregrasp_closure)
    # The fingers closed from the pre-grasp, and moved forward by its stand-off the hand touches.
    assert np.all(planned.dofs[:, 1:] > fingers)
    scene = static_scene(hand, box)
    for T, dofs, s in zip(planned.T_object_palm, planned.pregrasp_dofs, planned.standoff):
        touch = T.copy()
        touch[:3, 3] += s * T[:3, 2]
        scene.set_palm_pose(touch)
        scene.set_joint_angles(joint_angles(dofs))
        gap = scene.link_distances().min()
        assert -1e-4 <= gap < 1e-3


def test_same_seed_gives_identical_results_another_seed_others(hand, box, planned):
    again = plan_grasps(hand, box, CONFIG)
    for name in ("T_object_palm", "pregrasp_dofs", "dofs", "standoff", "epsilon", "volume", "n_contacts"):
        np.testing.assert_array_equal(getattr(again, name), getattr(planned, name))
    counts = ("candidates", "grasps_tried", "closures", "stopped_by", "reason")
    assert [getattr(again, k) for k in counts] == [getattr(planned, k) for k in counts]
    other = plan_grasps(hand, box, PlannerConfig(max_candidates=150, seed=4))
    n = min(other.n_grasps, planned.n_grasps)
    assert not np.array_equal(other.T_object_palm[:n], planned.T_object_palm[:n])


def test_a_tiny_sphere_gets_no_grasp_and_says_why(hand):
    sphere = make_object(trimesh.creation.icosphere(subdivisions=2, radius=0.0025), "sphere_5mm")
    r = plan_grasps(hand, sphere, CONFIG)
    assert r.n_grasps == 0 and r.stopped_by == "size" and "too small" in r.reason
    assert r.T_object_palm.shape == (0, 4, 4) and r.epsilon.shape == (0,)


def test_an_object_the_fingers_cannot_close_on_is_given_up(hand):
    # 1 cm across: past the size gate, but the Barrett fingers never pinch it into closure.
    bead = make_object(trimesh.creation.icosphere(subdivisions=2, radius=0.005), "sphere_10mm")
    r = plan_grasps(hand, bead, PlannerConfig(max_candidates=1000, give_up_after=150, seed=0))
    assert r.n_grasps < CONFIG.min_wanted and r.reason
    assert r.stopped_by == "no_closure" and r.candidates == 150


# A hand's search settings raise the planner's, never lower them: (setting, the hand's value, the
# config, how the search on a bead that never closes ends, after how many candidates).
@pytest.mark.parametrize("setting, value, config, stopped_by, candidates", [
    ("give_up_after", 300, PlannerConfig(max_candidates=1000, give_up_after=150, seed=0), "no_closure", 300),
    ("give_up_after", 100, PlannerConfig(max_candidates=1000, give_up_after=150, seed=0), "no_closure", 150),
    ("max_candidates", 240, PlannerConfig(max_candidates=120, give_up_after=1000, seed=0), "max_candidates", 240),
    ("max_candidates", 50, PlannerConfig(max_candidates=120, give_up_after=1000, seed=0), "max_candidates", 120),
])
def test_a_hand_may_search_longer_than_the_planner_not_shorter(setting, value, config, stopped_by, candidates):
    from cgdb_mj import hands

    hand = hands.load("barrett")
    setattr(hand, setting, value)
    bead = make_object(trimesh.creation.icosphere(subdivisions=2, radius=0.005), "sphere_10mm")
    r = plan_grasps(hand, bead, config)
    assert r.stopped_by == stopped_by and r.candidates == candidates


def test_a_one_metre_box_is_too_large(hand):
    big = make_object(trimesh.creation.box((1.0, 1.0, 1.0)), "box_1m")
    r = plan_grasps(hand, big, CONFIG)
    assert r.n_grasps == 0 and r.stopped_by == "size" and "too large" in r.reason


def test_the_time_budget_stops_the_search(hand, box):
    r = plan_grasps(hand, box, PlannerConfig(max_seconds=1e-9))
    assert r.stopped_by == "max_seconds" and r.candidates == 0 and r.n_grasps == 0 and r.reason


def test_pose_distances_are_measured_at_touch():
    T = np.repeat(np.eye(4)[None], 2, axis=0)
    T[1, 2, 3] = -0.02  # 2 cm further back along the approach (+z) ...
    d_pos, d_ang = pose_distances(T, np.array([0.0, 0.02]))  # ... by a 2 cm stand-off: same touch
    np.testing.assert_allclose(d_pos, 0.0, atol=1e-12)
    np.testing.assert_allclose(d_ang, 0.0, atol=1e-6)


@pytest.mark.parametrize("bad", [
    dict(max_candidates=0), dict(min_wanted=20), dict(standoff_range=(0.02, 0.01)),
    dict(max_pregrasp_closure=3.0), dict(explore_share=1.5), dict(max_seconds=0.0), dict(mu=0.0),
])
def test_bad_config_is_refused(bad):
    with pytest.raises(CgdbInputError):
        PlannerConfig(**bad)


def test_a_keep_check_takes_only_grasps_it_passes_from_the_same_search(hand, box, planned):
    """The build's held check: the search is the same (same candidates and closures), the kept
    grasps all pass, a refused grasp is passed over in favour of the next in the selection's
    order, and no more than ``max_checks`` grasps are asked about."""
    asked = []

    def keep(r) -> bool:  # refuse grasps approaching with +x in their approach: about half
        asked.append(r)
        return bool(r.T_object_palm[0, 2] <= 0.0)

    kept = plan_grasps(hand, box, CONFIG, keep=keep, max_checks=40)
    assert (kept.candidates, kept.closures) == (planned.candidates, planned.closures)
    assert np.all(kept.T_object_palm[:, 0, 2] <= 0.0)
    assert kept.refused == sum(not keep_ for keep_ in (r.T_object_palm[0, 2] <= 0.0 for r in asked)) > 0
    assert len(asked) <= 40 and kept.n_grasps + kept.refused == len(asked)
    # Refusals do not block the grasps near them: with the unfiltered selection's passing
    # grasps available, at least those are kept.
    passing = planned.T_object_palm[:, 0, 2] <= 0.0
    assert kept.n_grasps >= passing.sum() and np.all(np.diff(kept.epsilon) <= 0)
    everything = plan_grasps(hand, box, CONFIG, keep=lambda r: True)
    np.testing.assert_array_equal(everything.T_object_palm, planned.T_object_palm)
    assert everything.refused == 0


def test_a_keep_check_that_refuses_all_is_bounded_and_said(hand, box):
    calls = []
    none = plan_grasps(hand, box, CONFIG, keep=lambda r: calls.append(r) and False, max_checks=7)
    assert none.n_grasps == 0 and none.refused == 7 == len(calls)
    assert "7 refused by the check" in none.reason


def test_a_store_records_only_the_search_settings_a_hand_raised():
    from cgdb_mj import hands
    from cgdb_mj.planner import raised_search

    h = hands.load("barrett")
    assert raised_search(h, PlannerConfig()) == {}
    h.give_up_after, h.max_candidates, h.held_checks, h.grasps_must_hold = 1000, 500, 120, True
    assert raised_search(h, PlannerConfig()) == {"give_up_after": 1000, "held_checks": 120}  # 500 < 1000
    assert raised_search(h, PlannerConfig(max_candidates=400)) == {"give_up_after": 1000, "max_candidates": 500,
                                                                   "held_checks": 120}
    h.grasps_must_hold = False
    assert raised_search(h, PlannerConfig()) == {"give_up_after": 1000}


@pytest.mark.parametrize("hand_checks, checks", [(11, 11), (3, 7)])
def test_a_hand_may_ask_for_more_held_checks_not_fewer(box, hand_checks, checks):
    from cgdb_mj import hands

    thorough = hands.load("barrett")
    thorough.held_checks = hand_checks
    none = plan_grasps(thorough, box, CONFIG, keep=lambda r: False, max_checks=7)
    assert none.n_grasps == 0 and none.refused == checks


def test_the_selection_keeps_the_best_of_each_neighbourhood_first_and_drops_only_true_duplicates(hand, box, planned):
    """The module docstring's rule on five closures of known ε (one real closing at frictions
    that order its ε): a duplicate is near in position AND orientation, a neighbour's second
    grasp comes after every neighbourhood's first, and the kept are reported best ε first. The
    archive starts with room for one and grows."""
    from dataclasses import replace

    from cgdb_mj.planner import _Archive, _Candidate, _rotation

    r0 = static_grasp(hand, box, planned.T_object_palm[0], planned.pregrasp_dofs[0], mu=CONFIG.mu)

    def closure(x: float, yaw_deg: float, mu: float):
        T = np.eye(4)
        T[:3, :3], T[0, 3] = _rotation(np.array([0.0, 0.0, np.deg2rad(yaw_deg)])), x
        return _Candidate(T[:3, :3], T[:3, 3], 0.0, ()), replace(r0, T_object_palm=T, mu=mu)

    grasps = [closure(0.0, 0.0, 1.0),    # 0: the best
              closure(0.05, 0.0, 0.8),   # 1: its orientation, 5 cm away: neither duplicate nor neighbour
              closure(0.0, 90.0, 0.6),   # 2: its place, 90 deg turned: neither
              closure(0.005, 0.0, 0.9),  # 3: 5 mm and 0 deg from 0: a duplicate, never kept
              closure(0.02, 20.0, 0.7)]  # 4: 2 cm and 20 deg from 0: its neighbour, not a duplicate
    eps = [r.epsilon for _, r in grasps]
    assert eps[0] > eps[3] > eps[1] > eps[4] > eps[2] > 0
    archive = _Archive(1)
    for cand, r in grasps:
        archive.add(cand, r, CONFIG)
    assert archive.n == 5
    assert archive.select(3) == [0, 1, 2]  # one per neighbourhood first: 4 waits behind 2
    assert archive.select(4) == [0, 1, 4, 2] == archive.select(5)  # then 4, reported in ε order; 3 never


def test_a_check_that_refuses_every_grasp_is_asked_about_every_closure_best_first(hand, box, planned):
    """Refused grasps neither block their duplicates nor crowd their neighbourhood, so with checks
    enough every closure of the search is asked about, in ε order: the best closure found is the
    best grasp kept."""
    asked = []
    none = plan_grasps(hand, box, CONFIG, keep=lambda r: asked.append(r.epsilon) and False, max_checks=10**6)
    assert none.closures == planned.closures == len(asked) == none.refused and none.n_grasps == 0
    assert np.all(np.diff(asked) <= 0) and asked[0] == planned.epsilon[0]


def test_exactly_min_wanted_grasps_is_enough_and_none_shares_a_neighbourhood(hand, box):
    config = PlannerConfig(max_candidates=300, max_grasps=5, min_wanted=5, seed=3)
    r = plan_grasps(hand, box, config)
    assert r.n_grasps == 5 and r.reason == ""
    d_pos, d_ang = r.pose_distances()
    near = (d_pos < config.neighbour_distance) & (d_ang < config.neighbour_angle)
    np.fill_diagonal(near, False)
    assert not near.any()  # the box has more than 5 neighbourhoods: one grasp in each


def test_a_plateau_ends_the_search_only_with_every_place_filled_and_plateau_candidates_without_gain(hand, box):
    from dataclasses import replace

    config = PlannerConfig(max_candidates=1000, plateau=100, seed=3)
    r = plan_grasps(hand, box, config)
    lo, hi = config.standoff_range
    assert np.all((r.standoff >= lo) & (r.standoff <= hi))  # refined grasps too
    assert r.stopped_by == "plateau" and r.n_grasps == config.max_grasps
    # The 15th grasp came with the 15th candidate at the earliest, and 100 more followed it that
    # raised the kept grasps' total ε by at most 2%: the same search cut before them had all 15.
    assert r.candidates >= config.max_grasps + config.plateau
    cut = plan_grasps(hand, box, replace(config, max_candidates=r.candidates - config.plateau))
    assert cut.stopped_by == "max_candidates" and cut.n_grasps == config.max_grasps
    assert cut.epsilon.sum() <= r.epsilon.sum() <= (1.0 + config.plateau_gain) * cut.epsilon.sum()


def test_the_configured_friction_scores_the_grasps(hand, box):
    config = PlannerConfig(max_candidates=150, seed=3, mu=0.3)
    r = plan_grasps(hand, box, config)
    assert r.n_grasps > 0
    for T, dofs, eps in zip(r.T_object_palm, r.pregrasp_dofs, r.epsilon):
        assert static_grasp(hand, box, T, dofs, mu=0.3).epsilon == eps != static_grasp(hand, box, T, dofs, mu=0.5).epsilon


def test_an_object_with_one_part_the_hand_spans_is_searched(hand):
    """Too large means every convex part too wide in its narrowest direction: a 40 x 40 x 2 cm
    plate (its 2 cm edge), and a 40 cm block with a 2 cm rod on it (the rod), are searched."""
    from cgdb_mj import ObjectModel

    plate = make_object(trimesh.creation.box((0.4, 0.4, 0.02)), "plate")
    block, rod = trimesh.creation.box((0.4, 0.4, 0.4)), trimesh.creation.box((0.02, 0.02, 0.2))
    rod.apply_translation([0.0, 0.0, 0.3])
    both = trimesh.util.concatenate([block, rod])
    handled = ObjectModel.from_parts(both, tuple((np.asarray(m.vertices), np.asarray(m.faces, np.int32)) for m in (block, rod)),
                                     "block_with_rod")
    for obj in (plate, handled):
        r = plan_grasps(hand, obj, PlannerConfig(max_seconds=1e-9))  # past the size gate, then out of time
        assert r.stopped_by == "max_seconds" and "too large" not in r.reason


def test_refinement_keeps_the_stand_off_in_its_range(hand, box):
    from dataclasses import replace

    from cgdb_mj.planner import _Search

    search, rng = _Search(hand, box, CONFIG), np.random.default_rng(0)
    lo, hi = CONFIG.standoff_range
    for edge in (lo, hi):
        parent = replace(search.random_candidate(rng), standoff=edge)
        standoffs = np.array([search.perturb(parent, rng).standoff for _ in range(100)])
        assert np.all((standoffs >= lo) & (standoffs <= hi)) and np.any(standoffs == edge)
