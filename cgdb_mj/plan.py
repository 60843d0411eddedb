"""The planner a user calls: a partial scan in, ranked Barrett pre-grasps in the sensor frame out.

`plan_from_scan` runs the paper's pipeline (§II-III) on a scan (`sensor.SensorViews`, any sensor:
metric depth + intrinsics + camera poses) against a store, each step a function of its own and
the settings in one `PlanOptions`:

1. `find_neighbours`: the sensed Cap and its k nearest models with their best views (`neighbours.nearest_models`;
   ``reach`` more in the match, as stand-ins for those that do not fit, step 3);
2. `fit_neighbours`, with step 3: each neighbour's size relative to the scan from the same silhouette measure on both
   (`align.estimate_scale`), and the two stored scales bracketing it (`align.bracketing_scales`);
3. each neighbour-scale aligned to the scan (`align.align`); one that fails is skipped with its
   reason, and a neighbour that fits at neither scale is replaced by the next-nearest model, up
   to ``reach`` (3) more tried (not in the paper, see docs/planning.md);
4. `transfer`: every stored pre-grasp of an aligned neighbour-scale moved into the sensor frame (
   ``T_sensor_palm = T_sensor_model @ T_object_palm``), at most 3 × 2 × 15 = 90 candidates; one
   whose hand lies inside the scan's convex hull backed out along its approach until clear
   (`clear_of_scan`, up to ``clearance``, 5 cm; not in the paper, see docs/planning.md);
5. `rank_by_cross_test`: each candidate cross-tested on the other neighbours' models (`ranking.cross_test`, static
   closure by default) and ranked (`ranking.cross_test_order`);
6. `dynamic_check`: the first ``verify`` (5) candidates simulated dynamically on the other neighbours' models, in
   rank order, the first that holds on all of them moved to the front (`ranking.verify_order`;
   not in the paper, see docs/evaluate.md; ``verify=0`` keeps the paper's rank), each tested
   first on the scan's own convex hull (`scan_hull`, ``verify_scan``): one that does not hold the
   part of the object the sensor saw is not tried on the neighbours, does not count towards the 5
   and ranks last; the hull tries up to ``screen`` (15) candidates.

The plan keeps every intermediate result (neighbours, scale estimates, alignments, the
cross-test table, timings) for notebooks. Models and their alignment surfaces are kept per store
in a small cache, so a second plan on the same store does not rebuild them.

    python -m cgdb_mj.plan --depth D0.npy [D1.npy ...] --intrinsics K.npy --poses P.npy [--db STORE] --out DIR

Depth images are ``.npy`` float metres or 16-bit ``.png`` millimetres and must be segmented: every
pixel that is not the object is 0. ``--intrinsics``: a (3, 3) ``.npy`` or ``fx,fy,cx,cy``;
``--poses``: a (k, 4, 4) ``.npy`` of camera poses (OpenCV camera frame: x right, y down, z
forward) in the sensor frame. Writes ``plan.json`` (ranked candidates, sensor frame, metres and
radians) and ``plan.png`` (the best grasps on the scan).
"""

from __future__ import annotations

import argparse
import functools
import json
import sys
import time
import weakref
from collections import OrderedDict
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path

import numpy as np

from cgdb_mj.align import AlignParams, Alignment, ModelSurface, align, bracketing_scales, estimate_scale
from cgdb_mj.database import Database
from cgdb_mj.errors import CgdbInputError
from cgdb_mj.neighbours import Neighbours, nearest_models
from cgdb_mj.objects import ObjectModel
from cgdb_mj.ranking import (Candidate, CrossTest, Simulate, TestModel, cross_test, cross_test_order, cross_test_scores,
                             verify_order)
from cgdb_mj.scene import TOUCH_DISTANCE
from cgdb_mj.sensor import SensorViews


@dataclass(frozen=True)
class PlannedGrasp:
    """A ranked candidate: ``T_sensor_palm`` (4, 4) pre-grasp palm pose in the sensor frame,
    ``pregrasp_dofs`` (4,) rad, its source (``neighbour``, ``scale``, ``grasp`` row, its stored
    ``own_epsilon``), and its cross-test score: ``votes`` (other neighbours closed on, each one
    vote shared between its scales) and ``mean_epsilon`` (of its closures, own ε included);
    ``backoff`` (m) how far it was moved back to clear the scan; ``dynamic_votes`` the other
    neighbours it held on against every disturbance in the dynamic check (each one vote shared
    between its scales), the scan's hull one more (``verify_scan``; None: not checked)."""

    T_sensor_palm: np.ndarray = field(repr=False)
    pregrasp_dofs: np.ndarray = field(repr=False)
    neighbour: str
    scale: float
    grasp: int
    own_epsilon: float
    votes: float
    mean_epsilon: float
    backoff: float = 0.0
    dynamic_votes: float | None = None

    def to_dict(self) -> dict:
        return {"T_sensor_palm": np.asarray(self.T_sensor_palm).tolist(), "pregrasp_dofs": np.asarray(self.pregrasp_dofs).tolist(),
                "neighbour": self.neighbour, "scale": self.scale, "grasp": self.grasp, "own_epsilon": self.own_epsilon,
                "votes": self.votes, "mean_epsilon": self.mean_epsilon, "backoff": self.backoff,
                "dynamic_votes": self.dynamic_votes}


@dataclass(frozen=True)
class Plan:
    """The result of `plan_from_scan`. ``candidates``: ranked, best first. ``transferred``: the
    same candidates in transfer order (neighbour, scale, grasp), which ``table`` (the cross-test),
    ``order`` (indices into ``transferred``, best first), ``verified`` (the candidates checked
    dynamically, in the order checked) and ``verify_table`` (their dynamic test, rows aligned with
    ``verified``) refer to. ``neighbours``: every model tried, nearest first (the k nearest and
    the stand-ins for those that did not fit; ``models`` holds those that did); ``relative_size``
    {neighbour: the scan's size over the neighbour's scale 1.0}; ``scales`` {neighbour: bracketing
    scales}; ``alignments`` {(neighbour, scale): Alignment}; ``models`` the aligned test models;
    ``skipped`` [(neighbour, scale, reason)]; ``seconds`` per stage; ``options`` the `PlanOptions`
    it ran with."""

    candidates: tuple[PlannedGrasp, ...]
    transferred: tuple[Candidate, ...]
    order: np.ndarray
    table: CrossTest
    neighbours: Neighbours
    relative_size: dict[str, float]
    scales: dict[str, tuple[float, ...]]
    alignments: dict[tuple[str, float], Alignment]
    models: tuple[TestModel, ...]
    skipped: tuple[tuple[str, float, str], ...]
    seconds: dict[str, float]
    verified: np.ndarray = field(default_factory=lambda: np.zeros(0, int))
    verify_table: CrossTest | None = None
    options: PlanOptions | None = None

    def to_dict(self) -> dict:
        """The plan as plain JSON values (sensor frame, metres, radians)."""
        return {
            "candidates": [c.to_dict() for c in self.candidates],
            "neighbours": [{"name": n, "distance": float(d), "best_view": int(v), "relative_size": self.relative_size.get(n),
                            "scales": list(self.scales.get(n, ()))}
                           for n, d, v in zip(self.neighbours.names, self.neighbours.distances, self.neighbours.views)],
            "omega_matched_sr": self.neighbours.omega, "omega_sensed_sr": self.neighbours.sensed_omega,
            "alignments": [{"neighbour": n, "scale": s, "T_sensor_model": a.T_sensor_model.tolist(), "fitness": a.fitness,
                            "inlier_rms_m": a.inlier_rms, "overlap": a.overlap, "view": a.view, "roll_rad": a.roll,
                            "silhouette_iou": a.silhouette_iou, "ok": a.ok, "reason": a.reason, "seconds": a.seconds}
                           for (n, s), a in self.alignments.items()],
            "skipped": [{"neighbour": n, "scale": s, "reason": r} for n, s, r in self.skipped],
            "cross_test": {"models": list(self.table.models), "scales": list(self.table.scales),
                           "closed": self.table.closed.astype(int).tolist()},
            "verified": [int(j) for j in self.verified],
            # The dynamic check's test models (the scan's hull first when it was used) and, per
            # verified candidate, whether it held on each (null: not simulated).
            "dynamic_check": None if self.verify_table is None else {
                "models": list(self.verify_table.models), "scales": list(self.verify_table.scales),
                "held": tested_rows(self.verify_table)},
            "seconds": self.seconds,
            "options": None if self.options is None else asdict(self.options),
        }


def tested_rows(table: CrossTest) -> list[list[bool | None]]:
    """``table``'s outcomes as JSON rows: closed (or held) per candidate and model, None where
    the candidate was not tested on that model."""
    return [[bool(c) if t else None for c, t in zip(cr, tr)] for cr, tr in zip(table.closed, table.tested)]


class _ModelCache:
    """A store's ObjectModels, stored grasps and alignment surfaces, kept between plans; past
    ``sizes[kind]`` entries of a kind the least recently used is dropped.

    The bounds are per kind because the kinds weigh differently: an object model keeps its
    compiled static scene and a dynamic model its dynamic scene (a few MB resident each), a
    model-scale's grasps are a few KB. One plan touches about 5 models at 2 scales each, 30
    entries: a shared bound of 96 held three plans' worth, so on the default database every plan
    loaded and compiled its neighbours again (0.5 s of its 1.9 s; benchmarks/bench_plan.py,
    warm against cold). A scene is about 3 MB resident, so the bounds hold a worker to about
    1.5 GB; on the default database they keep most of its neighbours' model-scales once seen."""

    SIZES = {"object": 256, "dynamic": 256, "grasps": 4096, "surface": 1024}

    def __init__(self, db: Database, sizes: dict[str, int] | None = None):
        unknown = set(sizes or {}) - set(self.SIZES)
        if unknown:
            raise CgdbInputError(f"_ModelCache: unknown kind {sorted(unknown)[0]!r} (the kinds are {', '.join(self.SIZES)})")
        self.db, self.sizes = db, {**self.SIZES, **(sizes or {})}
        self._items: dict[str, OrderedDict] = {kind: OrderedDict() for kind in self.sizes}

    def holds(self, payload, name: str, scale: float) -> bool:
        """Whether ``payload`` is this cache's object model or dynamic model of ``name`` at ``scale``."""
        return any(self._items[kind].get((name, scale)) is payload for kind in ("object", "dynamic"))

    def _get(self, kind: str, key, make):
        items = self._items[kind]
        if key in items:
            items.move_to_end(key)
            return items[key]
        value = items[key] = make()
        while len(items) > self.sizes[kind]:
            items.popitem(last=False)
        return value

    def object_model(self, name: str, scale: float):
        return self._get("object", (name, scale), lambda: self.db.object_model(name, scale))

    def dynamic_model(self, name: str, scale: float):
        """The model with the mass the dynamic analysis uses (`masses.dynamic_object`)."""
        from cgdb_mj.masses import dynamic_object

        return self._get("dynamic", (name, scale),
                         lambda: dynamic_object(self.db, name, scale, self.object_model(name, scale)))

    def grasps(self, name: str, scale: float, hand: str) -> dict:
        return self._get("grasps", (name, scale, hand), lambda: self.db.grasps(name, scale, hand=hand))

    def surface(self, name: str, params: AlignParams) -> ModelSurface:
        """The model's alignment surface at scale 1.0 (scaled copies share its views)."""
        return self._get("surface", (name, params.samples, params.seed, params.roll_step, params.silhouette),
                         lambda: ModelSurface.of(self.object_model(name, 1.0), self.db.root["views/directions"][:], params))


_CACHES: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()


def _cache(db: Database) -> _ModelCache:
    c = _CACHES.get(db)
    if c is None:
        c = _CACHES[db] = _ModelCache(db)
    return c


CLEARANCE = 0.05
VERIFY = 5
# How many candidates the scan's hull may screen for the check: a candidate that drops the hull
# costs one simulation (22-63 ms, benchmarks/bench_plan.py), so the hull looks past the first
# ``verify`` for ones worth trying on the neighbours.
SCREEN = 15
# A neighbour that fits the scan at none of its scales gives no candidate and no test model: the
# next-nearest model takes its place, up to this many more tried (on the default database, 76
# of 414 queries had fewer than 3 neighbours fit, 5 none at all).
REACH = 3
# A cleared hand keeps this far from the scan's hull: the static scene's contact band (its geoms'
# 1 mm margin), beyond which it reports no distance. Measured on the default database, a
# transferred pre-grasp inside the object is inside by 0.9 mm (median; 90th percentile 2.2 mm):
# clearing only what penetrates the hull left most of them inside, this gap clears 60% of them.
CLEAR_GAP = TOUCH_DISTANCE


SCAN = "<scan>"
"""The name of the scan's own test model in the dynamic check (`scan_hull`; no store model's name)."""


def scan_hull(points: np.ndarray) -> ObjectModel:
    """The convex hull of the sensed ``points`` (n, 3), sensor frame, as a one-part object (the
    default density; the dynamic check gives it its mass): the part of the object the planner knows, which lies inside the object."""
    import trimesh

    hull = trimesh.convex.convex_hull(np.asarray(points, float))
    return ObjectModel.from_parts(hull, ((np.asarray(hull.vertices), np.asarray(hull.faces, np.int32)),), SCAN)


def clear_of_scan(hand, scan: ObjectModel, candidates: list[Candidate], max_backoff: float = CLEARANCE,
                  step: float = 0.005, tolerance: float = 0.001) -> list[Candidate]:
    """``candidates`` with each pre-grasp whose hand (palm and fingers at its pre-grasp DOFs)
    penetrates ``scan``, the convex hull of the sensed points (`scan_hull`, sensor frame), or comes within
    ``CLEAR_GAP`` (1 mm) of it, moved back along its approach (palm −z) just far enough to keep
    that gap (in ``step`` m, then bisected to ``tolerance``), at most ``max_backoff`` m; one that
    cannot be cleared stays as it was (its ``backoff`` 0).

    Alignment error and shape differences between a neighbour and the object put a borrowed hand
    inside the object: closing from there fails (the pre-grasp is in collision) although the same
    grasp a few millimetres back would close. The hull of what the sensor saw is the part of the
    object the planner knows; it lies inside the object, so a cleared pre-grasp may still touch
    parts the sensor did not see.
    """
    from cgdb_mj.grasping import static_scene

    sc = static_scene(hand, scan)
    out = []
    for c in candidates:
        T = np.asarray(c.T_sensor_palm, float)
        sc.set_joint_angles(hand.joint_angles(c.pregrasp_dofs))
        sc.set_palm_pose(T)

        def inside(back: float) -> bool:
            sc.set_palm_position(T[:3, 3] - back * T[:3, 2])
            return bool(sc.link_distances().min() < CLEAR_GAP)

        if not inside(0.0):
            out.append(c)
            continue
        hi = next((b for b in np.arange(1, int(round(max_backoff / step)) + 1) * step if not inside(b)), None)
        if hi is None:
            out.append(c)
            continue
        lo = hi - step
        while hi - lo > tolerance:
            mid = (lo + hi) / 2
            lo, hi = (mid, hi) if inside(mid) else (lo, mid)
        moved = T.copy()
        moved[:3, 3] -= hi * T[:3, 2]
        out.append(replace(c, T_sensor_palm=moved, backoff=float(hi)))
    return out


@dataclass(frozen=True)
class PlanOptions:
    """The planner's settings, validated once and kept in every `Plan`.

    ``k`` neighbours, and up to ``reach`` more models tried in place of those that fit the scan
    at none of their bracketing scales (or have no grasps; 0: the ``k`` nearest only, as the
    paper). ``omega`` and ``prior`` go to `neighbours.nearest_models`; ``align_params`` to
    `align.align`. ``clearance`` (m): a transferred pre-grasp whose hand penetrates the scan is
    moved back along its approach by up to this much until clear (`clear_of_scan`; 0 keeps the
    pre-grasps as transferred). ``verify``: how many of the best-ranked candidates may be
    checked dynamically on the other neighbours, the first that holds on all of them ranked
    first (`dynamic_check`; 0: the paper's rank). ``verify_scan``: each checked candidate is
    first simulated on the scan's convex hull, a gate; up to ``screen`` candidates are tried
    on it. The paper's planner is ``PlanOptions(reach=0, clearance=0, verify=0)``."""

    k: int = 3
    reach: int = REACH
    clearance: float = CLEARANCE
    verify: int = VERIFY
    verify_scan: bool = True
    screen: int = SCREEN
    omega: float | None = None
    prior: float = 0.0
    align_params: AlignParams = AlignParams()

    def __post_init__(self) -> None:
        _check_count("k", self.k, "a positive number of neighbours", least=1)
        if not (isinstance(self.clearance, (int, float)) and np.isfinite(self.clearance) and self.clearance >= 0):
            raise CgdbInputError(f"clearance={self.clearance!r}: give a back-off in metres, >= 0")
        _check_count("verify", self.verify, "how many candidates to check dynamically, >= 0")
        _check_count("screen", self.screen, "how many candidates the scan's hull may test, >= 0")
        _check_count("reach", self.reach, "how many more models may stand in for neighbours that do not fit, >= 0")
        if not isinstance(self.verify_scan, bool):
            raise CgdbInputError(f"verify_scan={self.verify_scan!r}: give True or False")
        if not isinstance(self.align_params, AlignParams):
            raise CgdbInputError(f"align_params={self.align_params!r}: give an align.AlignParams")


@dataclass(frozen=True)
class Fitted:
    """What `fit_neighbours` gives: ``relative_size`` and ``scales`` per neighbour, every
    ``alignments`` tried, the aligned test ``models``, the ``skipped`` (neighbour, scale, reason),
    the transferred ``candidates``, how many of the matched models were ``tried``, and the
    ``seconds`` of its two stages ("scale", "align")."""

    relative_size: dict[str, float]
    scales: dict[str, tuple[float, ...]]
    alignments: dict[tuple[str, float], Alignment]
    models: list[TestModel]
    skipped: list[tuple[str, float, str]]
    candidates: list[Candidate]
    tried: int
    seconds: dict[str, float]


def plan_from_scan(
    sensor: SensorViews,
    db: Database,
    hand=None,
    options: PlanOptions | None = None,
    *,
    exclude: str | tuple[str, ...] = (),
    cap: np.ndarray | None = None,
    simulate: Simulate | None = None,
    verify_simulate: Simulate | None = None,
    pool=None,
    **settings,
) -> Plan:
    """Ranked pre-grasps for the object ``sensor`` saw, from the nearest models of ``db``: the
    module's six steps, each its own function.

    ``sensor``: the scan normalised to the store's view geometry
    (``sensor.normalize_sensor_views(..., params=db.config.views)``). ``hand``: the hand whose
    stored grasps are transferred and cross-tested (`cgdb_mj.hands`; the Barrett when None).
    ``options``: a `PlanOptions` (the shipped planner when None); ``settings`` override its
    fields (``plan_from_scan(sensor, db, k=3, verify=0)``). ``exclude``: model names left out of
    matching (leave-one-out experiments); ``cap``: a sensed Cap already known (e.g. a stored
    database Cap in the paper's experiment). ``simulate``: the cross-test hook
    (`ranking.static_simulate` of ``hand`` by default); ``verify_simulate``: the dynamic check's
    (`ranking.dynamic_simulate` of ``hand``). Both use the store's μ. ``pool``: a
    `simulation_pool.SimulationPool` of this store and hand that runs the cross-test's closings and
    the dynamic check's simulations in its worker processes (the same plan), instead of these
    hooks in this process.
    """
    options = PlanOptions(**settings) if options is None else replace(options, **settings)
    hand = _planning_hand(db, hand)
    t = time.perf_counter()
    nb = find_neighbours(sensor, db, options, exclude, cap)
    t_neighbours = time.perf_counter() - t
    fitted = fit_neighbours(sensor, db, hand, nb, options)
    hull = functools.cache(lambda: scan_hull(sensor.points))  # built once, if a step needs it (0.1 s)
    t = time.perf_counter()
    candidates = fitted.candidates
    if options.clearance > 0 and candidates:
        candidates = clear_of_scan(hand, hull(), candidates, options.clearance)
    t_clearance = time.perf_counter() - t
    t = time.perf_counter()
    table, order, votes, mean_eps = rank_by_cross_test(hand, candidates, fitted.models, simulate, db.config.planner.mu,
                                                        pool)
    t_cross = time.perf_counter() - t
    t = time.perf_counter()
    order, verified, verify_table, dyn_votes = dynamic_check(hand, db, candidates, order, fitted.models, hull, options,
                                                             verify_simulate, pool)
    seconds = {"neighbours": t_neighbours, **fitted.seconds, "clearance": t_clearance, "cross_test": t_cross,
               "verify": time.perf_counter() - t}
    seconds["total"] = sum(seconds.values())
    ranked = tuple(
        PlannedGrasp(candidates[i].T_sensor_palm, candidates[i].pregrasp_dofs, candidates[i].neighbour, candidates[i].scale,
                     candidates[i].grasp, candidates[i].own_epsilon, float(votes[i]), float(mean_eps[i]),
                     candidates[i].backoff, float(dyn_votes[i]) if i in dyn_votes else None)
        for i in order
    )
    return Plan(ranked, tuple(candidates), order, table, nb.nearest(fitted.tried), fitted.relative_size, fitted.scales,
                fitted.alignments, tuple(fitted.models), tuple(fitted.skipped), seconds, verified, verify_table, options)


def _planning_hand(db: Database, hand):
    """``hand`` (the Barrett when None), once the store is known to have what planning needs."""
    for step in ("views", "codebook"):
        if not db.has(step):
            raise CgdbInputError(f"{db.path} has no {step}: planning needs views, a codebook and grasps "
                                 f"(`python -m cgdb_mj.build --steps {step}`)")
    if hand is None:
        from cgdb_mj.hands import load as load_hand

        hand = load_hand()
    db.require_hand(hand.name)
    return hand


def find_neighbours(sensor: SensorViews, db: Database, options: PlanOptions, exclude: str | tuple[str, ...] = (),
                    cap: np.ndarray | None = None) -> Neighbours:
    """Step 1: the scan's ``k + reach`` nearest models (`neighbours.nearest_models`), ``exclude``
    left out, the stand-ins after the ``k``."""
    excluded = {exclude} if isinstance(exclude, str) else set(exclude)
    available = len(db) - len(excluded & set(db.names))
    if options.k > available:
        raise CgdbInputError(f"k={options.k} neighbours asked of a store of {len(db)} models with {len(excluded)} left out")
    return nearest_models(db, sensor, min(options.k + options.reach, available), omega=options.omega,
                          prior=options.prior, exclude=tuple(sorted(excluded)), cap=cap)


def fit_neighbours(sensor: SensorViews, db: Database, hand, nb: Neighbours, options: PlanOptions) -> Fitted:
    """Steps 2-4: each matched model in turn, until ``k`` fit: its size relative to the scan and
    the bracketing stored scales, each scale aligned to the scan, and the stored pre-grasps of
    each that fits transferred (`transfer`). A model that fits at neither scale, cannot be
    aligned or has no grasps is skipped with its reason, and the next-nearest stands in."""
    cache = _cache(db)
    seconds = {"scale": 0.0, "align": 0.0}
    relative, scales, alignments = {}, {}, {}
    models, skipped, candidates = [], [], []
    fitted, tried = set(), 0
    for name, view in zip(nb.names, nb.views):
        if len(fitted) == options.k:
            break
        tried += 1
        t = time.perf_counter()
        try:
            surface = cache.surface(name, options.align_params)
            relative[name] = estimate_scale(sensor, surface, int(view))
        except CgdbInputError as exc:
            # A degenerate store model (too few surface points to see) is skipped like one that
            # does not fit: the next-nearest may stand in, and the query goes on.
            skipped.append((name, 1.0, f"cannot be aligned: {exc}"))
            continue
        else:
            scales[name] = bracketing_scales(relative[name], db.scales)
        finally:
            seconds["scale"] += time.perf_counter() - t

        t = time.perf_counter()
        for s in scales[name]:
            a = alignments[(name, s)] = align(sensor, surface.scaled(s), int(view), params=options.align_params)
            if not a.ok:
                skipped.append((name, s, a.reason))
                continue
            g = cache.grasps(name, s, hand.name)
            if len(g["epsilon"]) == 0:
                skipped.append((name, s, f"no stored grasps ({g['reason'] or 'none planned'})"))
                continue
            models.append(TestModel(name, s, a.T_sensor_model, cache.object_model(name, s)))
            fitted.add(name)
            candidates += transfer(a.T_sensor_model, g, name, s)
        seconds["align"] += time.perf_counter() - t
    return Fitted(relative, scales, alignments, models, skipped, candidates, tried, seconds)


def transfer(T_sensor_model: np.ndarray, grasps: dict, name: str, scale: float) -> list[Candidate]:
    """Step 4: a model's stored pre-grasps (``Database.grasps``: object frame) in the sensor
    frame of its alignment, ``T_sensor_palm = T_sensor_model @ T_object_palm``, the DOFs as
    stored; each remembers its source (``name``, ``scale``, row) and stored ε."""
    return [Candidate(T_sensor_model @ T, np.asarray(dofs, float), name, scale, i, float(eps))
            for i, (T, dofs, eps) in enumerate(zip(grasps["T_object_palm"], grasps["pregrasp_dofs"], grasps["epsilon"]))]


def rank_by_cross_test(hand, candidates: list[Candidate], models: list[TestModel], simulate: Simulate | None,
                       mu: float, pool=None) -> tuple[CrossTest, np.ndarray, np.ndarray, np.ndarray]:
    """Step 5: every candidate closed on the other neighbours' aligned models (``simulate``;
    static closure of ``hand`` with friction ``mu`` when None; in the workers of ``pool``, a
    `simulation_pool.SimulationPool`, when given), and ranked: (the table, the order best first,
    votes, mean ε) (`ranking.cross_test_order`, `ranking.cross_test_scores`)."""
    if pool is not None:
        if simulate is not None:
            raise CgdbInputError("give a simulate hook or a simulation pool, not both")
        _check_pool(pool, hand, mu, models)
        table = cross_test(candidates, models, simulate_many=pool.static)
        return (table, cross_test_order(candidates, table), *cross_test_scores(candidates, table))
    if simulate is None:
        from cgdb_mj.ranking import static_simulate

        simulate = static_simulate(hand, mu=mu)
    table = cross_test(candidates, models, simulate)
    return (table, cross_test_order(candidates, table), *cross_test_scores(candidates, table))


def _check_pool(pool, hand, mu: float, models: list[TestModel]) -> None:
    if pool.hand.name != hand.name or pool.mu != mu:
        raise CgdbInputError(f"the simulation pool simulates {pool.hand.name} at μ {pool.mu}, the plan {hand.name} at μ {mu}")
    for m in models:
        if not pool.serves(m):
            raise CgdbInputError(f"the simulation pool's store {pool.db.path} does not hold the plan's model {m.name} ×{m.scale:g} "
                                 "as the plan has it: start the pool on the plan's store")


def dynamic_check(hand, db: Database, candidates: list[Candidate], order: np.ndarray, models: list[TestModel],
                  hull, options: PlanOptions, verify_simulate: Simulate | None = None, pool=None
                  ) -> tuple[np.ndarray, np.ndarray, CrossTest | None, dict[int, float]]:
    """Step 6: up to ``options.verify`` of the best-ranked candidates simulated dynamically on the
    other neighbours' models at their dynamic masses (`ranking.verify_order`), the first that
    holds on all of them moved to the front; with ``verify_scan``, each first on the scan's hull
    (``hull()``, at the median of the neighbours' masses, the object's own being unknown), a gate
    that up to ``screen`` candidates may try, those that drop it ranked last (unless all do:
    then the hull is suspect and the order stands). (order, the candidates checked in the order
    checked, their table, their dynamic votes by candidate); the order unchanged when
    ``verify`` is 0 or there is nothing to check on. With ``pool`` (and no ``verify_simulate``)
    the simulations run in its workers, the gate a batch of candidates ahead."""
    gated = options.verify_scan and bool(candidates)
    # One neighbour left (the others did not fit) has no other to test on, but the scan still is;
    # its scales are one neighbour, not several.
    if options.verify == 0 or not (len({m.name for m in models}) > 1 or gated):
        return order, np.zeros(0, int), None, {}
    many, lookahead = None, 1
    if verify_simulate is not None and pool is not None:
        raise CgdbInputError("give a verify_simulate hook or a simulation pool, not both")
    if pool is not None:
        many, lookahead = pool.dynamic, pool.workers
    elif verify_simulate is None:
        from cgdb_mj.ranking import dynamic_simulate

        verify_simulate = dynamic_simulate(hand, mu=db.config.planner.mu)
    cache = _cache(db)
    heavy = [TestModel(m.name, m.scale, m.T_sensor_model, cache.dynamic_model(m.name, m.scale)) for m in models]
    if pool is not None:
        _check_pool(pool, hand, db.config.planner.mu, heavy)
    gate = None
    if gated:
        from cgdb_mj.masses import with_mass

        mass = float(np.median([m.payload.mass for m in heavy]))
        gate = TestModel(SCAN, 1.0, np.eye(4), with_mass(hull(), mass))
    order, verified, table = verify_order(candidates, order, heavy, verify_simulate, options.verify, gate, options.screen,
                                          many, lookahead)
    votes = dict(zip(verified.tolist(), cross_test_scores([candidates[j] for j in verified], table)[0]))
    return order, verified, table, votes


def _check_count(name: str, value, what: str, least: int = 0) -> None:
    if not isinstance(value, (int, np.integer)) or isinstance(value, bool) or value < least:
        raise CgdbInputError(f"{name}={value!r}: give {what}")


def no_candidate_reason(plan: Plan) -> str:
    """Why ``plan`` has no candidate, in one line: each model-scale tried and why it gave none."""
    return (f"no candidate: none of the {len(plan.neighbours.names)} models tried gave a pre-grasp ("
            + "; ".join(f"{n} x{s:g}: {r}" for n, s, r in plan.skipped) + ")")


def _intrinsics(text: str) -> np.ndarray:
    if text.endswith(".npy"):
        if not Path(text).is_file():
            raise CgdbInputError(f"no intrinsics file at {text}")
        return np.load(text, allow_pickle=False)
    try:
        fx, fy, cx, cy = (float(x) for x in text.split(","))
    except ValueError:
        raise CgdbInputError(f"--intrinsics {text!r}: give a (3, 3) .npy file or fx,fy,cx,cy (pixels)") from None
    return np.array([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]])


def main(argv: list[str] | None = None) -> int:
    from cgdb_mj.cli import HelpFormatter
    from cgdb_mj.demo import DEFAULT_DATABASE
    from cgdb_mj.sensor import load_depth, normalize_sensor_views

    ap = argparse.ArgumentParser(prog="python -m cgdb_mj.plan", description="Ranked pre-grasps from segmented depth images.",
                                 formatter_class=HelpFormatter)
    ap.add_argument("--depth", nargs="+", required=True, help="depth images: .npy metres or 16-bit .png millimetres, background 0")
    ap.add_argument("--intrinsics", required=True, help="a (3, 3) .npy or fx,fy,cx,cy in pixels")
    ap.add_argument("--poses", required=True, help="a (k, 4, 4) .npy of camera poses in the sensor frame (OpenCV camera axes)")
    ap.add_argument("--db", default=str(DEFAULT_DATABASE), help="the store to plan from")
    ap.add_argument("--hand", default="barrett", help="the hand whose stored grasps are transferred (cgdb_mj.hands.names(), "
                    "a hand the store holds grasps of, or a hand description .toml file)")
    ap.add_argument("--out", required=True, type=Path, help="folder for plan.json and plan.png")
    ap.add_argument("--k", type=int, default=3, help="nearest neighbours")
    ap.add_argument("--exclude", nargs="*", default=[], help="model names left out of matching (e.g. the scanned object itself)")
    ap.add_argument("--top", type=int, default=3, help="grasps drawn in plan.png")
    ap.add_argument("--html", action="store_true",
                    help="also write plan.html, an interactive 3D page of the scan, the aligned neighbours and the "
                         "ranked candidates (cgdb_mj.view3d)")
    ap.add_argument("--clearance", type=float, default=CLEARANCE, metavar="METRES",
                    help="back a pre-grasp inside the scan out along its approach by up to this much (0: as transferred)")
    ap.add_argument("--verify", type=int, default=VERIFY, metavar="N",
                    help="check up to N best-ranked candidates dynamically on the other neighbours (0: the paper's rank)")
    ap.add_argument("--no-verify-scan", action="store_true",
                    help="in that check, do not first test each candidate on the scan's own convex hull")
    ap.add_argument("--screen", type=int, default=SCREEN, metavar="N",
                    help="the scan's hull may test up to N best-ranked candidates for the check")
    ap.add_argument("--reach", type=int, default=REACH, metavar="N",
                    help="try up to N more models in place of neighbours that fit the scan at no scale (0: the k nearest only)")
    ap.add_argument("--version", action="version", version=f"%(prog)s {__import__('cgdb_mj').__version__}")
    args = ap.parse_args(argv)
    try:
        if args.top < 1:
            raise CgdbInputError(f"--top {args.top}: give how many grasps plan.png draws, at least 1")
        options = PlanOptions(k=args.k, clearance=args.clearance, verify=args.verify, verify_scan=not args.no_verify_scan,
                              screen=args.screen, reach=args.reach)
        from cgdb_mj.cli import own_out_dir

        own_out_dir(args.out, "plan", make=False)  # before any work
        db = Database(args.db)
        hand = db.load_hand(args.hand)
        if not Path(args.poses).is_file():
            raise CgdbInputError(f"no poses file at {args.poses}")
        depths = [load_depth(p) for p in args.depth]
        sensor = normalize_sensor_views(depths, _intrinsics(args.intrinsics), np.load(args.poses, allow_pickle=False),
                                        params=db.config.views)
        plan = plan_from_scan(sensor, db, hand, options, exclude=tuple(args.exclude))
        own_out_dir(args.out, "plan")
    except CgdbInputError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    (args.out / "plan.json").write_text(json.dumps(plan.to_dict(), indent=1))
    from cgdb_mj.pictures import plan_picture

    plan_picture(plan, sensor, path=args.out / "plan.png", top=args.top, hand=hand)
    if args.html:
        from cgdb_mj.view3d import plan_view

        plan_view(plan, sensor, hand=hand).save(args.out / "plan.html")
    best = plan.candidates[0] if plan.candidates else None
    if best is None:
        print(f"warning: {no_candidate_reason(plan)}", file=sys.stderr)
    print(f"{len(plan.candidates)} candidates from {', '.join(plan.neighbours.names)} in {plan.seconds['total']:.2f} s"
          + (f"; best from {best.neighbour} x{best.scale} (closed on {best.votes:g} other neighbours, mean ε {best.mean_epsilon:.3f}"
             + ("" if best.dynamic_votes is None else f", held dynamically on {best.dynamic_votes:g} models") + ")"
             if best else "") + f"; wrote {args.out / 'plan.json'}, plan.png" + (", plan.html" if args.html else ""))
    return 0


if __name__ == "__main__":
    sys.exit(main())
