"""The stochastic grasp planner that fills the database: 5-15 distinct form-closure grasps per object.

The CGDB annotated every model and scale with 5-15 form-closure grasps from GraspIt!'s EigenGrasp
planner (the paper's ref. [13]); this is our MuJoCo stand-in: a seeded sampler with local refinement,
every candidate checked by closing the hand (``static_grasp``) and scoring ε.

A candidate is a point of the search space

- the palm orientation: approach direction (palm +z, pointing into the object) and roll about it;
- the approach line: it passes ``offset`` from the centre of mass, perpendicular to the approach;
- the stand-off: after the palm has moved along the line to the first touch (GraspIt!'s
  approachToContact), it backs off by 0-3 cm, from where the fingers close;
- the pre-grasp hand posture, the hand's own search space (``Hand.random_posture``): for the
  Barrett the eigengrasp span, spread (EG1) and a common closure of the three fingers (EG2), the
  fingers at most slightly closed; for a gripper its opening.

The search first samples the space at random (approach direction uniform on the sphere, roll and
spread uniform, offset uniform in a disc; for a parallel jaw, ``Hand.search`` "antipodal", the jaws'
closing line along the normal of a random surface point instead, the approach random across it), then mixes further random samples with perturbations of
the best distinct grasps found so far: a small tilt of the approach and roll, a shift of the line,
stand-off and posture changes (``Hand.perturb_posture``). The result is a selection from all the form-closure
candidates found that is both good and spread over the object (refinement alone would fill all 15
places with variants of the single best approach): in ε order, a grasp is kept unless it duplicates
one already kept, or its neighbourhood (``neighbour_distance`` 3 cm and ``neighbour_angle`` 45 deg)
already holds a kept grasp; while places remain, a second grasp per neighbourhood is allowed, then
a third, and so on. The kept grasps are reported best ε first.

Two grasps duplicate each other when their palms *at touch* (the pre-grasp moved forward by its
stand-off, i.e. the pose approachToContact found) are within ``min_position_distance`` (1 cm)
AND their orientations within ``min_angle_distance`` (15 deg): no two kept grasps do. Measuring at
touch rather than at the pre-grasp means that stand-off variations of one approach count as one.

What is kept per grasp is the pre-grasp: palm pose in the object frame and the open DOFs ("pure"
grasp information untainted by contact, paper Sec. III), plus the final DOFs, ε, GWS volume and
contact count of closing from it. Same object, hand and config (seed included) give the same
result, unless ``max_seconds`` stops the search (then ``stopped_by`` says so).
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable
from dataclasses import dataclass, field, replace

import numpy as np
from scipy.spatial import ConvexHull, QhullError

from cgdb_mj.errors import CgdbInputError
from cgdb_mj.grasping import DEFAULT_MU, GraspResult, approach_to_contact, static_grasp, static_scene
from cgdb_mj.hands.base import Hand
from cgdb_mj.objects import ObjectModel

log = logging.getLogger(__name__)

# A parallel jaw's closing line passes at least this far (m) inside the sampled surface point.
ANTIPODAL_DEPTH = 0.003
# Approach step (m): every hand link is at least 19 mm thick, so a 10 mm step cannot carry one
# across a wall of the object unseen; half approachToContact's default, for half the steps.
_APPROACH_STEP = 0.01


@dataclass(frozen=True)
class PlannerConfig:
    """The planner's knobs; lengths in metres, angles in radians.

    Budget: at most ``max_candidates`` candidates (each one approach + one ``static_grasp``),
    and, when set, ``max_seconds`` of wall-clock time (a time limit makes the result depend on the
    machine's speed, so it is off by default). The search ends sooner once ``max_grasps`` distinct
    grasps are kept and the last ``plateau`` candidates have neither added a grasp nor raised the
    kept grasps' total ε by more than ``plateau_gain`` (relative), or when ``give_up_after``
    candidates gave no form closure at all. A hand may raise ``max_candidates`` and
    ``give_up_after`` (`for_hand`: `Hand.max_candidates`, `Hand.give_up_after`).

    Result: up to ``max_grasps`` grasps; fewer than ``min_wanted`` is reported in ``reason``.
    Distinctness (``min_position_distance``, ``min_angle_distance``) and spread
    (``neighbour_distance``, ``neighbour_angle``) as in the module docstring.

    Search space: stand-off in ``standoff_range``; the Barrett's pre-grasp finger closure (EG2) in
    [0, ``max_pregrasp_closure``] rad (other hands' postures come with the hand); the approach line passes within ``offset_fraction`` x the
    object's max radius of its centre of mass. The first ``explore_candidates`` are random, later
    ones random with probability ``explore_share``, else perturbations of a kept grasp by normal
    steps of ``tilt_sigma`` (approach), ``roll_sigma``, ``offset_sigma`` (line shift),
    ``standoff_sigma``, and the Barrett's ``spread_sigma`` and ``closure_sigma``.

    Objects are not searched when they cannot fit the hand: smaller than ``min_object_size``
    (largest bounding-box extent), or larger than the open hand in every way (each convex part
    wider, in its narrowest direction, than ``max_part_width``; the Barrett's open fingertips are
    32 cm apart; a hand may narrow it, `Hand.max_part_width`). ``mu`` is the friction coefficient for ε; ``seed`` seeds the search.
    """

    max_candidates: int = 1000
    max_seconds: float | None = None
    max_grasps: int = 15
    min_wanted: int = 5
    min_position_distance: float = 0.01
    min_angle_distance: float = float(np.deg2rad(15.0))
    neighbour_distance: float = 0.03
    neighbour_angle: float = float(np.deg2rad(45.0))
    standoff_range: tuple[float, float] = (0.0, 0.03)
    max_pregrasp_closure: float = 0.5
    offset_fraction: float = 0.5
    explore_candidates: int = 100
    explore_share: float = 0.3
    give_up_after: int = 300
    plateau: int = 300
    plateau_gain: float = 0.02
    tilt_sigma: float = float(np.deg2rad(10.0))
    roll_sigma: float = float(np.deg2rad(20.0))
    offset_sigma: float = 0.005
    standoff_sigma: float = 0.006
    spread_sigma: float = 0.25
    closure_sigma: float = 0.1
    min_object_size: float = 0.01
    max_part_width: float = 0.30
    mu: float = DEFAULT_MU
    seed: int = 0

    def __post_init__(self) -> None:
        # Types first, so that a None or a string is named, not a TypeError from a comparison.
        counts = ("max_candidates", "max_grasps", "min_wanted", "explore_candidates", "give_up_after", "plateau",
                  "seed")
        for name, f in self.__dataclass_fields__.items():
            v = getattr(self, name)
            if name == "standoff_range":
                ok = isinstance(v, (tuple, list)) and len(v) == 2 and all(_real(x) for x in v)
            elif name == "max_seconds":
                ok = v is None or _real(v)
            elif name in counts:
                ok = isinstance(v, (int, np.integer)) and not isinstance(v, bool)
            else:
                ok = _real(v)
            if not ok:
                what = "a whole number" if name in counts else "a finite number" + (" or None" if name == "max_seconds" else "")
                raise CgdbInputError(f"PlannerConfig.{name} must be {what}, got {v!r}")
        positive = ("max_candidates", "max_grasps", "min_position_distance", "min_angle_distance",
                    "neighbour_distance", "neighbour_angle",
                    "explore_candidates", "give_up_after", "plateau", "mu")
        for name in positive:
            if not getattr(self, name) > 0:
                raise CgdbInputError(f"PlannerConfig.{name} must be > 0, got {getattr(self, name)!r}")
        non_negative = ("tilt_sigma", "roll_sigma", "offset_sigma", "standoff_sigma", "spread_sigma",
                        "closure_sigma", "offset_fraction", "plateau_gain", "min_object_size", "max_part_width")
        for name in non_negative:
            if not getattr(self, name) >= 0:
                raise CgdbInputError(f"PlannerConfig.{name} must be >= 0, got {getattr(self, name)!r}")
        if not 0 <= self.min_wanted <= self.max_grasps:
            raise CgdbInputError(
                f"PlannerConfig.min_wanted must be within [0, max_grasps={self.max_grasps}], got {self.min_wanted!r}")
        lo, hi = self.standoff_range
        if not 0 <= lo <= hi:
            raise CgdbInputError(
                f"PlannerConfig.standoff_range must be (lo, hi) with 0 <= lo <= hi, got {self.standoff_range!r}")
        if not 0 <= self.max_pregrasp_closure <= _BARRETT_CLOSURE_LIMIT:
            raise CgdbInputError(f"PlannerConfig.max_pregrasp_closure must be within [0, {_BARRETT_CLOSURE_LIMIT:.3f}] "
                                 f"rad, got {self.max_pregrasp_closure!r}")
        if not 0 <= self.explore_share <= 1:
            raise CgdbInputError(f"PlannerConfig.explore_share must be within [0, 1], got {self.explore_share!r}")
        if self.max_seconds is not None and not self.max_seconds > 0:
            raise CgdbInputError(f"PlannerConfig.max_seconds must be > 0 or None, got {self.max_seconds!r}")


_BARRETT_CLOSURE_LIMIT = float(np.deg2rad(140.0))  # a Barrett finger DOF's upper limit


def _real(v) -> bool:
    """A finite int or float (not a bool)."""
    return isinstance(v, (int, float, np.integer, np.floating)) and not isinstance(v, bool) and bool(np.isfinite(v))


@dataclass(frozen=True, eq=False)
class PlannedGrasps:
    """The distinct form-closure grasps planned for one object (at one scale), best ε first.

    Arrays (n = ``n_grasps`` <= ``config.max_grasps``, read-only), object frame:
    ``T_object_palm`` (n, 4, 4) pre-grasp palm poses; ``pregrasp_dofs`` and ``dofs`` (n, n_dofs)
    the DOFs before and after closing; ``standoff`` (n,) m the pre-grasp's distance back from
    touch along the approach; ``epsilon`` (n,) Ferrari-Canny ε (> 0); ``volume`` (n,) GWS volume;
    ``n_contacts`` (n,) int.

    ``reason`` is empty when at least ``config.min_wanted`` grasps were found, else why not (object
    too small or too large for the hand, no or too few form closures within the budget).
    ``stopped_by`` is what ended the search: "size", "plateau", "no_closure", "max_candidates" or
    "max_seconds". ``candidates`` counts the candidates tried (approaches that met nothing
    included), ``closures`` those that gave form closure, ``grasps_tried`` the ``static_grasp`` calls,
    ``refused`` the closures that `plan_grasps`'s ``keep`` check turned down. ``config`` is the
    one the search ran: the caller's with the hand's raises (`for_hand`).
    """

    object_name: str
    scale: float
    T_object_palm: np.ndarray = field(repr=False)
    pregrasp_dofs: np.ndarray = field(repr=False)
    dofs: np.ndarray = field(repr=False)
    standoff: np.ndarray = field(repr=False)
    epsilon: np.ndarray
    volume: np.ndarray = field(repr=False)
    n_contacts: np.ndarray = field(repr=False)
    reason: str
    stopped_by: str
    candidates: int
    grasps_tried: int
    closures: int
    seconds: float
    config: PlannerConfig = field(repr=False)
    refused: int = 0

    @property
    def n_grasps(self) -> int:
        return len(self.epsilon)

    def __len__(self) -> int:
        return self.n_grasps

    def pose_distances(self) -> tuple[np.ndarray, np.ndarray]:
        """Pairwise (n, n) distances of the grasps' palms at touch: positions (m) and orientations (rad)."""
        return pose_distances(self.T_object_palm, self.standoff)


def pose_distances(T_object_palm: np.ndarray, standoff: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Pairwise distances of pre-grasps (n, 4, 4) with stand-offs (n,) m, measured at touch (each
    palm moved forward by its stand-off along its approach, palm +z): positions (n, n) m and
    rotation angles (n, n) rad."""
    T = np.asarray(T_object_palm, dtype=float)
    p = touch_positions(T, np.asarray(standoff, dtype=float))
    d_pos = np.linalg.norm(p[:, None] - p[None], axis=-1)
    trace = np.einsum("aij,bij->ab", T[:, :3, :3], T[:, :3, :3])  # trace(Ra^T Rb)
    return d_pos, np.arccos(np.clip((trace - 1.0) / 2.0, -1.0, 1.0))


def touch_positions(T_object_palm: np.ndarray, standoff: np.ndarray) -> np.ndarray:
    """Palm positions (n, 3) m at touch: pre-grasp positions moved ``standoff`` (n,) along palm +z."""
    return T_object_palm[:, :3, 3] + standoff[:, None] * T_object_palm[:, :3, 2]


# Grasps a ``keep`` check is asked about per object, unless the hand asks for more (`Hand.held_checks`).
HELD_CHECKS = 60


def for_hand(hand: Hand, config: PlannerConfig) -> PlannerConfig:
    """``config`` as the planner runs it with ``hand``: its candidate budget and its patience
    raised to the hand's own (`Hand.max_candidates`, `Hand.give_up_after`) where those are more."""
    return replace(config, max_candidates=max(config.max_candidates, hand.max_candidates),
                   give_up_after=max(config.give_up_after, hand.give_up_after))


def held_checks(hand: Hand, max_checks: int = HELD_CHECKS) -> int:
    """The ``keep`` checks per object with ``hand``: ``max_checks``, or `Hand.held_checks` when more."""
    return max(max_checks, hand.held_checks)


def raised_search(hand: Hand, config: PlannerConfig) -> dict:
    """The search settings (`hands.base.SEARCH_SETTINGS`) in which ``hand`` took the place of
    ``config`` (and of `HELD_CHECKS`), with the values the planner ran: what a store records beside
    the hand's grasps; empty when ``config`` decided. Held checks count only for a hand whose
    grasps must hold (`Hand.grasps_must_hold`): no other is checked."""
    run = for_hand(hand, config)
    raised = {k: getattr(run, k) for k in ("give_up_after", "max_candidates") if getattr(run, k) != getattr(config, k)}
    if hand.grasps_must_hold and held_checks(hand) != HELD_CHECKS:
        raised["held_checks"] = held_checks(hand)
    return raised


def plan_grasps(hand: Hand, obj: ObjectModel, config: PlannerConfig = PlannerConfig(),
                keep: Callable[[GraspResult], bool] | None = None, max_checks: int = HELD_CHECKS) -> PlannedGrasps:
    """Search ``obj`` for up to ``config.max_grasps`` distinct form-closure grasps with ``hand``,
    with the hand's budget and patience where they exceed ``config``'s (`for_hand`).

    ``keep``, when given, is a further check of a closed grasp (the build's dynamic check,
    `build.held_check`): the final selection takes, in its own order, only grasps it passes,
    asking it about at most ``max_checks`` of them (`held_checks`: the hand's, when more), so that an object with many closures and
    few that pass costs a bounded number of checks. The search itself, and so its end, does not
    depend on ``keep``. Never raises for an object the hand cannot grasp: the result then holds
    fewer grasps (maybe none) and says why in ``reason``. Deterministic for a config and a
    deterministic ``keep`` (see the module docstring).
    """
    t0 = time.perf_counter()
    config = for_hand(hand, config)
    too = _size_problem(hand, obj, config)
    if too:
        log.info("%s: not searched: %s", obj.name, too)
        return _result(hand, obj, config, _Archive(0), [], too, "size", 0, 0, time.perf_counter() - t0)

    search = _Search(hand, obj, config)
    rng = np.random.default_rng(config.seed)
    archive = _Archive(config.max_candidates)
    selected: list[int] = []
    candidates = last_change = n_at_change = 0
    score_at_change = 0.0
    stopped_by = "max_candidates"
    while candidates < config.max_candidates:
        if config.max_seconds is not None and time.perf_counter() - t0 >= config.max_seconds:
            stopped_by = "max_seconds"
            break
        if archive.n == 0 and candidates >= config.give_up_after:
            stopped_by = "no_closure"
            break
        if len(selected) == config.max_grasps and candidates - last_change >= config.plateau:
            stopped_by = "plateau"
            break
        if not selected or candidates < config.explore_candidates or rng.random() < config.explore_share:
            cand = search.random_candidate(rng)
        else:
            cand = search.perturb(archive.candidates[selected[rng.integers(len(selected))]], rng)
        candidates += 1
        result = search.evaluate(cand)
        if result is None or not result.form_closure:
            continue
        archive.add(cand, result, config)
        selected = archive.select(config.max_grasps)
        score = float(archive.epsilon[selected].sum())
        if len(selected) > n_at_change or score > (1.0 + config.plateau_gain) * score_at_change:
            last_change, n_at_change, score_at_change = candidates, len(selected), score
    refused = 0
    if keep is not None:
        selected, refused = archive.select_kept(config.max_grasps, keep, held_checks(hand, max_checks))
    reason = _shortfall_reason(len(selected), archive.n, candidates, stopped_by, config, refused)
    seconds = time.perf_counter() - t0
    log.info("%s: %d grasps from %d candidates (%d closures, %d refused) in %.1f s, stopped by %s",
             obj.name, len(selected), candidates, archive.n, refused, seconds, stopped_by)
    return _result(hand, obj, config, archive, selected, reason, stopped_by, candidates, search.grasps_tried, seconds,
                   refused)


@dataclass(frozen=True)
class _Candidate:
    """A point of the search space: palm rotation (3, 3) (columns x, y, approach), a point (3,) of
    the approach line, stand-off (m) and the hand's pre-grasp posture (`Hand.random_posture`)."""

    R: np.ndarray
    line_point: np.ndarray
    standoff: float
    posture: tuple[float, ...]


class _Search:
    """Samples, perturbs and evaluates candidates on one object."""

    def __init__(self, hand: Hand, obj: ObjectModel, config: PlannerConfig):
        self.hand, self.obj, self.config = hand, obj, config
        self.scene = static_scene(hand, obj)
        # What MuJoCo collides with: the convex parts' vertices.
        self.vertices = np.concatenate([v for v, _ in obj.parts])
        self.footprint = hand.footprint()
        self._face_cdf: np.ndarray | None = None  # the mesh's faces by area, for antipodal sampling
        self.max_offset = config.offset_fraction * obj.max_radius
        self.grasps_tried = 0

    def random_candidate(self, rng: np.random.Generator) -> _Candidate:
        if self.hand.search == "antipodal":
            return self.antipodal_candidate(rng)
        c = self.config
        approach = _unit(rng.normal(size=3))
        x = _unit(np.cross(approach, rng.normal(size=3)))
        R = np.column_stack([x, np.cross(approach, x), approach])
        r, phi = self.max_offset * np.sqrt(rng.random()), rng.uniform(0.0, 2 * np.pi)
        line_point = self.obj.center_of_mass + r * (np.cos(phi) * R[:, 0] + np.sin(phi) * R[:, 1])
        return _Candidate(R, line_point, rng.uniform(*c.standoff_range), self.hand.random_posture(rng, c))

    def antipodal_candidate(self, rng: np.random.Generator) -> _Candidate:
        """A parallel jaw's candidate: the jaws close (palm +y) along the normal of a random surface
        point (area-weighted over the mesh), through a point inside it: ``ANTIPODAL_DEPTH`` deep
        (a thin wall, a handle) or, as often, uniformly up to half the jaws' opening (a thicker
        part, centred), so that one jaw meets that face square on and the other the far side; the
        approach is random across the normal."""
        c = self.config
        mesh = self.obj.mesh
        if self._face_cdf is None:
            self._face_cdf = np.cumsum(mesh.area_faces) / mesh.area
        f = min(int(np.searchsorted(self._face_cdf, rng.random())), len(mesh.faces) - 1)
        a, b = rng.random(2)
        if a + b > 1.0:
            a, b = 1.0 - a, 1.0 - b
        tri = mesh.triangles[f]
        point = tri[0] + a * (tri[1] - tri[0]) + b * (tri[2] - tri[0])
        normal = mesh.face_normals[f]
        approach = _unit(np.cross(normal, rng.normal(size=3)))
        R = np.column_stack([np.cross(normal, approach), normal, approach])
        half = max(ANTIPODAL_DEPTH, min(self.hand.max_part_width, c.max_part_width) / 2)
        depth = ANTIPODAL_DEPTH if rng.random() < 0.5 else rng.uniform(ANTIPODAL_DEPTH, half)
        return _Candidate(R, point - depth * normal, rng.uniform(*c.standoff_range), self.hand.random_posture(rng, c))

    def perturb(self, parent: _Candidate, rng: np.random.Generator) -> _Candidate:
        c = self.config
        tilt = parent.R[:, :2] @ rng.normal(scale=c.tilt_sigma, size=2)  # about an axis across the approach
        R = _rotation(tilt) @ parent.R @ _rotation(np.array([0.0, 0.0, rng.normal(scale=c.roll_sigma)]))
        R = _orthonormal(R)
        shift = R[:, :2] @ rng.normal(scale=c.offset_sigma, size=2)
        lo, hi = c.standoff_range
        return _Candidate(
            R, parent.line_point + shift,
            float(np.clip(parent.standoff + rng.normal(scale=c.standoff_sigma), lo, hi)),
            self.hand.perturb_posture(parent.posture, rng, c),
        )

    def evaluate(self, cand: _Candidate) -> GraspResult | None:
        """Approach to touch, back off by the stand-off, close: the grasp, or None when the
        approach line meets nothing under the hand."""
        dofs = self.hand.dofs_from_posture(cand.posture)
        approach = cand.R[:, 2]
        # Start just above everything under the hand's footprint, so the approach takes few steps.
        rel = self.vertices - cand.line_point
        along = rel @ approach
        across = np.linalg.norm(rel - along[:, None] * approach, axis=1)
        under = across < self.footprint
        if not under.any():
            return None
        reach = self.hand.reach(dofs)
        height = reach - float(along[under].min())  # start height above the line point, against the approach
        T = np.eye(4)
        T[:3, :3] = cand.R
        T[:3, 3] = cand.line_point - height * approach
        travel = height + float(along[under].max())
        touch = approach_to_contact(self.hand, self.obj, T, dofs, max_travel=travel, step=_APPROACH_STEP,
                                    scene=self.scene)
        if touch is None:
            return None
        touch[:3, 3] -= cand.standoff * approach
        self.grasps_tried += 1
        return static_grasp(self.hand, self.obj, touch, dofs, mu=self.config.mu, scene=self.scene)


class _Archive:
    """Every form-closure candidate found: touch positions and orientations in arrays that grow
    as candidates come (memory linear in the closures found; which grasps duplicate or neighbour
    which is worked out for the few grasps `select` takes, not kept as n x n matrices)."""

    def __init__(self, capacity: int):
        capacity = max(1, min(int(capacity), 1024))  # grown by doubling when full
        self.n = 0
        self.touch = np.empty((capacity, 3))
        self.R = np.empty((capacity, 3, 3))
        self.epsilon = np.empty(capacity)
        self.candidates: list[_Candidate] = []
        self.results: list[GraspResult] = []
        self._config: PlannerConfig | None = None

    def add(self, cand: _Candidate, result: GraspResult, config: PlannerConfig) -> None:
        i = self.n
        if i == len(self.epsilon):
            self.touch, self.R, self.epsilon = (np.concatenate([a, np.empty_like(a)])
                                                for a in (self.touch, self.R, self.epsilon))
        T = result.T_object_palm
        self.touch[i] = touch_positions(T[None], np.array([cand.standoff]))[0]
        self.R[i] = T[:3, :3]
        self.epsilon[i] = result.epsilon
        self._config = config
        self.candidates.append(cand)
        self.results.append(result)
        self.n += 1

    def _close(self, i: int, distance: float, angle: float) -> np.ndarray:
        """(n,) bool: the grasps within ``distance`` m of grasp i's touch position and ``angle``
        rad of its orientation (grasp i itself included)."""
        n = self.n
        dist = np.linalg.norm(self.touch[:n] - self.touch[i], axis=1)
        trace = np.einsum("aij,ij->a", self.R[:n], self.R[i])  # 1 + 2 cos(angle between them)
        close = (dist < distance) & (trace > 1.0 + 2.0 * np.cos(angle))
        close[i] = True
        return close

    def select(self, k: int) -> list[int]:
        """Up to ``k`` mutually distinct grasps spread over the object, as indices, best ε first.

        In ε order (ties: found first), a grasp is taken unless it duplicates one already taken
        or has ``cap`` taken grasps in its neighbourhood; ``cap`` starts at 1 (one grasp per
        neighbourhood) and grows while fewer than ``k`` are taken, so the best of every region
        comes before the second best of any."""
        return self.select_kept(k)[0]

    def select_kept(self, k: int, keep: Callable[[GraspResult], bool] | None = None,
                    max_checks: int = 0) -> tuple[list[int], int]:
        """`select` among the grasps ``keep`` passes: each grasp `select` would take next is
        checked first, and one refused is passed over as if never found (it neither blocks its
        duplicates nor crowds its neighbourhood); after ``max_checks`` checks nothing more is
        taken. The indices and the number refused."""
        n = self.n
        eps = self.epsilon[:n]
        free = np.ones(n, bool)
        crowd = np.zeros(n, int)  # taken grasps in each grasp's neighbourhood
        out: list[int] = []
        cap, checks, refused = 1, 0, 0
        while len(out) < k and free.any():
            ok = np.flatnonzero(free & (crowd < cap))
            if not len(ok):
                cap += 1
                continue
            i = int(ok[np.argmax(eps[ok])])
            if keep is not None:
                if checks == max_checks:
                    break
                checks += 1
                if not keep(self.results[i]):
                    free[i] = False
                    refused += 1
                    continue
            out.append(i)
            config = self._config
            free &= ~self._close(i, config.min_position_distance, config.min_angle_distance)
            crowd += self._close(i, config.neighbour_distance, config.neighbour_angle)
        return sorted(out, key=lambda i: (-eps[i], i)), refused


def _size_problem(hand: Hand, obj: ObjectModel, config: PlannerConfig) -> str:
    """Why the hand cannot grasp ``obj`` at all, or "" when it may."""
    size = float(np.max(obj.extents))
    if size < config.min_object_size:
        return (f"too small for the hand: {size * 1000:.1f} mm across, below the "
                f"{config.min_object_size * 1000:.0f} mm the closed fingers can hold")
    widths = [_min_width(v) for v, _ in obj.parts]
    span = min(config.max_part_width, hand.max_part_width)
    if min(widths) > span:
        return (f"too large for the hand: every convex part is at least {min(widths) * 100:.1f} cm wide, "
                f"more than the {span * 100:.0f} cm the open hand spans")
    return ""


def _min_width(vertices: np.ndarray) -> float:
    """Smallest width (m) of a convex point set (k, 3) across its hull's facet normals: exact for
    boxes and prisms, otherwise an upper bound (edge-edge directions are not tried); 0 when flat."""
    try:
        normals = ConvexHull(vertices).equations[:, :3]
    except QhullError:  # flat or degenerate: no volume, no width
        return 0.0
    proj = vertices @ normals.T
    return float((proj.max(axis=0) - proj.min(axis=0)).min())


def _shortfall_reason(n: int, closures: int, candidates: int, stopped_by: str, config: PlannerConfig,
                      refused: int = 0) -> str:
    if n >= config.min_wanted:
        return ""
    if closures == 0:
        return f"no form closure in {candidates} candidates (stopped by {stopped_by})"
    checked = f", {refused} refused by the check" if refused else ""
    return (f"only {n} distinct form-closure grasps ({closures} closures{checked}) in {candidates} candidates "
            f"(stopped by {stopped_by})")


def _result(hand, obj, config, archive: _Archive, selected: list[int], reason: str, stopped_by: str,
            candidates: int, grasps_tried: int, seconds: float, refused: int = 0) -> PlannedGrasps:
    results = [archive.results[i] for i in selected]
    cands = [archive.candidates[i] for i in selected]

    def stack(values, shape, dtype=float) -> np.ndarray:
        a = np.array(values, dtype=dtype).reshape((len(values), *shape))
        a.setflags(write=False)
        return a

    return PlannedGrasps(
        object_name=obj.name,
        scale=obj.scale,
        T_object_palm=stack([r.T_object_palm for r in results], (4, 4)),
        pregrasp_dofs=stack([r.pregrasp_dofs for r in results], (hand.n_dofs,)),
        dofs=stack([r.dofs for r in results], (hand.n_dofs,)),
        standoff=stack([c.standoff for c in cands], ()),
        epsilon=stack([r.epsilon for r in results], ()),
        # The GWS volume needs the whole 6-D hull: only for the grasps kept.
        volume=stack([r.volume for r in results], ()),
        n_contacts=stack([r.n_contacts for r in results], (), int),
        reason=reason,
        stopped_by=stopped_by,
        candidates=candidates,
        grasps_tried=grasps_tried,
        closures=archive.n,
        seconds=seconds,
        config=config,
        refused=refused,
    )


def _unit(v: np.ndarray) -> np.ndarray:
    return v / np.linalg.norm(v)


def _rotation(rotvec: np.ndarray) -> np.ndarray:
    """Rotation matrix (3, 3) of a rotation vector (3,) rad (Rodrigues)."""
    angle = float(np.linalg.norm(rotvec))
    if angle < 1e-12:
        return np.eye(3)
    k = rotvec / angle
    K = np.array([[0.0, -k[2], k[1]], [k[2], 0.0, -k[0]], [-k[1], k[0], 0.0]])
    return np.eye(3) + np.sin(angle) * K + (1.0 - np.cos(angle)) * (K @ K)


def _orthonormal(R: np.ndarray) -> np.ndarray:
    """The nearest rotation to ``R``: perturbations chain, and round-off must not drift."""
    u, _, vt = np.linalg.svd(R)
    return u @ vt
