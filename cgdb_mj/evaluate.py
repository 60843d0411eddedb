"""The paper's grasping experiment (§IV, Fig. 3) over every scale-1.0 model of a store.

For each model, 6 queries, each the model's Cap_π centred on the viewpoint nearest the normal of
one face of its oriented bounding box (`views.face_directions`). Matching uses that stored Cap
(the paper's setting: the database's own clean views); alignment sees only the points of the cap's
views, rendered from the database cameras (``--sensor noisy``: a simulated noisy scan from the
same directions, its Cap from SIFT; ``--sensor robot``: what a robot gets, 3 noisy depth images
from nearby viewpoints about 25 degrees apart on a random side). Each scan is expressed in a
seeded random sensor frame (``--frame object``: the object's own), and the candidates are mapped
back to the object only to be judged. The model itself (all its scales) and its YCB family (the
models sharing its number, e.g. the ten 065-* cups; ``--keep-family`` keeps them) are left out
of matching.
The sweep calls the planner a user calls, `plan.plan_from_scan`: k neighbours at their bracketing
scales (the next-nearest standing in for one that does not fit, ``--reach``), aligned, their
pre-grasps transferred and ranked by cross-testing.

The first ``--top`` candidates of each order (cross-test, own stored ε, seeded random) are then
judged on the model's full geometry: closed statically (`judge_static`) and simulated dynamically
(`dynamics.dynamic_grasp`, both protocols, with the 6-direction disturbance test;
`judge_dynamic`), each order up to its first success, since the candidates after it cannot change
a figure; the oracle ("any candidate succeeds") goes on to the other candidates while none has.
``--judge-all`` judges every candidate, statically, and each order's top dynamically: the same
figures, fuller records (what a study of other rankings needs). ``--hull-baseline N`` judges the
model-free baseline beside them: the grasp planner searching the scan's own convex hull (N
candidates, no database), its grasps in ε order. The report gives, for n = 1 … top, the share of models with a
success among the first n candidates, averaged over the 6 view sets, with the standard deviation
between view sets.

    python -m cgdb_mj.evaluate [--db STORE] --out DIR [--workers N | --scheduler ADDRESS] [--limit N]
                               [--models NAME ...] [--k 3] [--top 5] [--sensor clean|noisy|robot] [--views 3]
                               [--seed S] [--frame random|object] [--keep-family] [--hull-baseline N]
                               [--clearance METRES] [--verify N] [--no-verify-scan] [--screen N]
                               [--reach N] [--judge-all]

Writes ``DIR/records.jsonl`` as models finish (one line per model and view set: neighbours,
scales, alignment fitness, the candidates' scores, orders and outcomes), then ``DIR/evaluate.json``
(every figure, the configuration, versions) and ``DIR/evaluate.png`` (Fig. 3). Killed at any
moment, the same command resumes: finished models are read back, none is computed twice, and the
report is the one an uninterrupted run gives. A model that fails records its reason; the sweep
goes on. Each run that computed models has a line in ``DIR/runs.jsonl`` (its start, wall-clock
seconds, models computed and reused, whether it ended, workers or scheduler, the same-run
mj_collision reference), brought up to date as each model is written; ``evaluate.json`` lists them
under ``runs``, so a sweep's wall time is on record across kills and resumptions (a killed run's
line counts its time to its last model written).
"""

from __future__ import annotations

import argparse
import gzip
import json
import lzma
import os
import sys
import threading
import time
import zlib
from collections import Counter
from collections.abc import Callable, Iterable, Sequence
from contextlib import nullcontext
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from cgdb_mj.errors import CgdbInputError
from cgdb_mj.provenance import source_commit, versions

if TYPE_CHECKING:
    from cgdb_mj.dynamics import DynamicResult
    from cgdb_mj.grasping import GraspResult

MARKER = ".cgdb_mj-evaluate"
RUNS = "runs.jsonl"
# What a marker written before a setting existed ran with: every candidate judged (before the
# judging stopped at each order's first success), no dynamic check in the planner, and no scan
# gate in that check, and a gate that tried only the first ``verify`` candidates (leaving those
# that failed it in place), and no stand-in for a neighbour that did not fit.
# And every query in the object's own frame, with the other models of its family in matching.
EARLIER_DEFAULTS = {"judge_all": True, "verify": 0, "verify_scan": False, "screen": 5, "reach": 0,
                    "frame": "object", "keep_family": True}
ORDERS = ("cross_test", "own_epsilon", "random")
SENSORS = ("clean", "noisy", "robot")
FRAMES = ("random", "object")
HULL = "scan_hull"  # the model-free baseline's order: grasps planned on the scan's own hull
ANALYSES = ("static", "dynamic_paper", "dynamic_squeeze", "disturbance_paper", "disturbance_squeeze")
VIEW_SETS = 6


@dataclass(frozen=True)
class EvaluateConfig:
    """The sweep's settings: ``k`` neighbours, the first ``top`` candidates of each order simulated
    dynamically, ``sensor`` "clean" (the database's views of the query's Cap_π), "noisy" (simulated
    noisy scans from those viewpoints) or "robot" (``views`` noisy depth images from nearby
    viewpoints about 25 degrees apart on a random side, `sensor.nearby_directions`), ``frame``
    "random" (each scan expressed in a seeded random sensor frame, `sensor.random_frame`; the
    candidates mapped back to the object only to be judged) or "object" (the object's own frame),
    ``keep_family`` False to leave the query's whole YCB family (the models sharing its number,
    e.g. the ten 065-* cups) out of matching, not only itself, ``seed``
    for the random order and the scans, ``dynamic`` False to skip the dynamic analyses,
    ``clearance`` the planner's (`plan.clear_of_scan`, m; 0: pre-grasps as transferred),
    ``verify`` the planner's dynamic check of its best candidates (`ranking.verify_order`; 0: the
    paper's rank), ``verify_scan`` that check's gate on the scan's own hull (`plan.scan_hull`),
    ``screen`` how many candidates that gate may test, ``reach`` how many more models the planner
    may try in place of neighbours that do not fit the scan,
    ``judge_all`` True to close every candidate statically and simulate every candidate of each
    order's top dynamically, not only each order's up to its first success (`judge_static`,
    `judge_dynamic`; the figures are the same, the records fuller). ``hand``: the hand whose
    stored grasps are planned with, cross-tested and judged (a `cgdb_mj.hands` name, or a hand
    description file's path, kept absolute).
    ``hull_baseline``: the model-free baseline, the grasp planner of the build (`planner.plan_grasps`,
    this many candidates; 0: none) searching the scan's own convex hull, its grasps in ε order
    judged like the planner's (the order "scan_hull")."""

    k: int = 3
    top: int = 5
    sensor: str = "clean"
    seed: int = 0
    dynamic: bool = True
    clearance: float = 0.05
    judge_all: bool = False
    verify: int = 5
    verify_scan: bool = True
    screen: int = 15
    reach: int = 3
    hand: str = "barrett"
    views: int = 3
    frame: str = "random"
    keep_family: bool = False
    hull_baseline: int = 0

    def __post_init__(self) -> None:
        from cgdb_mj.hands import names as hand_names
        from cgdb_mj.hands.files import is_description

        if isinstance(self.hand, str) and is_description(self.hand):
            if not Path(self.hand).is_file():
                raise CgdbInputError(f"--hand {self.hand}: no such hand description file")
            # Workers load it by this path, whatever their folder.
            object.__setattr__(self, "hand", str(Path(self.hand).resolve()))
        elif self.hand not in hand_names():
            raise CgdbInputError(f"--hand {self.hand!r}: choose one of {', '.join(hand_names())}, "
                                 "or give a hand description file (.toml)")
        if type(self.k) is not int or self.k < 1:
            raise CgdbInputError(f"--k {self.k!r}: give a positive number of neighbours")
        if type(self.top) is not int or self.top < 1:
            raise CgdbInputError(f"--top {self.top!r}: give a positive number of candidates")
        if type(self.seed) is not int or self.seed < 0:
            raise CgdbInputError(f"--seed {self.seed!r}: give a whole number >= 0")
        if not (isinstance(self.clearance, (int, float)) and 0 <= self.clearance <= 0.5):
            raise CgdbInputError(f"--clearance {self.clearance!r}: give a back-off in metres, 0 to 0.5")
        if self.sensor not in SENSORS:
            raise CgdbInputError(f"--sensor {self.sensor!r}: use {', '.join(SENSORS)}")
        if self.frame not in FRAMES:
            raise CgdbInputError(f"--frame {self.frame!r}: use {' or '.join(FRAMES)}")
        if type(self.views) is not int or not 1 <= self.views <= 12:
            raise CgdbInputError(f"--views {self.views!r}: give 1 to 12 depth images per robot scan")
        if not isinstance(self.keep_family, bool):
            raise CgdbInputError(f"keep_family {self.keep_family!r}: give True or False")
        for flag, what in (("verify", "how many candidates the planner checks dynamically"),
                           ("screen", "how many candidates the scan's hull may test"),
                           ("reach", "how many more models may stand in for neighbours"),
                           ("hull_baseline", "how many candidates the scan-hull baseline's planner tries")):
            value = getattr(self, flag)
            if type(value) is not int or value < 0:
                raise CgdbInputError(f"--{flag} {value!r}: give {what}, >= 0")
        if not isinstance(self.verify_scan, bool):
            raise CgdbInputError(f"verify_scan {self.verify_scan!r}: give True or False")
        if self.verify == 0:  # no check, no gate: one setting for one sweep, whatever was asked
            object.__setattr__(self, "verify_scan", False)
        if not self.verify_scan:
            object.__setattr__(self, "screen", 0)
        if not isinstance(self.judge_all, bool):
            raise CgdbInputError(f"judge_all {self.judge_all!r}: give True or False")

    def plan_options(self):
        """The planner's options of this sweep (`plan.PlanOptions`): matching at the query's Cap_π."""
        from cgdb_mj.plan import PlanOptions

        return PlanOptions(k=self.k, reach=self.reach, clearance=self.clearance, verify=self.verify,
                           verify_scan=self.verify_scan, screen=self.screen, omega=float(np.pi))


def query_views(directions: np.ndarray, mesh) -> list[tuple[int, np.ndarray]]:
    """The 6 query caps of an object seen from the store's viewpoints ``directions`` (n, 3):
    (centre viewpoint, indices of the viewpoints in its Cap_π), one per face of the mesh's oriented
    bounding box (the viewpoint nearest the face normal)."""
    from cgdb_mj.descriptors import cap_members
    from cgdb_mj.views import face_directions

    members = cap_members(directions, np.pi)
    faces = face_directions(mesh)
    return [(int(v), np.flatnonzero(members[v])) for v in np.argmax(faces @ directions.T, axis=1)]


def query_scan(db, obj, directions: np.ndarray, config: EvaluateConfig, seed: int, renderer=None):
    """What a query sees, and the frame it is expressed in: (`SensorViews`, T_frame_object (4, 4)).
    The database views from ``directions`` (k, 3) (clean), a noisy simulated scan from them
    (noisy), or ``config.views`` noisy images from nearby directions on a random side (robot),
    in the object frame moved by `sensor.random_frame` (frame "random") or left there (identity).
    ``renderer``: a `DepthRenderer` of ``obj`` with the store's view parameters to reuse (a
    model's 6 clean queries share one; made here when None)."""
    from cgdb_mj.sensor import nearby_directions, normalize_sensor_views, random_frame, simulated_scan, transform_scan
    from cgdb_mj.views import DepthRenderer, view_poses

    params = db.config.views
    if config.sensor == "robot":
        scan = simulated_scan(obj, nearby_directions(config.views, seed=seed), seed=seed, params=params)
    elif config.sensor == "noisy":
        scan = simulated_scan(obj, directions, seed=seed, params=params)
    else:
        poses = view_poses(obj.center_of_mass, obj.max_radius, params, directions)
        with nullcontext(renderer) if renderer is not None else DepthRenderer(obj, params=params) as r:
            depths = np.stack([r.render(T) for T in poses])
        scan = normalize_sensor_views(depths, params.K, poses, params=params, center=obj.center_of_mass,
                                      radius=obj.max_radius)
    if config.frame == "object":
        return scan, np.eye(4)
    T = random_frame(seed)
    return transform_scan(scan, T), T


def query_family(name: str, names) -> tuple[str, ...]:
    """The models of ``names`` in the YCB family of ``name``: those sharing its number when it is a
    YCB object with variants ("065-a_cups": the ten 065-* cups), else ``name`` itself if among
    them. Near-duplicates that would stand in for the query in matching."""
    import re

    variant = re.match(r"(\d{3})-[a-z]+_", name)
    prefix = f"{variant.group(1)}-" if variant else None
    return tuple(n for n in names if n == name or (prefix is not None and n.startswith(prefix)))


def evaluate_model(store: str, name: str, config: EvaluateConfig, objects: str | None = None) -> list[dict]:
    """The records of one model's 6 queries (a worker's task): each its plan, orders and outcomes,
    or its error. ``objects``: the collection source ``name`` comes from when it is not a model of
    the store (made simulable here as the build would, its Caps computed from its scans)."""
    from cgdb_mj.grasping import collision_seconds
    from cgdb_mj.masses import dynamic_mass, dynamic_object, with_mass

    db = _database(store)
    hand = _hand(config.hand)
    if objects is None:
        obj = db.object_model(name, 1.0)
        heavy = dynamic_object(db, name, 1.0, obj) if config.dynamic else None
        capsets = db.capsets(np.pi) if config.sensor == "clean" else None
        i = db.index(name)
    else:
        from cgdb_mj.build import simulable_object

        try:
            obj, _, _ = simulable_object(_spec(objects, name), db.config)
        except CgdbInputError as exc:
            return [{"model": name, "view_set": f, "status": "error", "reason": str(exc)} for f in range(VIEW_SETS)]
        heavy = with_mass(obj, dynamic_mass(name, 1.0, obj.mass)[0]) if config.dynamic else None
        capsets, i = None, None
    exclude = (name,) if name in db.names else ()
    if not config.keep_family:
        exclude = query_family(name, db.names)
    reference = round(collision_seconds(hand, calls=500) * 1e6, 3)  # this worker's speed, now
    records = []
    directions = db.root["views/directions"][:]  # read once for the model's 6 queries
    with _renderer(db, obj, config) as renderer:
        for f, (centre, members) in enumerate(query_views(directions, obj.mesh)):
            rec = {"model": name, "view_set": f, "center_view": centre}
            seed = config.seed * 1_000_003 + (zlib.crc32(name.encode()) % 100_000) * 10 + f
            cap = capsets[i, centre] if capsets is not None else None
            try:
                records.append({**rec, **_query(db, hand, obj, heavy, config, exclude, cap, directions[members], seed,
                                                renderer, reference)})
            except Exception as exc:  # noqa: BLE001 - one query's failure is its record, never its model's end
                # Bad input names its problem itself; anything else is named by its type too.
                reason = str(exc) if isinstance(exc, CgdbInputError) else f"{type(exc).__name__}: {exc}"
                records.append({**rec, "status": "error", "reason": reason})
    return records


def _query(db, hand, obj, heavy, config: EvaluateConfig, exclude, cap, scan_directions: np.ndarray, seed: int,
           renderer, reference: float) -> dict:
    """One query's record (less its model, view set and centre): the scan from ``scan_directions``,
    the plan, its orders judged statically on ``obj`` and dynamically on ``heavy`` (its dynamic
    mass), and the scan-hull baseline when asked."""
    from cgdb_mj.plan import plan_from_scan
    from cgdb_mj.ranking import own_epsilon_order, random_order

    t0 = time.perf_counter()
    scan, T_frame = query_scan(db, obj, scan_directions, config, seed, renderer)
    t_scan = time.perf_counter() - t0
    plan = plan_from_scan(scan, db, hand, config.plan_options(), exclude=exclude, cap=cap)
    cands = plan.transferred
    orders = {"cross_test": plan.order, "own_epsilon": own_epsilon_order(cands), "random": random_order(len(cands), seed)}
    back = np.linalg.inv(T_frame)  # the judge works in the object's frame
    judged, seconds = judge(hand, obj, heavy, [back @ c.T_sensor_palm for c in cands], [c.pregrasp_dofs for c in cands],
                            orders, config, db.config.planner.mu)
    rec = {"status": "ok", "T_frame": np.round(T_frame, 9).tolist(), **plan_record(plan),
           "orders": {k: [int(j) for j in v] for k, v in orders.items()}, **judged}
    if config.hull_baseline:
        rec[HULL] = hull_baseline(db, hand, obj, heavy, scan, back, config, seed)
        seconds[HULL] = rec[HULL]["seconds"]
    # The plan's own stages, and the judging: the scan, the candidates closed on the model, the
    # evaluated ones simulated dynamically.
    rec["seconds"] = {**{k: round(v, 4) for k, v in plan.seconds.items()}, "scan": round(t_scan, 4), **seconds,
                      "query": round(time.perf_counter() - t0, 4)}
    rec["mj_collision_us"] = reference
    return rec


def plan_record(plan) -> dict:
    """What a record keeps of a `plan.Plan`: its neighbours, scales, fits, candidates, the
    cross-test and the dynamic check (enough to recompute the ranking or try another)."""
    from cgdb_mj.plan import tested_rows

    cands = plan.transferred
    ranked = dict(zip(plan.order.tolist(), plan.candidates))  # transfer index -> its scores
    return {
        "neighbours": list(plan.neighbours.names), "distances": [float(d) for d in plan.neighbours.distances],
        "scales": {n: list(s) for n, s in plan.scales.items()},
        "fitness": [[n, s, a.fitness] for (n, s), a in plan.alignments.items()],
        "skipped": [list(x) for x in plan.skipped],
        "candidates": [[c.neighbour, c.scale, c.grasp, c.own_epsilon] for c in cands],
        "backoff": [float(c.backoff) for c in cands],
        # The cross-test itself, so that a ranking can be recomputed or another one tried
        # from the records: each candidate's ε on each test model (null: its own neighbour).
        "cross_test": {"models": [[n, s] for n, s in zip(plan.table.models, plan.table.scales)],
                       "epsilon": [[float(e) if t else None for e, t in zip(er, tr)]
                                   for er, tr in zip(plan.table.epsilon, plan.table.tested)]},
        "scores": [[ranked[j].votes, ranked[j].mean_epsilon] for j in range(len(cands))],
        # The planner's dynamic check: the candidates it simulated on the other neighbours
        # (in the order simulated) and whether each held against every disturbance there.
        "verify": {"candidates": [int(j) for j in plan.verified],
                   "models": [] if plan.verify_table is None else
                   [[n, s] for n, s in zip(plan.verify_table.models, plan.verify_table.scales)],
                   "held": [] if plan.verify_table is None else tested_rows(plan.verify_table)},
    }


def judge(hand, obj, heavy, poses: list[np.ndarray], dofs: list[np.ndarray], orders: dict[str, np.ndarray],
          config: EvaluateConfig, mu: float) -> tuple[dict, dict]:
    """The outcomes of candidates at palm ``poses`` (object frame, (4, 4) each) and pre-grasp
    ``dofs`` ranked by ``orders`` (name -> candidate indices): closed statically on ``obj`` and
    simulated dynamically on ``heavy`` (both protocols, with the disturbance test), as far as
    the figures need (`judge_static`, `judge_dynamic`). (the record's ``static``, ``static_epsilon``
    (null: not closed), ``evaluated`` and dynamic fields; the seconds of the two judgings)."""
    from cgdb_mj.dynamics import UNTIL_FAILURE, dynamic_grasp
    from cgdb_mj.grasping import static_grasp

    n = len(poses)

    def close(j: int):
        return static_grasp(hand, obj, poses[j], dofs[j], mu=mu)

    t = time.perf_counter()
    static = judge_static(orders, config.top, n, close, every=config.judge_all)
    t_static = time.perf_counter() - t
    evaluated = sorted({int(j) for o in orders.values() for j in o[: config.top]})
    dynamic: dict[str, list] = {a: [] for a in ANALYSES[1:]}
    t = time.perf_counter()
    if config.dynamic:
        def simulate(j: int, protocol: str):
            # The squeeze protocol starts from the candidate's static closing: same geometry.
            if protocol == "squeeze" and j not in static:
                static[j] = close(j)
            return dynamic_grasp(hand, heavy, poses[j], dofs[j], protocol=protocol, mu=mu, disturb=True,
                                 closed=static[j] if protocol == "squeeze" else None,
                                 # The records keep whether a grasp held in all 6 directions.
                                 config=UNTIL_FAILURE)

        dynamic.update(judge_dynamic(orders, config.top, evaluated, simulate, every=config.judge_all))
    return {
        # null: not closed, its orders having closed before it (judge_all: none is null).
        "static": [bool(static[j].form_closure) if j in static else None for j in range(n)],
        "static_epsilon": [float(static[j].epsilon) if j in static else None for j in range(n)],
        "evaluated": evaluated, **dynamic,
    }, {"judge_static": round(t_static, 4), "judge_dynamic": round(time.perf_counter() - t, 4)}


def hull_baseline(db, hand, obj, heavy, scan, back: np.ndarray, config: EvaluateConfig, seed: int) -> dict:
    """The model-free baseline a user would try instead of the database: the build's grasp planner
    (`planner.plan_grasps`, ``config.hull_baseline`` candidates or the hand's own budget when more,
    `Hand.max_candidates`, as the store's grasps were planned; seeded) searching the convex hull
    of the scan's points (`plan.scan_hull`, sensor frame), its grasps best ε first, mapped to the
    object by ``back`` (T_object_sensor) and judged like the planner's. Its record: the grasps'
    ε on the hull, their outcomes (`judge`), ``reason`` (the planner's, "" when it found its
    minimum) and ``seconds`` (planning only, as a plan's ``total``)."""
    from dataclasses import replace

    from cgdb_mj.plan import scan_hull
    from cgdb_mj.planner import plan_grasps

    t = time.perf_counter()
    found = plan_grasps(hand, scan_hull(scan.points),
                        replace(db.config.planner, max_candidates=config.hull_baseline, seed=seed % 2**31))
    seconds = time.perf_counter() - t
    judged, _ = judge(hand, obj, heavy, [back @ T for T in found.T_object_palm], list(found.pregrasp_dofs),
                      {HULL: np.arange(len(found))}, config, db.config.planner.mu)
    return {"epsilon": [float(e) for e in found.epsilon], "reason": found.reason, **judged, "seconds": round(seconds, 4)}


PROTOCOLS = ("paper", "squeeze")


def judge_static(orders: dict[str, np.ndarray], top: int, n: int, close: Callable[[int], GraspResult], *,
                 every: bool = False) -> dict[int, GraspResult]:
    """The static closings the figures need, candidate index -> `GraspResult` of ``close(j)``
    on the queried model: each order's first ``top`` candidates in rank order up to its first
    form closure, then, for the oracle, if none of them closed, the other candidates up to the
    first that does (``every``: all ``n`` candidates).

    A success within n and the oracle's "any candidate closes" are decided by then, so every
    figure is that of closing every candidate; the cross-test already closed each candidate on
    the other neighbours, and judging the 80 or so candidates of a query on the model itself cost
    an eighth of a PSB sweep."""
    results: dict[int, GraspResult] = {}

    def judge(candidates: Iterable[int]) -> None:
        for j in candidates:
            if j not in results:
                results[j] = close(j)
            if results[j].form_closure and not every:
                return

    for order in orders.values():
        judge(int(j) for j in order[:top])
    if every or not any(r.form_closure for r in results.values()):
        judge(range(n))
    return results


def judge_dynamic(orders: dict[str, np.ndarray], top: int, evaluated: list[int],
                  simulate: Callable[[int, str], DynamicResult], *, every: bool = False) -> dict[str, list]:
    """The dynamic outcomes of the first ``top`` candidates of each order, per protocol, aligned
    with ``evaluated`` (the sorted union of those candidates): ``dynamic_P`` (held),
    ``disturbance_P`` (held against all 6 disturbances) and ``reason_P`` for P in paper, squeeze.
    ``simulate(j, protocol)`` gives candidate j's `DynamicResult`.

    Each order's candidates are simulated in rank order until the first that holds against every
    disturbance (``every``: all of them): the rest cannot change a success-within-n figure or the
    oracle (if no order succeeds, all of their candidates were simulated), so they are left null.
    That halves the sweep's dynamic simulations and leaves every figure of the report as it was."""
    out: dict[str, list] = {}
    for protocol in PROTOCOLS:
        results: dict[int, DynamicResult] = {}
        for order in orders.values():
            for j in order[:top]:
                j = int(j)
                if j not in results:
                    results[j] = simulate(j, protocol)
                if results[j].held_against_all and not every:
                    break
        got = [results.get(j) for j in evaluated]
        out[f"dynamic_{protocol}"] = [None if r is None else bool(r.held) for r in got]
        out[f"disturbance_{protocol}"] = [None if r is None else r.held_against_all for r in got]
        out[f"reason_{protocol}"] = [None if r is None else r.reason for r in got]
    return out


def _renderer(db, obj, config: EvaluateConfig):
    """One renderer for a model's 6 clean queries (a GL context costs more than its renders)."""
    from cgdb_mj.views import DepthRenderer

    return DepthRenderer(obj, params=db.config.views) if config.sensor == "clean" else nullcontext()


def _spec(objects: str, name: str):
    """The model ``name`` of the collection source ``objects`` (parsed once per worker)."""
    from cgdb_mj.collections import parse_source

    state = _worker()
    if state.get("objects") != objects:
        state.update(objects=objects, specs={m.name: m for m in parse_source(objects).models})
    spec = state["specs"].get(name)
    if spec is None:
        raise CgdbInputError(f"unknown model {name!r} in {objects}")
    return spec


_LOCAL = threading.local()


def _worker() -> dict:
    """This thread's store, hand and collection: a Dask worker may run several models at once in
    threads, and the scenes cached with a store's objects (one MjData each) must never be driven
    by two of them."""
    if not hasattr(_LOCAL, "state"):
        _LOCAL.state = {}
    return _LOCAL.state


def _database(store: str):
    from cgdb_mj.database import Database

    state = _worker()
    if state.get("store") != store:
        state.update(store=store, db=Database(store))
    return state["db"]


def _hand(name: str):
    from cgdb_mj.hands import load as load_hand

    hands = _worker().setdefault("hands", {})
    if name not in hands:
        hands[name] = load_hand(name)
    return hands[name]


def _outcomes(rec: dict, analysis: str, top: int) -> dict[str, list[bool]]:
    """Per order, the success of its first ``top`` candidates under ``analysis`` (a candidate not
    simulated, null, comes after its order's first success, so it counts as a failure unseen);
    with the scan-hull baseline's grasps, in their ε order, when the record has them."""
    out = {o: _successes(rec, rec["orders"][o][:top], analysis) for o in ORDERS}
    if HULL in rec:
        out[HULL] = _successes(rec[HULL], range(min(top, len(rec[HULL]["static"]))), analysis)
    return out


def _padded(outcomes: list[bool], top: int) -> list[bool]:
    """``outcomes`` of an order with fewer than ``top`` candidates, the missing ones failures."""
    return outcomes + [False] * (top - len(outcomes))


def _successes(judged: dict, candidates: Iterable[int], analysis: str) -> list[bool]:
    """Whether each of ``candidates`` succeeded under ``analysis`` in a record's judged fields."""
    if analysis == "static":
        return [bool(judged["static"][j]) for j in candidates]
    values = dict(zip(judged["evaluated"], judged[analysis])) if judged[analysis] else {}
    return [bool(values.get(j, False)) for j in candidates]


def record_cross_test(rec: dict):
    """A record's candidates (their source and back-off; poses are not recorded) and its
    cross-test table, as `cgdb_mj.ranking` takes them: a statistic or another ranking rule
    recomputed from ``records.jsonl`` alone. ``closed`` is ε > 0, as the static judging has it."""
    from cgdb_mj.ranking import Candidate, CrossTest

    cands = [Candidate(np.eye(4), np.zeros(4), n, float(s), int(g), float(e), float(b))
             for (n, s, g, e), b in zip(rec["candidates"], rec["backoff"])]
    models = rec["cross_test"]["models"]
    eps = np.array([[np.nan if e is None else e for e in row] for row in rec["cross_test"]["epsilon"]], float)
    eps = eps.reshape(len(cands), len(models))
    return cands, CrossTest(eps > 0, eps, ~np.isnan(eps), tuple(n for n, _ in models), tuple(float(s) for _, s in models))


def report(records: list[dict], config: EvaluateConfig) -> dict:
    """Every figure of the sweep, recomputed from the records alone. The success shares are over
    the queries that ran; failed ones are counted (``queries_failed``) and listed with their
    reasons (``errors``), in no share."""
    top = config.top
    models = sorted({r["model"] for r in records})
    errors = [{"model": r["model"], "view_set": r["view_set"], "reason": r["reason"]} for r in records if r["status"] != "ok"]
    ok = [r for r in records if r["status"] == "ok"]
    analyses = ANALYSES if config.dynamic else ("static",)
    out: dict = {"models": len(models), "queries": len(records), "queries_failed": len(errors), "errors": errors,
                 "never_evaluated": sorted({e["model"] for e in errors} - {r["model"] for r in ok}), "success": {}}
    baseline = (HULL,) if ok and all(HULL in r for r in ok) else ()
    for analysis in analyses:
        table = {}
        for order in ORDERS + baseline + ("oracle",):
            per_set = []
            for f in range(VIEW_SETS):
                recs = [r for r in ok if r["view_set"] == f]
                if not recs:
                    continue
                if order == "oracle":
                    hit = [any(r["static"]) if analysis == "static" else any(r[analysis]) for r in recs]
                    per_set.append([float(np.mean(hit))] * top)
                    continue
                hits = np.array([_padded(_outcomes(r, analysis, top)[order], top) for r in recs])
                per_set.append(list((np.cumsum(hits, axis=1) > 0).mean(axis=0)))
            a = np.array(per_set)
            table[order] = {"mean": a.mean(axis=0).tolist() if len(a) else [], "std": a.std(axis=0).tolist() if len(a) else []}
        out["success"][analysis] = table
    if config.dynamic:
        # How much dynamic simulation the figures took: candidates in some order's top, and those
        # simulated per protocol (fewer where an order's first success made the rest moot).
        out["dynamic_simulations"] = {"candidates": sum(len(r["evaluated"]) for r in ok),
                                      **{p: sum(x is not None for r in ok for x in r[f"dynamic_{p}"]) for p in PROTOCOLS}}
    secs = [r["seconds"]["query"] for r in ok]
    stages = sorted({k for r in ok for k in r["seconds"]} - {"query", "total"})
    plans = [r["seconds"]["total"] for r in ok if "total" in r["seconds"]]
    hulls = [r["seconds"][HULL] for r in ok if HULL in r["seconds"]]
    out["seconds_per_query"] = {"median": float(np.median(secs)) if secs else None, "total": float(np.sum(secs)),
                                # Planning alone: the planner's, and the scan-hull baseline's.
                                "plan_median": float(np.median(plans)) if plans else None,
                                "scan_hull_median": float(np.median(hulls)) if hulls else None,
                                "reference_mj_collision_us": _median_reference(ok),
                                # Summed over the queries: where a sweep's worker time goes.
                                "stages_total": {k: float(sum(r["seconds"].get(k, 0.0) for r in ok)) for k in stages}}
    return out


def plot(rep: dict, path: Path, top: int) -> None:
    """The paper's Fig. 3: success within the first n candidates, error bars over the view sets."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    n = np.arange(1, top + 1)
    fig, ax = plt.subplots(figsize=(7, 4.5))
    colours = {"static": "tab:blue", "dynamic_paper": "tab:orange", "dynamic_squeeze": "tab:green",
               "disturbance_paper": "tab:red", "disturbance_squeeze": "tab:purple"}
    for analysis, table in rep["success"].items():
        c = colours[analysis]
        cross = table["cross_test"]
        if not cross["mean"]:  # no query of the sweep was planned: nothing to draw
            continue
        ax.errorbar(n, cross["mean"], yerr=cross["std"], color=c, marker="o", capsize=3, label=f"{analysis} (cross-test)")
        ax.plot(n, table["own_epsilon"]["mean"], color=c, ls="--", lw=1)
        ax.plot(n, table["random"]["mean"], color=c, ls=":", lw=1)
        if HULL in table:
            ax.plot(n, table[HULL]["mean"], color=c, ls="-.", lw=1)
        ax.axhline(table["oracle"]["mean"][0], color=c, lw=0.5, alpha=0.6)
    if not any(t["cross_test"]["mean"] for t in rep["success"].values()):
        ax.text(0.5, 0.5, "no query was planned: see the records' reasons", ha="center", transform=ax.transAxes)
    ax.set_xlabel("first n candidates")
    ax.set_ylabel("share of models grasped")
    ax.set_xticks(n)
    ax.set_ylim(0, 1.02)
    ax.set_title("cross-test (solid, ±1 std over view sets), own ε (dashed), random (dotted), oracle (thin)"
                 + (", scan's hull (dash-dot)" if any(HULL in t for t in rep["success"].values()) else ""), fontsize=8)
    if ax.get_legend_handles_labels()[0]:
        ax.legend(fontsize=7, loc="lower right")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def _parse_records(text: str) -> tuple[list[dict], bool]:
    """The whole lines of a records.jsonl text, and whether a line was cut short (a kill)."""
    good, bad = [], bool(text) and not text.endswith("\n")
    for line in text.split("\n"):
        if not line.strip():
            continue
        try:
            good.append(json.loads(line))
        except json.JSONDecodeError:
            bad = True
    return good, bad


# A finished sweep's records may be archived beside it: ``records.jsonl.xz`` (xz -9e, what the
# committed sweeps use: 40% smaller than gzip -9 on a sweep's records) or ``records.jsonl.gz``.
ARCHIVES = ((".xz", lzma.decompress), (".gz", gzip.decompress))


def _archive(path: Path) -> tuple[Path, Callable[[bytes], bytes]] | None:
    """The archive of ``records.jsonl`` at ``path`` and its decompressor, or None."""
    for suffix, unpack in ARCHIVES:
        packed = path.with_name(path.name + suffix)
        if packed.is_file():
            return packed, unpack
    return None


def _records_text(path: Path) -> tuple[str, Path | None]:
    """The text of ``records.jsonl`` at ``path``, or of its archive (`ARCHIVES`: a committed
    sweep) when the file is absent ("" when neither is there), and the archive it came from."""
    if path.is_file():
        return path.read_text(), None
    archive = _archive(path)
    if archive is None:
        return "", None
    packed, unpack = archive
    return unpack(packed.read_bytes()).decode(), packed


def _read_records(path: Path, retry: Iterable[str] = ()) -> list[dict]:
    """The records of the models wholly on record in ``records.jsonl``, so that the others are
    computed again: a line a kill cut short is dropped, and so are the lines of a model with a
    query missing (a write cut short at a line's end) and of the models in ``retry`` that have a
    failed query; the file is rewritten without them, so nothing is on record twice. An archived
    ``records.jsonl.xz`` or ``.gz`` is unpacked in its place, so a sweep of more models extends it."""
    text, archived = _records_text(path)
    good, bad = _parse_records(text)
    views: dict[str, set] = {}
    for r in good:
        views.setdefault(r["model"], set()).add(r["view_set"])
    retry = set(retry)
    redo = {n for n, v in views.items() if v != set(range(VIEW_SETS))}
    redo |= {r["model"] for r in good if r["status"] != "ok" and r["model"] in retry}
    good = [r for r in good if r["model"] not in redo]
    if bad or archived is not None or redo:
        _replace_lines(path, good)
    if archived is not None:
        archived.unlink()
    return good


def _append(f, entries: list[dict]) -> None:
    """``entries`` one JSON line each at the end of the open file ``f``, in one write, flushed and
    synced: a kill leaves whole entries or a cut last line, which the readers drop."""
    f.write("".join(json.dumps(e) + "\n" for e in entries))
    f.flush()
    os.fsync(f.fileno())


def load_sweep(out: str | Path, models: Iterable[str] | None = None) -> tuple[list[dict], EvaluateConfig]:
    """A sweep folder's records and configuration: what `report`, `record_cross_test` and another
    ranking rule need to recompute or extend its statistics. The records are every whole line of
    ``records.jsonl`` in the order written (or of its archive, ``records.jsonl.xz`` or ``.gz``),
    of every model evaluated in the folder; ``models`` keeps only those (the ones a report covered:
    its ``configuration.models``). The folder is not changed."""
    out = Path(out)
    marker = out / MARKER
    if not marker.is_file():
        raise CgdbInputError(f"{out} is not a sweep's folder: it has no {MARKER}")
    try:
        config = EvaluateConfig(**{**EARLIER_DEFAULTS, **json.loads(marker.read_text())["config"]})
        text, _ = _records_text(out / "records.jsonl")  # "" for a sweep killed before its first model
    except (ValueError, KeyError, TypeError, EOFError, OSError) as exc:
        raise CgdbInputError(f"{out}: cannot read the sweep ({type(exc).__name__}: {exc})") from exc
    records, _ = _parse_records(text)
    if models is not None:
        keep = set(models)
        records = [r for r in records if r["model"] in keep]
    return records, config


def run(store: str, out: Path, config: EvaluateConfig, *, models: list[str] | None = None, limit: int | None = None,
        workers: int | None = None, scheduler: str | None = None, progress: bool = True,
        objects: str | None = None, retry_failed: bool = False, command: Sequence[str] | None = None) -> dict:
    """Evaluate ``models`` (default: every model, or every (len / limit)-th) of ``store`` into
    ``out``, resuming what a killed run left and reusing the models an earlier sweep with the
    same settings evaluated there; the report covers ``models`` only. Returns the report (also
    written to ``out/evaluate.json`` with ``out/evaluate.png``). ``objects``: a collection source
    (`collections.parse_source`) whose models are evaluated against the whole store instead
    (a store model of the same name is left out of matching). A model counts as done when all
    its 6 queries are on record; ``retry_failed`` evaluates again the models with a failed query
    (a worker lost to memory, a cluster's hiccup), their old records dropped. ``command``: the
    command line recorded with the run (``out/runs.jsonl``, beside the commit), None when called
    as a function."""
    db = _database(store)
    names = sweep_models(db, config, objects, models, limit)
    # The models are not part of the marker: a model's records depend only on the store, the
    # objects and the config, so a sweep of more models (a --limit run, then every model) in the
    # same folder reuses those already done.
    store = str(Path(store).resolve())  # what the workers open too, wherever a cluster runs them
    settings = {"store": store, "objects": objects, "config": asdict(config)}
    out = claim_out_dir(Path(out), settings)
    records = sweep(out, names, store, config, objects, workers=workers, scheduler=scheduler, progress=progress,
                    retry_failed=retry_failed, command=command)
    order = {n: i for i, n in enumerate(names)}
    records = sorted((r for r in records if r["model"] in order), key=lambda r: (order[r["model"]], r["view_set"]))
    rep = report(records, config)
    # The store's size travels with the figures (its path may not exist where they are read); a
    # store grown in place since some records were made is reported at its size now.
    rep["configuration"] = {**settings, "models": names, "store_models": len(db)}
    rep["versions"] = versions()
    rep["runs"] = _parse_records((out / RUNS).read_text())[0] if (out / RUNS).exists() else []
    (out / "evaluate.json").write_text(json.dumps(rep, indent=1))
    plot(rep, out / "evaluate.png", config.top)
    return rep


def sweep_models(db, config: EvaluateConfig, objects: str | None, models: list[str] | None,
                 limit: int | None) -> list[str]:
    """The models a sweep evaluates: ``models``, else every model of the store (or of the
    collection source ``objects``), every (len / ``limit``)-th when given; with the store
    checked to hold what the sweep needs, and an unknown model a CgdbInputError."""
    for step in ("views", "codebook"):
        if not db.has(step):
            raise CgdbInputError(f"{db.path} has no {step}: the sweep needs views, a codebook and grasps")
    db.require_hand(_hand(config.hand).name)
    if objects is None:
        known = list(db.names)
        for n in models or ():
            db.index(n)  # an unknown model is an error before anything runs
    else:
        from cgdb_mj.collections import parse_source

        known = parse_source(objects).names()
        unknown = sorted(set(models or ()) - set(known))
        if unknown:
            raise CgdbInputError(f"unknown model {unknown[0]!r} in {objects}")
    # Each model is left out of its own matching; an object from elsewhere may share a model's name.
    if config.k > len(db) - 1:
        raise CgdbInputError(f"--k {config.k}: a query is matched against the store's other models, "
                             f"{len(db) - 1} in {db.path}")
    names = list(dict.fromkeys(models)) if models else list(known)
    if limit is not None:
        if limit < 1:
            raise CgdbInputError(f"--limit {limit}: give a positive number of models")
        names = names[:: max(1, len(names) // limit)][:limit]
    return names


def claim_out_dir(out: Path, settings: dict) -> Path:
    """``out`` made (or found) as this sweep's folder and marked with its ``settings``: a file, a
    folder another command wrote, one that cannot be written, or one holding a sweep with other
    settings is a CgdbInputError, before anything is computed."""
    if out.exists() and not out.is_dir():
        raise CgdbInputError(f"--out {out} is a file: give a folder")
    if out.exists() and any(out.iterdir()) and not (out / MARKER).exists():
        raise CgdbInputError(f"{out} is a folder this command did not make: give a new or empty --out")
    try:
        out.mkdir(parents=True, exist_ok=True)
        probe = out / ".cgdb_mj-can-write"
        probe.write_text("")
        probe.unlink()
    except OSError as exc:
        raise CgdbInputError(f"cannot write --out {out}: {exc.strerror or exc}") from exc
    marker = out / MARKER
    if marker.exists():
        held = json.loads(marker.read_text() or "{}")
        held.pop("models", None)  # a marker written before sweeps could grow
        try:
            held["config"] = asdict(EvaluateConfig(**{**EARLIER_DEFAULTS, **held.get("config", {})}))
        except (TypeError, CgdbInputError):
            held["config"] = None  # settings this version cannot read: not the same sweep
        if _identity(held) != _identity(settings):
            raise CgdbInputError(f"{out} holds a sweep with other settings ({marker}): give another --out")
    marker.write_text(json.dumps(settings))
    return out


# Models a local worker evaluates before the next go to a fresh pool: a worker grew by about
# 140 MB per PSB model (its model cache, up to its bound, and freed memory the heap kept; see
# `parallel.release_freed_memory`), and two of them exhausted 24 GB after 85 models each; 40
# keeps one under about 6 GB and runs the default database's 69 models in one pool.
MODELS_PER_WORKER = 40


def sweep(out: Path, names: list[str], store: str, config: EvaluateConfig, objects: str | None, *,
          workers: int | None, scheduler: str | None, progress: bool, retry_failed: bool,
          command: Sequence[str] | None = None) -> list[dict]:
    """Every record of ``names`` in ``out/records.jsonl``: those on record read back (`_read_records`;
    with ``retry_failed``, a model with a failed query evaluated again), the others computed by
    ``workers`` local processes or the cluster at ``scheduler`` (`evaluate_model`), each model's
    records appended as it finishes; a model whose worker died is recorded as failed. A run that
    computed models has its line in ``out/runs.jsonl``, with ``command`` and the commit, rewritten as
    each model is written (`_replace_lines`)."""
    from tqdm import tqdm

    from cgdb_mj.parallel import available_cores, isolate_crashes, run_tasks

    path = out / "records.jsonl"
    records = _read_records(path, retry=names if retry_failed else ())
    done = {r["model"] for r in records}
    pending = [n for n in names if n not in done]
    workers = workers or max(1, available_cores())
    bar = tqdm(total=len(names), initial=len(names) - len(pending), desc="evaluate", unit="model", disable=not progress)
    if pending:
        started, t_start, n_before = time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()), time.perf_counter(), len(records)
        earlier = _parse_records((out / RUNS).read_text())[0] if (out / RUNS).exists() else []
        computed: set[str] = set()
        commit = source_commit()  # once: two git calls, and the checkout a run started from

        def log_run(ended: bool) -> None:
            _replace_lines(out / RUNS, [*earlier, {
                "started": started, "wall_seconds": round(time.perf_counter() - t_start, 1),
                "models_computed": len(computed), "models_reused": len(names) - len(pending), "ended": ended,
                "workers": None if scheduler else workers, "scheduler": scheduler,
                "reference_mj_collision_us": _median_reference(records[n_before:]),
                "command": list(command) if command is not None else None, "cgdb_mj_commit": commit}])

        with open(path, "a") as f:
            def write(name: str, recs: list[dict]) -> None:
                _append(f, recs)  # one write per model: a kill leaves whole models or a cut line
                records.extend(recs)
                computed.add(name)
                log_run(ended=False)
                bar.update(1)

            def failed(name: str, reason: str) -> list[dict]:
                return [{"model": name, "view_set": v, "status": "error", "reason": reason} for v in range(VIEW_SETS)]

            def run_batch(batch: list[str], n: int) -> list[str]:
                broken = run_tasks([(name, evaluate_model, (store, name, config, objects)) for name in batch], n,
                                   scheduler, write, lambda name, exc: write(name, failed(name, f"{type(exc).__name__}: {exc}")),
                                   tasks_per_worker=MODELS_PER_WORKER)
                return [name for name in batch if name in broken]

            isolate_crashes(pending, run_batch, workers, lambda name: write(name, failed(
                name, "its worker died while evaluating it (a crash in native code, or killed)")))
        log_run(ended=True)
    bar.close()
    return records


def _replace_lines(path: Path, entries: list[dict]) -> None:
    """The JSON-lines file at ``path`` replaced whole by ``entries``, one line each, through a
    temporary file renamed over it: a kill leaves the old file or the new one (so a killed run's
    line in runs.jsonl says how far it got)."""
    tmp = path.with_suffix(".tmp")
    with open(tmp, "w") as f:
        _append(f, entries)
    os.replace(tmp, path)


def _median_reference(records: list[dict]) -> float | None:
    """Median same-run mj_collision reference (µs) of ``records``' queries, None when none has one."""
    refs = [r["mj_collision_us"] for r in records if r.get("mj_collision_us") is not None]
    return float(np.median(refs)) if refs else None


def _identity(settings: dict) -> dict:
    """What a folder's records depend on: its settings but how deep the dynamic judging went
    (``judge_all``), which changes no figure; each record's nulls say what was not simulated."""
    config = {k: v for k, v in (settings.get("config") or {}).items() if k != "judge_all"}
    return {**settings, "config": config}


def main(argv: list[str] | None = None) -> int:
    from cgdb_mj.cli import HelpFormatter
    from cgdb_mj.demo import DEFAULT_DATABASE

    ap = argparse.ArgumentParser(prog="python -m cgdb_mj.evaluate", description=__doc__.splitlines()[0],
                                 formatter_class=HelpFormatter)
    ap.add_argument("--db", default=str(DEFAULT_DATABASE), help="the store whose scale-1.0 models are evaluated")
    ap.add_argument("--objects", default=None, metavar="SOURCE",
                    help="evaluate the models of this collection source (folder:PATH[:metric], ycb, psb:PATH, "
                         "primitives:N) against the whole store instead of the store's own models")
    ap.add_argument("--out", required=True, type=Path, help="folder for records.jsonl, evaluate.json, evaluate.png")
    ap.add_argument("--workers", type=int, default=None, help="local processes (default: every core)")
    ap.add_argument("--scheduler", default=None, help="a Dask distributed scheduler address instead of local processes")
    ap.add_argument("--limit", type=int, default=None, help="evaluate only about this many models, evenly spaced")
    ap.add_argument("--models", nargs="+", default=None, help="evaluate these models only")
    ap.add_argument("--hand", default=EvaluateConfig.hand, help="the hand whose stored grasps are planned with, "
                    "cross-tested and judged (cgdb_mj.hands.names(), or a hand description .toml file)")
    ap.add_argument("--k", type=int, default=3, help="nearest neighbours")
    ap.add_argument("--top", type=int, default=5, help="candidates of each order simulated dynamically")
    ap.add_argument("--sensor", default="clean", choices=SENSORS,
                    help="the database's views of a Cap_π (the paper's), noisy simulated scans from them, or a "
                         "robot's: --views noisy images from nearby viewpoints on a random side")
    ap.add_argument("--views", type=int, default=EvaluateConfig.views, help="depth images of a --sensor robot scan")
    ap.add_argument("--frame", default=EvaluateConfig.frame, choices=FRAMES,
                    help="each scan in a seeded random sensor frame, or in the object's own frame")
    ap.add_argument("--keep-family", action="store_true",
                    help="match against the query's YCB family too (the other 065-* cups of a cup); by default only "
                         "the query itself and its family are left out")
    ap.add_argument("--hull-baseline", type=int, default=0, metavar="N",
                    help="also judge the model-free baseline: the grasp planner with N candidates on the scan's own "
                         "convex hull, no database (0: none)")
    ap.add_argument("--seed", type=int, default=0, help="seed of the random order, the scans and their frames")
    ap.add_argument("--no-dynamic", action="store_true", help="judge statically only (the planner's own dynamic check is --verify)")
    ap.add_argument("--judge-all", action="store_true",
                    help="close every candidate statically and simulate every candidate of each order's top "
                         "dynamically, not only each order's up to its first success (same figures, fuller records "
                         "for a ranking study, about twice the judging time)")
    ap.add_argument("--clearance", type=float, default=EvaluateConfig.clearance, metavar="METRES",
                    help="the planner's back-off of pre-grasps in the scan (0: as transferred)")
    ap.add_argument("--verify", type=int, default=EvaluateConfig.verify, metavar="N",
                    help="the planner's dynamic check of up to N best-ranked candidates (0: the paper's rank)")
    ap.add_argument("--no-verify-scan", action="store_true",
                    help="in that check, do not first test each candidate on the scan's own convex hull")
    ap.add_argument("--screen", type=int, default=EvaluateConfig.screen, metavar="N",
                    help="the scan's hull may test up to N best-ranked candidates for that check")
    ap.add_argument("--reach", type=int, default=EvaluateConfig.reach, metavar="N",
                    help="the planner may try up to N more models in place of neighbours that do not fit the scan")
    ap.add_argument("--retry-failed", action="store_true",
                    help="evaluate again the models of this folder with a failed query (their old records dropped)")
    ap.add_argument("--version", action="version", version=f"%(prog)s {__import__('cgdb_mj').__version__}")
    args = ap.parse_args(argv)
    try:
        if args.workers is not None and args.workers < 1:
            raise CgdbInputError(f"--workers {args.workers}: give at least 1")
        config = EvaluateConfig(k=args.k, top=args.top, sensor=args.sensor, seed=args.seed, dynamic=not args.no_dynamic,
                                clearance=args.clearance, judge_all=args.judge_all, verify=args.verify,
                                verify_scan=not args.no_verify_scan, screen=args.screen, reach=args.reach,
                                hand=args.hand, views=args.views, frame=args.frame, keep_family=args.keep_family,
                                hull_baseline=args.hull_baseline)
        rep = run(args.db, args.out, config, models=args.models, limit=args.limit, workers=args.workers, scheduler=args.scheduler,
                  objects=args.objects, retry_failed=args.retry_failed,
                  command=["python -m cgdb_mj.evaluate", *(sys.argv[1:] if argv is None else argv)])
    except CgdbInputError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    for analysis, table in rep["success"].items():
        if not table["cross_test"]["mean"]:
            continue
        print(f"{analysis:20s} cross-test " + " ".join(f"{x:.3f}" for x in table["cross_test"]["mean"])
              + f"  | own-ε {table['own_epsilon']['mean'][-1]:.3f} random {table['random']['mean'][-1]:.3f} oracle {table['oracle']['mean'][0]:.3f}"
              + (f" scan's hull {table[HULL]['mean'][-1]:.3f}" if HULL in table else ""))
    t = rep["seconds_per_query"]
    if t["median"] is not None:
        hull = f", the scan's hull {t['scan_hull_median']:.2f} s" if t["scan_hull_median"] is not None else ""
        print(f"{t['median']:.1f} s per query (median; planning {t['plan_median']:.2f} s{hull}), {t['total'] / 3600:.2f} h "
              f"in all; same-run reference: one mj_collision {t['reference_mj_collision_us']:.1f} µs")
    if "dynamic_simulations" in rep:
        d = rep["dynamic_simulations"]
        print(f"dynamic simulations: {d['paper']} (paper's protocol) and {d['squeeze']} (squeeze) of the "
              f"{d['candidates']} candidates in some order's top")
    if rep["errors"]:
        reason, count = Counter(e["reason"] for e in rep["errors"]).most_common(1)[0]
        print(f"most common reason a query failed ({count}): {reason}")
    print(f"{rep['models']} models, {rep['queries_failed']} of {rep['queries']} queries failed; wrote {args.out / 'evaluate.json'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
