"""Cross-test ranking on hand-made tables, the simulate hook's calls, and the baselines."""

from __future__ import annotations

import subprocess
import sys

from dataclasses import replace

import numpy as np
import pytest

from cgdb_mj.ranking import (
    Candidate,
    TestModel,
    cross_test,
    cross_test_order,
    cross_test_scores,
    in_model_frame,
    own_epsilon_order,
    random_order,
    verify_order,
)


def candidate(neighbour: str, own_eps: float, grasp: int = 0, x: float = 0.0) -> Candidate:
    T = np.eye(4)
    T[0, 3] = x
    return Candidate(T, np.zeros(4), neighbour, 1.0, grasp, own_eps)


def model(name: str, scale: float = 1.0) -> TestModel:
    return TestModel(name, scale, np.eye(4), payload=name)


def test_rank_is_neighbours_closed_then_mean_epsilon_with_own():
    cands = [candidate("a", 0.30, 0), candidate("a", 0.10, 1), candidate("b", 0.05, 0), candidate("c", 0.20, 0)]
    models = [model("a"), model("b"), model("c")]
    # closes[(grasp of neighbour, model)] -> epsilon; absent: no closure.
    outcome = {("a0", "b"): 0.1, ("a1", "b"): 0.2, ("a1", "c"): 0.2, ("b0", "a"): 0.3, ("b0", "c"): 0.3, ("c0", "a"): 0.9}

    def simulate(c, m):
        e = outcome.get((f"{c.neighbour}{c.grasp}", m.name))
        return (e is not None, -1.0 if e is None else e)

    table = cross_test(cands, models, simulate)
    votes, mean_eps = cross_test_scores(cands, table)
    np.testing.assert_array_equal(votes, [1, 2, 2, 1])
    np.testing.assert_allclose(mean_eps, [(0.3 + 0.1) / 2, (0.1 + 0.2 + 0.2) / 3, (0.05 + 0.3 + 0.3) / 3, (0.2 + 0.9) / 2])
    # Two closures each for a1 and b0; b0's mean ε is higher. Then c0 (mean 0.55) before a0 (0.2).
    assert cross_test_order(cands, table).tolist() == [2, 1, 3, 0]
    assert own_epsilon_order(cands).tolist() == [0, 3, 1, 2]
    # Moved out of the scan, b0 falls behind a1 of the same votes, never behind fewer votes.
    moved = [replace(c, backoff=0.004) if c.neighbour == "b" else c for c in cands]
    assert cross_test_order(moved, table).tolist() == [1, 2, 3, 0]


def test_ties_keep_the_given_order():
    # Equal votes, equal mean ε, none moved: the candidates' given order decides, in both rankings.
    cands = [candidate("a", 0.2, g) for g in range(3)] + [candidate("b", 0.2, 0)]
    table = cross_test(cands, [model("a"), model("b")], lambda c, m: (True, 0.2))
    votes, mean_eps = cross_test_scores(cands, table)
    np.testing.assert_array_equal(votes, [1, 1, 1, 1])
    np.testing.assert_allclose(mean_eps, 0.2)
    assert cross_test_order(cands, table).tolist() == [0, 1, 2, 3]
    assert own_epsilon_order(cands).tolist() == [0, 1, 2, 3]
    # A query brings dozens of candidates, and ties hold among them all (a sort that is not stable
    # shuffles them once there are more than 16).
    many = [candidate("a", e, g) for g, e in enumerate(np.repeat([0.1, 0.3, 0.2], 20))]
    assert own_epsilon_order(many).tolist() == [*range(20, 40), *range(40, 60), *range(20)]


def test_own_epsilon_without_closure_does_not_enter_the_mean():
    # A stored ε of NO_CLOSURE (-1) or exactly 0 is no form-closure result: the mean ε is that of
    # the closures on the other neighbours alone.
    cands = [candidate("a", -1.0, 0), candidate("a", 0.0, 1), candidate("a", 0.2, 2)]
    table = cross_test(cands, [model("a"), model("b")], lambda c, m: (True, 0.4))
    votes, mean_eps = cross_test_scores(cands, table)
    np.testing.assert_array_equal(votes, [1, 1, 1])
    np.testing.assert_allclose(mean_eps, [0.4, 0.4, 0.3])


def test_two_scales_of_a_neighbour_share_one_vote_and_own_neighbour_is_never_tested():
    cands = [candidate("a", 0.1), candidate("b", 0.1)]
    models = [model("a", 0.75), model("a", 1.0), model("b", 1.0)]
    calls = []

    def simulate(c, m):
        calls.append((c.neighbour, m.name, m.scale))
        return (m.scale == 1.0, 0.5 if m.scale == 1.0 else -1.0)

    table = cross_test(cands, models, simulate)
    # Called once per pair with another neighbour, candidates in order, models in order within each.
    assert calls == [("a", "b", 1.0), ("b", "a", 0.75), ("b", "a", 1.0)]
    assert table.tested.tolist() == [[False, False, True], [True, True, False]]
    votes, _ = cross_test_scores(cands, table)
    np.testing.assert_array_equal(votes, [1.0, 0.5])


def test_verify_order_moves_the_first_candidate_that_holds_on_every_other_neighbour_to_the_front():
    cands = [candidate("a", 0.1, 0), candidate("a", 0.1, 1), candidate("b", 0.1, 0), candidate("c", 0.1, 0)]
    models = [model("a", 0.75), model("a", 1.0), model("b"), model("c")]
    order = np.array([0, 2, 1, 3])

    def run(holds, m):
        calls = []

        def simulate(c, t):
            calls.append((f"{c.neighbour}{c.grasp}", t.name, t.scale))
            return (f"{c.neighbour}{c.grasp}", t.name, t.scale) in holds, 0.1

        return (*verify_order(cands, order, models, simulate, m), calls)

    # a0 holds nowhere; b0 on both scales of a and on c: every other neighbour, so the test stops there.
    new, tried, table, calls = run({("b0", "a", 0.75), ("b0", "a", 1.0), ("b0", "c", 1.0), ("a1", "b", 1.0)}, 5)
    assert tried.tolist() == [0, 2] and new.tolist() == [2, 0, 1, 3]
    assert calls == [("a0", "b", 1.0), ("a0", "c", 1.0), ("b0", "a", 0.75), ("b0", "a", 1.0), ("b0", "c", 1.0)]
    assert table.closed.shape == (2, 4) and table.closed[1].tolist() == [True, True, False, True]
    # None of the first 3 holds everywhere: the most votes goes first (a1's 1 over b0's half of a).
    new, tried, _, _ = run({("b0", "a", 0.75), ("a1", "b", 1.0)}, 3)
    assert tried.tolist() == [0, 2, 1] and new.tolist() == [1, 0, 2, 3]
    # Nothing holds: the order stands; m = 0 tests nothing.
    assert run(set(), 4)[0].tolist() == order.tolist()
    new, tried, table, calls = run({("a0", "b", 1.0)}, 0)
    assert new.tolist() == order.tolist() and len(tried) == 0 and table.closed.shape == (0, 4) and not calls


def gated_check():
    """Neighbours a and b and the scan's gate, and a ``simulate`` that records its calls and holds
    where (candidate, model) is in ``holds`` (a set each test fills)."""
    calls, holds = [], set()

    def simulate(c, t):
        calls.append((f"{c.neighbour}{c.grasp}", t.name))
        return (f"{c.neighbour}{c.grasp}", t.name) in holds, 0.1

    return [model("a"), model("b")], model("<scan>"), simulate, calls, holds


def test_verify_order_with_a_gate_tests_the_others_only_on_candidates_that_pass_it():
    cands = [candidate("a", 0.1, 0), candidate("b", 0.1, 0), candidate("a", 0.1, 1)]
    models, gate, simulate, calls, holds = gated_check()
    # a0 holds on b but not on the scan: never tried on b, and ranked last. b0 passes the gate,
    # fails on a. a1 holds on both.
    holds |= {("a0", "b"), ("b0", "<scan>"), ("a1", "<scan>"), ("a1", "b")}
    new, tried, table = verify_order(cands, np.array([0, 1, 2]), models, simulate, 5, gate)
    assert calls == [("a0", "<scan>"), ("b0", "<scan>"), ("b0", "a"), ("a1", "<scan>"), ("a1", "b")]
    assert tried.tolist() == [0, 1, 2] and new.tolist() == [2, 1, 0]
    assert table.models == ("<scan>", "a", "b") and table.tested[0].tolist() == [True, False, False]
    # None holds everywhere: the one passing the gate with the most votes goes first (b0, gate 1 + a 0).
    holds -= {("a1", "<scan>"), ("a1", "b")}
    assert verify_order(cands, np.array([0, 1, 2]), models, simulate, 5, gate)[0].tolist() == [1, 0, 2]


def test_verify_order_screens_past_the_first_m_on_the_gate_and_ranks_its_failures_last():
    cands = [candidate("a", 0.1, g) for g in range(4)] + [candidate("b", 0.1, 0)]
    models, gate, simulate, calls, holds = gated_check()
    order = np.arange(5)
    # Only a2 passes the gate, and fails on b: m = 1 candidate tried on the others, so it stops.
    holds.add(("a2", "<scan>"))
    new, tried, _ = verify_order(cands, order, models, simulate, 1, gate, screen=5)
    assert calls == [("a0", "<scan>"), ("a1", "<scan>"), ("a2", "<scan>"), ("a2", "b")]
    assert tried.tolist() == [0, 1, 2] and new.tolist() == [2, 3, 4, 0, 1]
    # The gate may test 2 and both fail it: then the hull is suspect, not the candidates, and the
    # order stands.
    calls.clear()
    new, tried, _ = verify_order(cands, order, models, simulate, 1, gate, screen=2)
    assert len(calls) == 2 and tried.tolist() == [0, 1] and new.tolist() == order.tolist()
    # screen below m: the gate tests m, as without screening.
    assert verify_order(cands, order, models, simulate, 3, gate, screen=1)[1].tolist() == [0, 1, 2]
    # Two pass the gate and fail on the other neighbour: the better ranked leads, the other
    # passer next, the gate's failures last.
    holds.clear()
    holds |= {("a1", "<scan>"), ("b0", "<scan>")}
    assert verify_order(cands, order, models, simulate, 5, gate, screen=9)[0].tolist() == [1, 4, 0, 2, 3]


def test_verify_order_in_batches_decides_as_one_at_a_time_and_its_look_ahead_only_adds_gate_tests():
    """A pool's ``simulate_many`` with the gate three candidates ahead: the same order, the same
    candidates tried and the same table, for every pattern of holds; the extra calls are only the
    gate's, on candidates the check did not reach."""
    cands = [candidate("a", 0.1, g) for g in range(4)] + [candidate("b", 0.1, g) for g in range(3)]
    order = np.array([6, 0, 5, 1, 4, 2, 3])
    rng = np.random.default_rng(3)
    for _ in range(40):
        models, gate, simulate, calls, holds = gated_check()
        names = [f"{c.neighbour}{c.grasp}" for c in cands]
        holds |= {(n, t) for n in names for t in ("<scan>", "a", "b") if rng.random() < 0.5}
        serial = verify_order(cands, order, models, simulate, 2, gate, screen=5)
        one_by_one = list(calls)
        calls.clear()
        batches = []

        def many(pairs):
            batches.append(len(pairs))
            return [simulate(c, t) for c, t in pairs]

        batched = verify_order(cands, order, models, None, 2, gate, screen=5, simulate_many=many, lookahead=3)
        for x, y in zip(serial[:2], batched[:2]):
            np.testing.assert_array_equal(x, y)
        for field in ("closed", "epsilon", "tested"):
            np.testing.assert_array_equal(getattr(serial[2], field), getattr(batched[2], field))
        extra = list(calls)
        for call in one_by_one:
            extra.remove(call)
        assert all(t == "<scan>" for _, t in extra)
        assert max(batches) <= 3


def test_a_batch_that_gives_fewer_results_than_pairs_is_an_error_not_a_short_table():
    cands = [candidate("a", 0.1, 0), candidate("b", 0.1, 0)]
    with pytest.raises(ValueError, match="simulate_many gave 1 results for 2 pairs"):
        cross_test(cands, [model("a"), model("b")], simulate_many=lambda pairs: [(True, 0.1)])


def test_in_model_frame_inverts_the_models_pose():
    rng = np.random.default_rng(1)
    q, _ = np.linalg.qr(rng.normal(size=(3, 3)))
    q *= np.sign(np.linalg.det(q))
    T_sm = np.eye(4)
    T_sm[:3, :3], T_sm[:3, 3] = q, rng.normal(size=3)
    T_mp = np.eye(4)
    T_mp[:3, 3] = [0.1, 0.2, 0.3]
    c = Candidate(T_sm @ T_mp, np.zeros(4), "a", 1.0, 0, 0.1)
    np.testing.assert_allclose(in_model_frame(c, TestModel("b", 1.0, T_sm)), T_mp, atol=1e-12)


def test_static_simulate_grasps_the_model_where_the_sensor_saw_it(hand):
    # The box stands turned and shifted in the sensor frame; a candidate whose palm is on its top
    # face (as seen by the sensor) closes on it as the same pre-grasp does in the box's own frame.
    import trimesh

    from cgdb_mj import static_grasp
    from cgdb_mj.ranking import static_simulate
    from tests.conftest import make_object, palm_above

    box = make_object(trimesh.creation.box((0.06, 0.06, 0.10)), "box")
    c, s = np.cos(0.7), np.sin(0.7)
    T_sm = np.eye(4)
    T_sm[:3, :3] = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]]) @ np.array([[1, 0, 0], [0, 0, -1], [0, 1, 0]])
    T_sm[:3, 3] = [0.3, -0.2, 0.6]
    T_mp = palm_above(0.051)
    cand = Candidate(T_sm @ T_mp, np.zeros(4), "a", 1.0, 0, 0.1)
    expect = static_grasp(hand, box, T_mp, np.zeros(4))
    assert expect.form_closure
    closed, eps = static_simulate(hand)(cand, TestModel("box", 1.0, T_sm, payload=box))
    assert closed and eps == pytest.approx(expect.epsilon, rel=1e-6)


def test_random_order_is_a_seeded_permutation():
    a, b = random_order(20, 3), random_order(20, 3)
    assert sorted(a.tolist()) == list(range(20)) and a.tolist() == b.tolist()
    assert random_order(20, 4).tolist() != a.tolist()


def test_importing_ranking_loads_no_mujoco():
    code = "import sys, cgdb_mj.ranking; sys.exit(1 if 'mujoco' in sys.modules else 0)"
    assert subprocess.run([sys.executable, "-c", code]).returncode == 0
