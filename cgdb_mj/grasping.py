"""Static grasp analysis: GraspIt!'s autoGrasp with breakaway, on MuJoCo geometry, then ε.

From a pre-grasp (palm pose in the object frame and DOFs), every finger closes at once. A finger's
closing DOF moves in steps of ``step`` rad (6 deg: the fingertip moves 13 mm, less than a link is thick, so no part of the object slips between two steps); when a step makes one of its links penetrate the
object, the step is bisected down to ``tolerance`` rad, so the link stops touching the surface
(within a fraction of a millimetre). A distal link that touches stops its finger. A proximal link
that touches stops the proximal joint only (breakaway): the DOF, and the distal joint at DOF/3 as
in GraspIt!, go on until the distal link touches too or the DOF reaches its limit. The spread does
not move. Fingers are independent (they never collide with each other), so each step and each
bisection round of all fingers shares one collision query.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from functools import cached_property

import mujoco
import numpy as np
import trimesh

from cgdb_mj.hands.barrett import (
    DISTAL_OFFSET,
    DOF_UPPER,
    LINK_NAMES,
    PROXIMAL_OFFSET,
    BarrettHand,
    check_dofs,
    check_pose,
    joint_angles,
)
from cgdb_mj.errors import CgdbInputError
from cgdb_mj.objects import ObjectModel
from cgdb_mj.quality import NO_CLOSURE, epsilon, grasp_wrenches, volume_of_wrenches
from cgdb_mj.scene import TOUCH_DISTANCE, GraspScene

# Friction for ε: between GraspIt!'s plastic-wood 0.4 and the rubber pads' 1.0; see assets/barrett/README.md.
DEFAULT_MU = 0.5
# A pre-grasp whose links are deeper than this inside the object is invalid (MuJoCo's distance
# for touching convex shapes can be a hair below zero).
PENETRATION_TOLERANCE = 1e-4

_PROXIMAL = tuple(LINK_NAMES.index(f"{f}_proximal") for f in ("f1", "f2", "f3"))
_DISTAL = tuple(LINK_NAMES.index(f"{f}_distal") for f in ("f1", "f2", "f3"))


@dataclass(frozen=True, eq=False)
class GraspResult:
    """The outcome of closing the hand from a pre-grasp; poses and points in the object frame.

    ``dofs`` (4,) are the final DOFs (spread, f1, f2, f3; rad; a finger's DOF is its motor's,
    which the distal joint follows at DOF/3), ``joint_angles`` (8,) the final joint angles
    (JOINT_NAMES order), ``contact_points``/``contact_normals`` (n, 3) with normals pointing into
    the object, ``contact_links`` (n,) indices into LINK_NAMES. ``valid`` is False when the
    pre-grasp already penetrates the object (then nothing was closed and ε is -1).
    """

    T_object_palm: np.ndarray = field(repr=False)
    pregrasp_dofs: np.ndarray = field(repr=False)
    dofs: np.ndarray
    joint_angles: np.ndarray = field(repr=False)
    contact_points: np.ndarray = field(repr=False)
    contact_normals: np.ndarray = field(repr=False)
    contact_links: np.ndarray = field(repr=False)
    epsilon: float
    valid: bool
    mu: float
    center_of_mass: np.ndarray = field(repr=False)
    max_radius: float = field(repr=False)

    @cached_property
    def volume(self) -> float:
        """Volume of the L1 grasp wrench space (GraspIt!'s second measure), computed on first use:
        it needs the whole 6-D hull, which costs far more than ε."""
        if not self.valid or self.n_contacts == 0:
            return 0.0
        return volume_of_wrenches(grasp_wrenches(
            self.contact_points, self.contact_normals, self.center_of_mass, self.max_radius, self.mu))

    @property
    def form_closure(self) -> bool:
        """The paper's "form closure": Ferrari-Canny ε > 0 (force closure with friction)."""
        return self.epsilon > 0

    @property
    def n_contacts(self) -> int:
        return len(self.contact_links)

    @property
    def contact_link_names(self) -> tuple[str, ...]:
        return tuple(LINK_NAMES[i] for i in self.contact_links)


def static_scene(hand: BarrettHand, obj: ObjectModel) -> GraspScene:
    """The fixed-object scene of ``hand`` and ``obj``, built once and kept while ``obj`` lives."""
    # Kept in the object itself: a scene refers to its object, so a cache beside the object (even a
    # weak-keyed one) would keep every object and its compiled model alive; this way both go together.
    per_obj = obj.__dict__.setdefault("_static_scenes", {})
    scene = per_obj.get(id(hand))
    if scene is None or scene.hand is not hand:
        scene = per_obj[id(hand)] = GraspScene(hand, obj)
    return scene


def collision_seconds(hand: BarrettHand, obj: ObjectModel | None = None, calls: int = 2000) -> float:
    """Seconds per ``mj_collision`` call on the static scene of ``hand`` and ``obj`` (default: a
    6 × 8 × 10 cm box, one convex part, the palm at rest): the same-run speed reference printed
    beside throughputs, since the same code runs several times slower on some machines."""
    if obj is None:
        box = trimesh.creation.box((0.06, 0.08, 0.10))
        obj = ObjectModel.from_parts(box, ((np.asarray(box.vertices), np.asarray(box.faces, np.int32)),), "reference_box")
    sc = static_scene(hand, obj)
    mujoco.mj_kinematics(sc.model, sc.data)
    t = time.perf_counter()
    for _ in range(calls):
        mujoco.mj_collision(sc.model, sc.data)
    return (time.perf_counter() - t) / calls


def static_grasp(
    hand: BarrettHand,
    obj: ObjectModel,
    T_object_palm: np.ndarray,
    dofs: np.ndarray,
    *,
    mu: float = DEFAULT_MU,
    step: float = np.deg2rad(6.0),
    tolerance: float = np.deg2rad(0.05),
    scene: GraspScene | None = None,
) -> GraspResult:
    """Close the hand from the pre-grasp (palm pose (4, 4) in the object frame, DOFs (4,) rad) and
    evaluate the grasp: final DOFs, contacts, Ferrari-Canny ε (L1, 8-edge cones, friction ``mu``,
    torques over the object's max radius) and GWS volume. ``step`` and ``tolerance`` (rad) must be
    > 0 (``tolerance`` <= ``step``) and ``mu`` > 0, all finite."""
    _check_positive(step=step, tolerance=tolerance, mu=mu)
    _check_steps("static_grasp", step, tolerance, MIN_CLOSING_STEP, "rad")
    T = check_pose(T_object_palm)
    d0 = check_dofs(dofs)
    sc = scene if scene is not None else static_scene(hand, obj)
    sc.set_palm_pose(T)
    q0 = joint_angles(d0)
    sc.set_joint_angles(q0)
    if sc.link_distances().min() < -PENETRATION_TOLERANCE:
        return _result(T, d0, d0.copy(), q0, np.empty((0, 3)), np.empty((0, 3)),
                       np.empty(0, int), valid=False, mu=mu, obj=obj)

    qd, qp = _close_fingers(sc, d0, step, tolerance)
    final = np.concatenate([[d0[0]], qd])
    q = joint_angles(final, qp)
    sc.set_joint_angles(q)
    link, dist, points, normals = sc.contacts(patches=True)
    touching = dist < TOUCH_DISTANCE
    return _result(T, d0, final, q, points[touching], normals[touching], link[touching],
                   valid=True, mu=mu, obj=obj)


def approach_to_contact(
    hand: BarrettHand,
    obj: ObjectModel,
    T_object_palm: np.ndarray,
    dofs: np.ndarray,
    *,
    max_travel: float = 0.5,
    step: float = 0.005,
    tolerance: float = 1e-4,
    scene: GraspScene | None = None,
) -> np.ndarray | None:
    """GraspIt!'s approachToContact: move the palm along its approach (+z of the palm frame) from
    ``T_object_palm`` until a hand link (palm or finger, DOFs held) touches the object.

    Returns the last pose (4, 4) before penetration (links within ``tolerance`` m of touching), or
    None when the start already penetrates or nothing is met within ``max_travel`` m (all three
    lengths finite and > 0).
    """
    _check_positive(max_travel=max_travel, step=step, tolerance=tolerance)
    _check_steps("approach_to_contact", step, tolerance, max_travel / MAX_APPROACH_STEPS, "m")
    T = check_pose(T_object_palm)
    sc = scene if scene is not None else static_scene(hand, obj)
    sc.set_joint_angles(joint_angles(check_dofs(dofs)))
    approach = T[:3, 2]
    sc.set_palm_pose(T)  # checked and oriented once; the approach only moves the palm

    def penetrates(travel: float) -> bool:
        sc.set_palm_position(T[:3, 3] + travel * approach)
        return bool(sc.link_distances().min() < 0)

    if penetrates(0.0):
        return None
    lo = 0.0
    while not penetrates(lo + step):
        lo += step
        if lo > max_travel:
            return None
    hi = lo + step
    while hi - lo > tolerance:
        mid = (lo + hi) / 2
        lo, hi = (lo, mid) if penetrates(mid) else (mid, hi)
    out = T.copy()
    out[:3, 3] += lo * approach
    return out


def sample_pregrasps(
    hand: BarrettHand,
    obj: ObjectModel,
    n: int,
    seed: int,
    *,
    standoff: float = 0.015,
    scene: GraspScene | None = None,
) -> list[tuple[np.ndarray, np.ndarray]]:
    """``n`` random pre-grasps (T_object_palm (4, 4), DOFs (4,)) that touch the object.

    Each approaches the centre of mass from a uniformly random direction with a random roll and
    spread, fingers open, starting ``standoff`` m outside the object's bounding sphere, and moves
    to contact (approach_to_contact). Deterministic for a seed.
    """
    if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or n < 0:
        raise CgdbInputError(f"sample_pregrasps: n={n!r}: give a number of pre-grasps >= 0")
    if not (isinstance(standoff, (int, float, np.floating)) and math.isfinite(standoff) and standoff >= 0):
        raise CgdbInputError(f"sample_pregrasps: standoff={standoff!r} m: give a finite distance >= 0")
    rng = np.random.default_rng(seed)
    out: list[tuple[np.ndarray, np.ndarray]] = []
    for _ in range(50 * n):
        if len(out) == n:
            break
        u = rng.normal(size=3)
        u /= np.linalg.norm(u)
        z = -u
        x = np.cross(z, rng.normal(size=3))
        x /= np.linalg.norm(x)
        T = np.eye(4)
        T[:3, :3] = np.column_stack([x, np.cross(z, x), z])
        # The open fingers stand 10 mm proud of the palm: start clear of the bounding sphere.
        T[:3, 3] = obj.center_of_mass + u * (obj.max_radius + standoff)
        dofs = np.array([rng.uniform(0.0, np.pi), 0.0, 0.0, 0.0])
        T = approach_to_contact(hand, obj, T, dofs, scene=scene)
        if T is not None:
            out.append((T, dofs))
    return out


# Bounds that keep a closing or an approach to a few tens of thousands of collision queries.
MIN_CLOSING_STEP = 1e-4  # rad: a closing of 2.44 rad in at most 24,400 steps
MAX_APPROACH_STEPS = 100_000
MIN_TOLERANCE = 1e-9  # rad or m: the bisection's rounds stay within log2(step / 1e-9)


def _check_steps(what: str, step: float, tolerance: float, min_step: float, unit: str) -> None:
    if step < min_step:
        raise CgdbInputError(f"{what}: step={step!r} {unit} is below {min_step:g} {unit}: the search would take "
                             "too many steps; give a larger step")
    if not MIN_TOLERANCE <= tolerance <= step:
        raise CgdbInputError(f"{what}: tolerance={tolerance!r} {unit} must be within [{MIN_TOLERANCE:g}, "
                             f"step={step!r}]: the bisection refines a step")


def _check_positive(**values: float) -> None:
    """CgdbInputError unless every value is a finite real number > 0 (a step of 0 would never end)."""
    for name, v in values.items():
        ok = isinstance(v, (int, float, np.integer, np.floating)) and not isinstance(v, bool)
        if not (ok and math.isfinite(v) and v > 0):
            raise CgdbInputError(f"{name}={v!r}: give a finite number > 0")


def _close_fingers(sc: GraspScene, d0: np.ndarray, step: float, tolerance: float) -> tuple[np.ndarray, np.ndarray]:
    """autoGrasp for all three fingers at once: final finger DOFs (3,) and proximal DOFs (3,).

    Plain Python floats per finger: with three fingers, numpy's per-call overhead cost twice the
    collision queries themselves (the arithmetic is the same IEEE double, so the result is too)."""
    upper = [float(u) for u in DOF_UPPER[1:]]
    fingers = range(3)
    qd = [float(q) for q in d0[1:]]  # each finger's DOF (drives the distal joint)
    qp = qd[:]  # where each proximal joint is (it stops at breakaway)
    breakaway = [False] * 3
    moving = [qd[i] < upper[i] for i in fingers]
    while any(moving):
        new_qd = [min(qd[i] + step, upper[i]) if moving[i] else qd[i] for i in fingers]
        new_qp = [new_qd[i] if moving[i] and not breakaway[i] else qp[i] for i in fingers]
        prox_pen, dist_pen = _penetration(sc, new_qd, new_qp)
        blocked = [moving[i] and (prox_pen[i] or dist_pen[i]) for i in fingers]
        for i in fingers:
            if moving[i] and not blocked[i]:
                qd[i], qp[i] = new_qd[i], new_qp[i]
        if any(blocked):
            # Bisect the blocked fingers' last step: lo is free, hi penetrates.
            lo_d, lo_p, hi_d, hi_p = qd[:], qp[:], new_qd, new_qp
            hit_distal = dist_pen
            while any(blocked[i] and hi_d[i] - lo_d[i] > tolerance for i in fingers):
                mid_d = [(lo_d[i] + hi_d[i]) / 2 if blocked[i] else qd[i] for i in fingers]
                mid_p = [(lo_p[i] + hi_p[i]) / 2 if blocked[i] else qp[i] for i in fingers]
                pp, dp = _penetration(sc, mid_d, mid_p)
                for i in fingers:
                    if not blocked[i]:
                        continue
                    if pp[i] or dp[i]:
                        hi_d[i], hi_p[i], hit_distal[i] = mid_d[i], mid_p[i], dp[i]
                    else:
                        lo_d[i], lo_p[i] = mid_d[i], mid_p[i]
            for i in fingers:
                if blocked[i]:
                    qd[i], qp[i] = lo_d[i], lo_p[i]
                    # The link that touched first decides: the distal link stops its finger, the
                    # proximal link alone triggers breakaway (and after breakaway only the distal
                    # link moves).
                    if hit_distal[i] or breakaway[i]:
                        moving[i] = False
                    else:
                        breakaway[i] = True
        moving = [moving[i] and qd[i] < upper[i] - 1e-12 for i in fingers]
    return np.array(qd), np.array(qp)


_PROXIMAL_OFFSET, _DISTAL_OFFSET = float(PROXIMAL_OFFSET), float(DISTAL_OFFSET)


def _penetration(sc: GraspScene, qd: list[float], qp: list[float]) -> tuple[list[bool], list[bool]]:
    """Per finger, at finger DOFs ``qd`` with proximal joints at DOFs ``qp``: does its proximal
    link, its distal link penetrate the object? (`proximal_angle`, `distal_angle` inlined.)"""
    sc.set_finger_angles([q + _PROXIMAL_OFFSET for q in qp], [q / 3.0 + _DISTAL_OFFSET for q in qd])
    links = sc.penetrating_links()
    return [i in links for i in _PROXIMAL], [i in links for i in _DISTAL]


def _result(T, d0, final, q, points, normals, links, *, valid: bool, mu: float, obj: ObjectModel) -> GraspResult:
    eps = epsilon(points, normals, obj.center_of_mass, obj.max_radius, mu) if valid and len(points) else NO_CLOSURE
    return GraspResult(
        T_object_palm=T, pregrasp_dofs=d0, dofs=final, joint_angles=q,
        contact_points=points, contact_normals=normals, contact_links=links,
        epsilon=float(eps), valid=valid, mu=mu, center_of_mass=obj.center_of_mass, max_radius=obj.max_radius,
    )
