"""Ranking transferred pre-grasps by cross-testing them on the other neighbours (paper §III-B).

Plain data in, plain data out: a `Candidate` is a pre-grasp in the sensor frame with where it came
from; a `TestModel` is a neighbour's model at one scale with its pose in the sensor frame and
whatever the simulator needs (``payload``, e.g. an `ObjectModel`). Importing this module loads
neither MuJoCo nor a renderer, so other projects can rank with their own simulator or a robot's log.

The paper's rank: the number of other neighbours on which a candidate closes (form closure, ε > 0),
then the mean ε of its form-closure results, its own stored ε included. **How two scales of a
neighbour count**: a neighbour is one shape, so it is one vote. A candidate closing on both of a
neighbour's bracketing scales scores 1 for it, on one of two 0.5: the sensed object's size lies
between them, so closing on both is the evidence that the grasp survives the size uncertainty.
Counting each scaled model as its own neighbour would let a neighbour found at two scales outvote
one found at a single scale for the same evidence of shape. A candidate is never tested on its own
neighbour (at either scale): that is not another shape.

**Candidates moved out of the scan** (`plan.clear_of_scan`, not in the paper, which had no such
step): a transferred pre-grasp that put the hand inside what the sensor saw came from a
neighbour whose shape differs from the object's just there, and backing it out leaves its fingers
further from the object. Among candidates of equal votes, those not moved rank first, then mean
ε decides. From the records of the grasping experiment alone (`benchmarks/ranking_study.py`):
static top-1 / top-2 0.674 / 0.795 → 0.688 / 0.821 on the default database, 0.512 / 0.667 →
0.517 / 0.696 on 40 PSB models (top-4 there 0.879 → 0.854; docs/evaluate.md). Without clearing
(``clearance=0``) no candidate is moved and the order is the paper's.

**Verifying the first candidates dynamically** (`verify_order`, not in the paper): the static
cross-test says a grasp closes on other shapes, not that it holds a free object of real mass.
The planner (``verify``, 5 by default) runs the dynamic analysis (`dynamic_simulate`: squeeze
protocol, 6-direction disturbance test) of its best-ranked candidates on the other neighbours, in
rank order, and moves the first that holds on all of them to the front (if none does, the one
holding on most). On the grasping experiment (`benchmarks/compare_sweeps.py`, docs/evaluate.md)
squeeze top-1 goes 0.746 → 0.790 on the default database, 0.703 → 0.742 on its noisy scans and
0.704 → 0.767 on 40 PSB models, static top-1 0.688 → 0.669, 0.671 → 0.638 and 0.517 → 0.442;
about 6 dynamic simulations per query. Its ``gate`` (the planner's ``verify_scan``, default): each
candidate is first simulated on the scan's own convex hull (`plan.scan_hull`), the part of the
object the sensor saw, which no neighbour stands for; one that does not hold it is not tried on
the neighbours, does not count towards ``m`` and ranks last; the gate tries up to ``screen``
candidates (the planner's 15). On the default database squeeze top-1 goes 0.790 → 0.855 with the
gate on the first 5, → 0.877 screening 15 (static top-1 0.669 → 0.684 → 0.700; docs/evaluate.md),
for 9.3 dynamic simulations per query.

Baselines the evaluation compares against: `own_epsilon_order` (the stored ε of the grasp on the
model it was planned on) and `random_order` (seeded).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np


@dataclass(frozen=True)
class Candidate:
    """A pre-grasp borrowed from a neighbour. ``T_sensor_palm`` (4, 4) palm pose in the sensor frame
    (GraspIt!'s hand frame, approach +z), ``pregrasp_dofs`` (n_dofs,) the hand's DOFs; ``neighbour`` the source
    model's name, ``scale`` its stored scale, ``grasp`` the grasp's row among that model-scale's
    stored grasps, ``own_epsilon`` its stored ε on that model; ``backoff`` (m) how far the palm was
    moved back along its approach from the transferred pose to clear the scan (`plan.clear_of_scan`)."""

    T_sensor_palm: np.ndarray = field(repr=False)
    pregrasp_dofs: np.ndarray = field(repr=False)
    neighbour: str
    scale: float
    grasp: int
    own_epsilon: float
    backoff: float = 0.0


@dataclass(frozen=True)
class TestModel:
    """A neighbour's model at one scale: its ``name``, ``scale``, pose ``T_sensor_model`` (4, 4) in
    the sensor frame, and ``payload``, what ``simulate`` needs to grasp it (an ObjectModel for
    `static_simulate`)."""

    __test__ = False  # not a pytest test class, whatever its name

    name: str
    scale: float
    T_sensor_model: np.ndarray = field(repr=False)
    payload: Any = field(default=None, repr=False)


@dataclass(frozen=True)
class CrossTest:
    """The cross-test table: ``closed`` (C, M) bool and ``epsilon`` (C, M) float (ε of a closed
    grasp, NaN where not tested) of C candidates on M test models; ``tested`` (C, M) bool is False
    where a candidate met its own neighbour; ``models`` (M,) the models' names, ``scales`` their
    scales."""

    closed: np.ndarray
    epsilon: np.ndarray
    tested: np.ndarray
    models: tuple[str, ...]
    scales: tuple[float, ...]


Simulate = Callable[[Candidate, TestModel], "tuple[bool, float]"]
SimulateMany = Callable[["list[tuple[Candidate, TestModel]]"], "list[tuple[bool, float]]"]


def in_model_frame(candidate: Candidate, model: TestModel) -> np.ndarray:
    """The candidate's palm pose (4, 4) in the test model's own frame."""
    T = np.asarray(model.T_sensor_model, dtype=float)
    R, t = T[:3, :3], T[:3, 3]
    inv = np.eye(4)
    inv[:3, :3], inv[:3, 3] = R.T, -R.T @ t
    return inv @ np.asarray(candidate.T_sensor_palm, dtype=float)


def static_simulate(hand=None, **static_grasp_kwargs) -> Simulate:
    """A ``simulate`` hook that closes ``hand`` (`cgdb_mj.hands`; the Barrett when None)
    statically (`grasping.static_grasp`) from the candidate's pre-grasp on the model's ``payload``
    (an ObjectModel): (ε > 0, ε). MuJoCo is imported when the hook is made, not with this module."""
    from cgdb_mj.grasping import static_grasp
    from cgdb_mj.hands import load

    h = hand if hand is not None else load()

    def simulate(candidate: Candidate, model: TestModel) -> tuple[bool, float]:
        r = static_grasp(h, model.payload, in_model_frame(candidate, model), candidate.pregrasp_dofs, **static_grasp_kwargs)
        return r.form_closure, r.epsilon

    return simulate


def cross_test(candidates: Sequence[Candidate], models: Sequence[TestModel], simulate: Simulate | None = None,
               simulate_many: SimulateMany | None = None) -> CrossTest:
    """Run every candidate on every test model of another neighbour through
    ``simulate(candidate, model) -> (closed, epsilon)`` (`static_simulate` by default), called once
    per (candidate, model) pair with ``model.name != candidate.neighbour``, candidates in order,
    models in order within each; or all those pairs, in that order, through one call of
    ``simulate_many(pairs) -> [(closed, epsilon), ...]`` (e.g. `simulation_pool.SimulationPool`)."""
    C, M = len(candidates), len(models)
    closed = np.zeros((C, M), dtype=bool)
    eps = np.full((C, M), np.nan)
    tested = np.zeros((C, M), dtype=bool)
    cells = [(i, j) for i, c in enumerate(candidates) for j, m in enumerate(models) if m.name != c.neighbour]
    if simulate_many is not None:
        results = simulate_many([(candidates[i], models[j]) for i, j in cells]) if cells else []
        if len(results) != len(cells):
            raise ValueError(f"simulate_many gave {len(results)} results for {len(cells)} pairs")
    else:
        sim = simulate if simulate is not None else static_simulate()
        results = (sim(candidates[i], models[j]) for i, j in cells)
    for (i, j), (ok, e) in zip(cells, results):
        tested[i, j] = True
        closed[i, j] = bool(ok)
        eps[i, j] = float(e)
    return CrossTest(closed, eps, tested, tuple(m.name for m in models), tuple(float(m.scale) for m in models))


def cross_test_scores(candidates: Sequence[Candidate], table: CrossTest) -> tuple[np.ndarray, np.ndarray]:
    """Per candidate: the number of other neighbours it closed on (C,) float (each neighbour one
    vote, shared between its tested scales) and the mean ε (C,) of its form-closure results with its
    own stored ε (counted when it is > 0)."""
    names = sorted(set(table.models))
    model_names = np.array(table.models, dtype=object)
    votes = np.zeros(len(candidates))
    eps_sum = np.array([max(c.own_epsilon, 0.0) for c in candidates])
    eps_n = np.array([1.0 if c.own_epsilon > 0 else 0.0 for c in candidates])
    for name in names:
        cols = model_names == name
        tested = table.tested[:, cols]
        n = tested.sum(axis=1)
        hits = (table.closed[:, cols] & tested).sum(axis=1)
        votes += np.where(n > 0, hits / np.maximum(n, 1), 0.0)
    good = table.closed & table.tested
    eps_sum += np.where(good, table.epsilon, 0.0).sum(axis=1)
    eps_n += good.sum(axis=1)
    mean_eps = np.where(eps_n > 0, eps_sum / np.maximum(eps_n, 1), 0.0)
    return votes, mean_eps


def cross_test_order(candidates: Sequence[Candidate], table: CrossTest) -> np.ndarray:
    """Candidate indices best first: most neighbours closed on; among equal votes, the candidates
    that were not moved back out of the scan (``backoff`` 0) before those that were; then highest
    mean ε of the closures (own stored ε included), then the candidates' given order."""
    votes, mean_eps = cross_test_scores(candidates, table)
    moved = np.array([c.backoff > 0 for c in candidates], dtype=float)
    return np.lexsort((np.arange(len(candidates)), -mean_eps, moved, -votes))


def own_epsilon_order(candidates: Sequence[Candidate]) -> np.ndarray:
    """Candidate indices by their own stored ε, best first (ties in the given order): the baseline
    that trusts the source model's quality."""
    eps = np.array([c.own_epsilon for c in candidates], dtype=float)
    return np.lexsort((np.arange(len(candidates)), -eps))


def random_order(n: int, seed: int) -> np.ndarray:
    """A seeded random permutation of n candidates: the baseline of no ranking at all."""
    return np.random.default_rng(seed).permutation(int(n))


def dynamic_simulate(hand=None, **dynamic_grasp_kwargs) -> Simulate:
    """A ``simulate`` hook that runs the dynamic analysis of ``hand`` (the Barrett when None;
    `dynamics.dynamic_grasp`, the squeeze
    protocol and the disturbance test unless ``dynamic_grasp_kwargs`` say otherwise) from the
    candidate's pre-grasp on the model's ``payload`` (an ObjectModel with its dynamic mass,
    `masses.dynamic_object`): (held against all 6 disturbances, or held at all with
    ``disturb=False``; ε of the settled grasp). The disturbance test stops at the first direction
    that fails (`dynamics.UNTIL_FAILURE`, unless a ``config`` is given): the verdict is the same."""
    from cgdb_mj.dynamics import UNTIL_FAILURE, dynamic_grasp
    from cgdb_mj.hands import load

    h = hand if hand is not None else load()
    kwargs = {"protocol": "squeeze", "disturb": True, "config": UNTIL_FAILURE, **dynamic_grasp_kwargs}

    def simulate(candidate: Candidate, model: TestModel) -> tuple[bool, float]:
        r = dynamic_grasp(h, model.payload, in_model_frame(candidate, model), candidate.pregrasp_dofs, **kwargs)
        return (r.held_against_all if kwargs["disturb"] else r.held), r.epsilon

    return simulate


def _untested(n: int, models: Sequence[TestModel]) -> CrossTest:
    """An (n, M) table of nothing tested on ``models``."""
    M = len(models)
    return CrossTest(np.zeros((n, M), bool), np.full((n, M), np.nan), np.zeros((n, M), bool),
                     tuple(t.name for t in models), tuple(float(t.scale) for t in models))


def _joined(tables: Sequence[CrossTest], axis: int) -> CrossTest:
    """Tables stacked: rows (``axis`` 0, same models) or columns (1, same candidates)."""
    first = tables[0]
    models = first.models if axis == 0 else tuple(n for t in tables for n in t.models)
    scales = first.scales if axis == 0 else tuple(x for t in tables for x in t.scales)
    return CrossTest(*(np.concatenate([getattr(t, f) for t in tables], axis=axis) for f in ("closed", "epsilon", "tested")),
                     models, scales)


def _row(table: CrossTest, i: int) -> CrossTest:
    """Row ``i`` of ``table`` as a (1, M) table."""
    return CrossTest(table.closed[i:i + 1], table.epsilon[i:i + 1], table.tested[i:i + 1], table.models, table.scales)


def verify_order(candidates: Sequence[Candidate], order: np.ndarray, models: Sequence[TestModel], simulate: Simulate | None,
                 m: int, gate: TestModel | None = None, screen: int | None = None,
                 simulate_many: SimulateMany | None = None, lookahead: int = 1) -> tuple[np.ndarray, np.ndarray, CrossTest]:
    """``order`` (candidate indices, best first) with one candidate moved to the front by a second
    test on the other neighbours' ``models``: the candidates are tested through ``simulate`` in
    rank order (`cross_test`, one row each), at most ``m`` of them, until one succeeds on every
    other neighbour it was tested on; that one goes first, or, if none does, the one with the most
    votes (each neighbour one vote shared between its scales; ties: the better rank). The others
    keep their order.

    ``gate``: a model each candidate is tested on first (the scan's own hull, `plan.scan_hull`),
    one more vote. A candidate that fails on it is not tested on ``models`` (it cannot succeed on
    all) and does not count towards ``m``; the gate tests up to ``screen`` candidates (at least
    ``m``; None: ``m``) until ``m`` have passed it or one succeeds everywhere. The candidates that
    failed it go last (in rank order), behind every candidate not tested: failing the object's own
    seen shape is the surest evidence the check has, unless no candidate passes it (then the order
    stands). Returns the new order, the indices tested (in the order tested)
    and their table (rows aligned with them; the gate's column first).

    ``simulate_many`` (instead of ``simulate``) runs a batch of pairs at once (a pool of worker
    processes): a tested candidate's models in one batch, and the gate ``lookahead`` candidates
    at a time, ahead of need; what the tests decide is the same, the look-ahead's unused results
    are dropped."""
    if simulate is None and simulate_many is None:
        raise TypeError("verify_order needs simulate or simulate_many")
    order = np.asarray(order, dtype=int)
    m = max(int(m), 0)
    front = [gate] if gate is not None else []
    names = {t.name for t in front + list(models)}
    rows = [_untested(0, front + list(models))]  # the (0, M) table the tested rows are stacked on
    tried: list[int] = []
    failed: list[int] = []  # failed the gate
    passers: list[tuple[int, float]] = []  # (index, votes) of the others, in the order tested
    full = False
    reach = m if gate is None else max(m, int(screen or 0))
    window = order[:reach]
    gated: dict[int, CrossTest] = {}  # the gate's row of each candidate of the window, by position

    def gate_row(k: int) -> CrossTest:
        if k not in gated:
            batch = window[k:k + max(1, int(lookahead))]
            rows = cross_test([candidates[j] for j in batch], front, simulate, simulate_many)
            gated.update({k + i: _row(rows, i) for i in range(len(batch))})
        return gated[k]

    for k, j in enumerate(window):
        if len(passers) >= m:
            break
        c = candidates[j]
        row = gate_row(k)
        passed = bool(row.closed.all())
        row = _joined([row, cross_test([c], models, simulate, simulate_many) if passed else _untested(1, models)], axis=1)
        rows.append(row)
        tried.append(int(j))
        if not passed:
            failed.append(int(j))
            continue
        passers.append((int(j), float(cross_test_scores([c], row)[0][0])))
        # Sums of shares of one vote: 0.5 + 0.5 is exact, so "every neighbour" compares exactly.
        if passers[-1][1] >= len(names - {c.neighbour}):
            full = True
            break
    table = _joined(rows, axis=0)
    if not passers:
        # Nothing tried, or the gate dropped every candidate it tried: then the scan's hull, not
        # the candidates, is likely at fault (a thin or hollow shape seen from one side), so the
        # order stands.
        return order, np.array(tried, int), table
    best = passers[-1][0] if full else passers[int(np.argmax([v for _, v in passers]))][0]
    rest = order[~np.isin(order, failed + [best])]
    return np.concatenate([[best], rest, failed]).astype(int), np.array(tried, int), table
