"""Static grasp analysis: GraspIt!'s autoGrasp on MuJoCo geometry, then ε, for any hand.

From a pre-grasp (palm pose in the object frame and DOFs), every closing DOF moves at once in steps
of ``step`` (the hand's ``closing_step`` by default: the Barrett's 6 deg moves a fingertip 13 mm,
less than a link is thick, so no part of the object slips between two steps); when a step makes one
of its links penetrate the object, the step is bisected down to ``tolerance``, so the link stops
touching the surface (within a fraction of a millimetre). How a DOF stops is the hand's
(``Hand.close_fingers``): the Barrett's proximal link that touches stops the proximal joint only
(breakaway), a gripper's jaw stops where its pad touches. The object is fixed and hand links never
collide with each other, so each step of all DOFs shares one collision query.

ε is computed from every contact point MuJoCo reports within 1 mm (``TOUCH_DISTANCE``), asking for
contact patches (multi-CCD): a flat pad on a flat face gives several points around the patch's
outline, so ε of a parallel jaw's two pads is that of two contact patches (each with its own
torsional resistance), not of two points.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from functools import cached_property

import mujoco
import numpy as np
import trimesh

from cgdb_mj.errors import CgdbInputError
from cgdb_mj.hands.base import Hand, check_pose
from cgdb_mj.objects import ObjectModel
from cgdb_mj.quality import NO_CLOSURE, epsilon, grasp_wrenches, volume_of_wrenches
from cgdb_mj.scene import TOUCH_DISTANCE, GraspScene

# Friction for ε and the simulation: between GraspIt!'s plastic-wood 0.4 and the rubber pads' 1.0;
# see assets/barrett/README.md.
DEFAULT_MU = 0.5
# A pre-grasp whose links are deeper than this inside the object is invalid (MuJoCo's distance
# for touching convex shapes can be a hair below zero).
PENETRATION_TOLERANCE = 1e-4


@dataclass(frozen=True, eq=False)
class GraspResult:
    """The outcome of closing the hand from a pre-grasp; poses and points in the object frame.

    ``dofs`` (n_dofs,) are the final DOFs (the hand's ``dof_names``; the Barrett's spread, f1, f2,
    f3, where a finger's DOF is its motor's, which the distal joint follows at DOF/3),
    ``joint_angles`` the final joint values (``hand.joint_names`` order),
    ``contact_points``/``contact_normals`` (n, 3) with normals pointing into the object,
    ``contact_links`` (n,) indices into ``link_names``. ``valid`` is False when the pre-grasp
    already penetrates the object (then nothing was closed and ε is -1). ``epsilon`` is computed
    from the contacts on first use: a squeeze starts from a closing's joint angles alone, and its
    ε cost as much as the closing itself.
    """

    T_object_palm: np.ndarray = field(repr=False)
    pregrasp_dofs: np.ndarray = field(repr=False)
    dofs: np.ndarray
    joint_angles: np.ndarray = field(repr=False)
    contact_points: np.ndarray = field(repr=False)
    contact_normals: np.ndarray = field(repr=False)
    contact_links: np.ndarray = field(repr=False)
    valid: bool
    mu: float
    center_of_mass: np.ndarray = field(repr=False)
    max_radius: float = field(repr=False)
    link_names: tuple[str, ...] = field(repr=False, default=())

    @cached_property
    def epsilon(self) -> float:
        """Ferrari-Canny ε of the contacts (L1, 8-edge cones, friction ``mu``, torques over
        ``max_radius``); ``NO_CLOSURE`` when the pre-grasp was invalid or nothing touches."""
        if not self.valid or self.n_contacts == 0:
            return float(NO_CLOSURE)
        return float(epsilon(self.contact_points, self.contact_normals, self.center_of_mass, self.max_radius, self.mu))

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
        return tuple(self.link_names[i] for i in self.contact_links)


def static_scene(hand: Hand, obj: ObjectModel) -> GraspScene:
    """The fixed-object scene of ``hand`` and ``obj``, built once and kept while ``obj`` lives."""
    # Kept in the object itself: a scene refers to its object, so a cache beside the object (even a
    # weak-keyed one) would keep every object and its compiled model alive; this way both go together.
    per_obj = obj.__dict__.setdefault("_static_scenes", {})
    scene = per_obj.get(id(hand))
    if scene is None or scene.hand is not hand:
        scene = per_obj[id(hand)] = GraspScene(hand, obj)
    return scene


def collision_seconds(hand: Hand, obj: ObjectModel | None = None, calls: int = 2000) -> float:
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
    hand: Hand,
    obj: ObjectModel,
    T_object_palm: np.ndarray,
    dofs: np.ndarray,
    *,
    mu: float = DEFAULT_MU,
    step: float | None = None,
    tolerance: float | None = None,
    scene: GraspScene | None = None,
) -> GraspResult:
    """Close the hand from the pre-grasp (palm pose (4, 4) in the object frame, DOFs (n_dofs,) in
    the hand's units) and evaluate the grasp: final DOFs, contacts, Ferrari-Canny ε (L1, 8-edge
    cones, friction ``mu``, torques over the object's max radius) and GWS volume. ``step`` and
    ``tolerance`` (the DOFs' unit; the hand's ``closing_step`` and ``closing_tolerance`` by default)
    must be > 0 (``tolerance`` <= ``step``) and ``mu`` > 0, all finite."""
    step = hand.closing_step if step is None else step
    tolerance = hand.closing_tolerance if tolerance is None else tolerance
    _check_positive(step=step, tolerance=tolerance, mu=mu)
    _check_steps("static_grasp", step, tolerance, hand.min_closing_step, hand.dof_unit)
    T = check_pose(T_object_palm)
    d0 = hand.check_dofs(dofs)
    sc = scene if scene is not None else static_scene(hand, obj)
    sc.set_palm_pose(T)
    q0 = hand.joint_angles(d0)
    sc.set_joint_angles(q0)
    if sc.link_distances().min() < -PENETRATION_TOLERANCE:
        return _result(hand, T, d0, d0.copy(), q0, np.empty((0, 3)), np.empty((0, 3)),
                       np.empty(0, int), valid=False, mu=mu, obj=obj)

    final, q = hand.close_fingers(sc, d0, step, tolerance)
    sc.set_joint_angles(q)
    link, dist, points, normals = sc.contacts(patches=True)
    touching = dist < TOUCH_DISTANCE
    return _result(hand, T, d0, final, q, points[touching], normals[touching], link[touching],
                   valid=True, mu=mu, obj=obj)


def approach_to_contact(
    hand: Hand,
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
    sc.set_joint_angles(hand.joint_angles(hand.check_dofs(dofs)))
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
    hand: Hand,
    obj: ObjectModel,
    n: int,
    seed: int,
    *,
    standoff: float = 0.015,
    scene: GraspScene | None = None,
) -> list[tuple[np.ndarray, np.ndarray]]:
    """``n`` random pre-grasps (T_object_palm (4, 4), DOFs (n_dofs,)) that touch the object.

    Each approaches the centre of mass from a uniformly random direction with a random roll and
    open posture (``hand.open_dofs``: the Barrett's spread at random, fingers open), starting
    ``standoff`` m outside the object's bounding sphere, and moves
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
        dofs = hand.open_dofs(rng)
        T = approach_to_contact(hand, obj, T, dofs, scene=scene)
        if T is not None:
            out.append((T, dofs))
    return out


# Bounds that keep an approach to a few tens of thousands of collision queries (a closing's are the
# hand's ``min_closing_step``).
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


def _result(hand, T, d0, final, q, points, normals, links, *, valid: bool, mu: float, obj: ObjectModel) -> GraspResult:
    return GraspResult(
        T_object_palm=T, pregrasp_dofs=d0, dofs=final, joint_angles=q,
        contact_points=points, contact_normals=normals, contact_links=links,
        valid=valid, mu=mu, center_of_mass=obj.center_of_mass, max_radius=obj.max_radius,
        link_names=hand.link_names,
    )
