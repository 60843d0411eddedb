"""MJCF scenes that host a hand (any `cgdb_mj.hands.Hand`) and an object, composed with MjSpec.

The object sits at the world origin, so the world frame is the object frame; the hand's palm is a
mocap body placed at ``T_object_palm``. The object is fixed (static analysis) or free (dynamic
analysis). In the kinematic (static) scene hand geoms collide only with object geoms
(contype/conaffinity bits), so finger-finger and finger-palm overlaps never stop a finger.

A *dynamic* scene (``physics=PhysicsOptions(...)``, for :mod:`cgdb_mj.dynamics`) is the same hand
and object with what time stepping needs, each choice justified in ``cgdb_mj.dynamics``' docstring:
the object free with its mass properties; one friction coefficient ``mu`` on every hand and object
geom (MuJoCo combines a pair's frictions by the maximum, so both sides must carry it); contact
margin 0 (MuJoCo 4 adds the two geoms' margins and its solver pushes a pair apart to that distance,
whatever the gap: a 1 mm margin made links hover 2 mm off the object), so only touching pairs
exert force, and ``touching_contacts`` asks for the 1 mm touch band separately; stiffer
contacts and equalities (solref/solimp); hand links colliding with each other (except the pairs
the hand excludes); multi-CCD on (a flat pad on a flat face gets a contact patch and does not rock
on one point); and the hand's own motors, locks and exclusions (``Hand.add_dynamics``: the
Barrett's clutch and velocity servos, a gripper's force-limited servos).
"""

from __future__ import annotations

import contextlib
import math
from dataclasses import dataclass

import mujoco
import numpy as np

from cgdb_mj.errors import CgdbInputError
from cgdb_mj.hands.base import PALM_BODY, Hand, check_pose, pose_to_mocap
from cgdb_mj.objects import ObjectModel

HAND_PREFIX = "hand/"
OBJECT_BODY = "object"
# Distance (m) within which a hand link counts as touching the object; MuJoCo reports contacts up
# to this separation because it is the geoms' margin.
TOUCH_DISTANCE = 1e-3


@dataclass(frozen=True)
class PhysicsOptions:
    """MuJoCo options of a dynamic scene; the reasons and measurements are in cgdb_mj.dynamics.

    ``mu`` is the sliding friction of every hand and object geom (torsional ``torsional`` m,
    rolling ``rolling``; condim 4); ``solref``/``solimp`` apply to contacts, ``eq_solref``/
    ``eq_solimp`` to the joint couplings and locks. The motors belong to the hand
    (``Hand.add_dynamics``).
    """

    mu: float = 0.5
    torsional: float = 0.005
    rolling: float = 0.0001
    timestep: float = 0.002
    integrator: str = "implicitfast"
    cone: str = "elliptic"
    impratio: float = 10.0
    noslip_iterations: int = 3
    multiccd: bool = True
    iterations: int = 50
    solref: tuple[float, float] = (0.004, 1.0)
    solimp: tuple[float, float, float, float, float] = (0.95, 0.99, 0.001, 0.5, 2.0)
    eq_solref: tuple[float, float] = (0.004, 1.0)
    eq_solimp: tuple[float, float, float, float, float] = (0.95, 0.99, 0.001, 0.5, 2.0)

    def __post_init__(self) -> None:
        def number(name: str, v, least: float, strict: bool) -> None:
            ok = isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)
            if not ok or v < least or (strict and v == least):
                raise CgdbInputError(f"PhysicsOptions.{name} must be a finite number {'>' if strict else '>='} {least:g}, "
                                     f"got {v!r}")

        number("mu", self.mu, 0.0, True)
        number("timestep", self.timestep, 0.0, True)
        number("impratio", self.impratio, 1.0, False)
        for name in ("torsional", "rolling"):
            number(name, getattr(self, name), 0.0, False)
        for name in ("noslip_iterations", "iterations"):
            v = getattr(self, name)
            if not (isinstance(v, int) and not isinstance(v, bool) and v >= (1 if name == "iterations" else 0)):
                raise CgdbInputError(f"PhysicsOptions.{name} must be a whole number >= {1 if name == 'iterations' else 0}, "
                                     f"got {v!r}")
        for name, choices in (("integrator", ("euler", "implicit", "implicitfast", "rk4")), ("cone", ("pyramidal", "elliptic"))):
            if getattr(self, name) not in choices:
                raise CgdbInputError(f"PhysicsOptions.{name}={getattr(self, name)!r}: choose one of {choices}")
        if not isinstance(self.multiccd, bool):
            raise CgdbInputError(f"PhysicsOptions.multiccd must be True or False, got {self.multiccd!r}")
        for name, n in (("solref", 2), ("solimp", 5), ("eq_solref", 2), ("eq_solimp", 5)):
            v = getattr(self, name)
            try:
                a = np.asarray(v, float)
            except (TypeError, ValueError):
                a = np.zeros(0)
            if a.shape != (n,) or not np.isfinite(a).all():
                raise CgdbInputError(f"PhysicsOptions.{name} must be {n} finite numbers (MuJoCo's {name.removeprefix('eq_')}), "
                                     f"got {v!r}")


class GraspScene:
    """A compiled hand + object model and its data. Close it (or use ``with``) when done.

    Geometry queries are kinematic (``mj_kinematics`` + ``mj_collision``): no time stepping, which
    is what static analysis needs and what makes it fast.
    """

    def __init__(self, hand: Hand, obj: ObjectModel, *, free_object: bool = False,
                 physics: PhysicsOptions | None = None):
        self.hand = hand
        self.obj = obj
        self.physics = physics
        self.free_object = free_object = free_object or physics is not None
        spec = mujoco.MjSpec()
        spec.option.gravity = [0.0, 0.0, 0.0]
        spec.attach(hand.spec(), prefix=HAND_PREFIX, frame=spec.worldbody.add_frame())
        for g in spec.geoms:
            g.margin = TOUCH_DISTANCE
        if physics is not None:
            _make_dynamic(spec, physics)
            hand.add_dynamics(spec, physics, HAND_PREFIX)
        body = spec.worldbody.add_body(name=OBJECT_BODY)
        # The object always has a free joint: MuJoCo never collides two bodies welded to the world,
        # and the mocap palm is one. A static scene simply never steps it.
        body.add_freejoint()
        if free_object:
            body.explicitinertial = True
            body.mass = obj.mass
            body.ipos = obj.center_of_mass
            evals, evecs = np.linalg.eigh(obj.inertia)
            body.inertia = np.maximum(evals, 1e-12)
            quat = np.empty(4)
            mujoco.mju_mat2Quat(quat, (evecs * np.sign(np.linalg.det(evecs))).ravel())
            body.iquat = quat
        for i, (v, f) in enumerate(obj.parts):
            spec.add_mesh(name=f"part{i}", uservert=v.ravel().tolist(), userface=f.ravel().tolist())
            body.add_geom(
                name=f"part{i}", type=mujoco.mjtGeom.mjGEOM_MESH, meshname=f"part{i}",
                contype=1, conaffinity=2, condim=4, density=0 if free_object else obj.density,
            )
            if physics is not None:
                g = body.geoms[-1]
                g.friction = [physics.mu, physics.torsional, physics.rolling]
                g.solref, g.solimp = physics.solref, physics.solimp
        self.model = spec.compile()
        self.data = mujoco.MjData(self.model)
        m = self.model
        self.qpos_adr = np.array([m.joint(HAND_PREFIX + n).qposadr[0] for n in hand.joint_names])
        self.hand_dof_adr = np.array([m.joint(HAND_PREFIX + n).dofadr[0] for n in hand.joint_names])
        self.mocap_id = m.body(HAND_PREFIX + PALM_BODY).mocapid[0]
        # geom -> hand link index (hand.link_names), -1 for object geoms. A link is its body and
        # the bodies welded to it (a file's root body under the mocap palm).
        body_link = {m.body(HAND_PREFIX + b).id: i for i, n in enumerate(hand.link_names)
                     for b in hand.link_bodies(n)}
        self.geom_link = np.array([body_link.get(int(b), -1) for b in m.geom_bodyid])
        self.object_body = m.body(OBJECT_BODY).id
        self.is_object_geom = m.geom_bodyid == self.object_body
        self._compiled_bits = m.geom_contype.copy(), m.geom_conaffinity.copy()
        self._narrowed: dict[tuple[int, ...], tuple[np.ndarray, np.ndarray]] = {}  # colliding_links' bits
        self._narrowing = 0  # open only_links contexts
        self._narrowed_to: tuple[int, ...] | None = None  # the links colliding_links last set (None: all)
        # One contact per convex pair while searching (fast); patches only when asked for. A
        # dynamic scene keeps its PhysicsOptions.multiccd choice.
        self._multiccd_off = int(mujoco.mjtDisableBit.mjDSBL_MULTICCD)
        if physics is None or not physics.multiccd:
            m.opt.disableflags |= self._multiccd_off
        if physics is not None:
            self._multiccd_off = 0  # kept as chosen; no switching per query

    def set_palm_pose(self, T_object_palm: np.ndarray) -> None:
        """Place the palm frame at ``T_object_palm`` (4, 4) in the object frame."""
        pos, quat = pose_to_mocap(check_pose(T_object_palm))
        self.data.mocap_pos[self.mocap_id] = pos
        self.data.mocap_quat[self.mocap_id] = quat

    def set_palm_position(self, position: np.ndarray) -> None:
        """Move the palm frame's origin to ``position`` (3,) m, object frame, keeping its orientation."""
        self.data.mocap_pos[self.mocap_id] = position

    def set_joint_angles(self, q: np.ndarray) -> None:
        """Set the hand's joint values (``hand.joint_names`` order, rad or m)."""
        self.data.qpos[self.qpos_adr] = q

    def contacts(self, *, patches: bool = False) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Hand-object contacts at the current configuration, within TOUCH_DISTANCE.

        Returns ``link`` (n,) int (``hand.link_names`` index), ``dist`` (n,) m (negative = penetration),
        ``points`` (n, 3) m and ``normals`` (n, 3) unit, pointing into the object, object frame.
        ``patches`` asks MuJoCo for several points per convex pair (multi-CCD), so that a flat pad
        on a flat face gives a contact patch rather than one point.
        """
        m, d = self.model, self.data
        if patches:
            m.opt.disableflags &= ~self._multiccd_off
        mujoco.mj_kinematics(m, d)
        mujoco.mj_collision(m, d)
        if patches:
            m.opt.disableflags |= self._multiccd_off
        return self.current_contacts()

    def current_contacts(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """``contacts`` of the contacts already in ``data`` (after a step), without a new query."""
        d = self.data
        n = d.ncon
        if n == 0:
            return np.empty(0, int), np.empty(0), np.empty((0, 3)), np.empty((0, 3))
        con = d.contact
        g = con.geom[:n]
        obj_first = self.is_object_geom[g[:, 0]]
        mixed = obj_first != self.is_object_geom[g[:, 1]]
        hand_geom = np.where(obj_first, g[:, 1], g[:, 0])
        # MuJoCo's normal points from geom1 to geom2; flip it where the object is geom1.
        normals = con.frame[:n, :3] * np.where(obj_first, -1.0, 1.0)[:, None]
        return (self.geom_link[hand_geom][mixed], con.dist[:n][mixed].copy(), con.pos[:n][mixed].copy(),
                normals[mixed])

    def touching_contacts(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """``contacts(patches=True)`` at the current positions of a dynamic scene, whose geoms have
        no margin: the hand's margin is set to TOUCH_DISTANCE for this one collision query only."""
        m, d = self.model, self.data
        hand = ~self.is_object_geom
        saved = m.geom_margin.copy()
        m.geom_margin[hand] = TOUCH_DISTANCE
        try:
            mujoco.mj_kinematics(m, d)
            mujoco.mj_collision(m, d)
        finally:
            m.geom_margin[:] = saved
        return self.current_contacts()

    def link_distances(self) -> np.ndarray:
        """Smallest hand-object distance per link (len(hand.link_names),) in m; inf where none is
        within TOUCH_DISTANCE."""
        m, d = self.model, self.data
        mujoco.mj_kinematics(m, d)
        mujoco.mj_collision(m, d)
        out = np.full(len(self.hand.link_names), np.inf)
        n = d.ncon
        if n:
            con = d.contact
            g = con.geom[:n]
            # Only hand-object pairs (a dynamic scene also has hand-hand contacts); the object's
            # geoms have link -1, so the larger link index of a pair is the hand's.
            mixed = self.is_object_geom[g[:, 0]] != self.is_object_geom[g[:, 1]]
            np.minimum.at(out, self.geom_link[g[mixed]].max(axis=1), con.dist[:n][mixed])
        return out

    def penetrating_links(self) -> set[int]:
        """The links (``hand.link_names`` indices) that penetrate the object now (distance < 0): the one
        question a closing asks per step, answered from the penetrating contacts alone."""
        m, d = self.model, self.data
        mujoco.mj_kinematics(m, d)
        mujoco.mj_collision(m, d)
        if d.ncon == 0:
            return set()
        con = d.contact
        dist = con.dist
        if dist.min() >= 0:
            return set()
        g = con.geom[dist < 0]
        mixed = self.is_object_geom[g[:, 0]] != self.is_object_geom[g[:, 1]]
        return set(self.geom_link[g[mixed]].max(axis=1).tolist())

    @contextlib.contextmanager
    def only_links(self):
        """A context in which `colliding_links` may narrow the collision queries to some hand links;
        every geom collides as it did on entry again when it ends.

        A closing asks only whether its moving links penetrate: the palm, the knuckles and the
        fingers that stopped do not move, yet their pairs with the object took about half of each
        ``mj_collision`` call (`benchmarks/bench_closure.py`: its share of a Barrett static grasp
        21% → 12%; 6% off a closing in a plan's cross-test). A query narrowed to the moving links
        gives the same answer for them, so every closing is as before."""
        m = self.model
        entry = m.geom_contype.copy(), m.geom_conaffinity.copy(), self._narrowed_to
        self._narrowing += 1
        try:
            yield self
        finally:
            self._narrowing -= 1
            m.geom_contype[:], m.geom_conaffinity[:], self._narrowed_to = entry

    def colliding_links(self, links) -> None:
        """Within `only_links`: only the geoms of these hand ``links`` (``hand.link_names``
        indices) and the object's collide in the queries that follow; a closing may ask each step,
        as the same links cost nothing. Outside `only_links` a RuntimeError: nothing would put the
        scene's collisions back."""
        if not self._narrowing:
            raise RuntimeError("colliding_links narrows a scene only within its only_links() context")
        key = tuple(sorted(links))
        if key == self._narrowed_to:
            return
        bits = self._narrowed.get(key)
        if bits is None:
            # Kept per set of links: a closing narrows its query a few times, thousands of closings a plan.
            keep = self.is_object_geom | np.isin(self.geom_link, key)
            bits = self._narrowed[key] = tuple(np.where(keep, b, 0) for b in self._compiled_bits)
        m = self.model
        m.geom_contype[:], m.geom_conaffinity[:] = bits
        self._narrowed_to = key

    def close(self) -> None:
        """Release the model and data."""
        self.model = self.data = None

    def __enter__(self) -> GraspScene:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def _make_dynamic(spec: mujoco.MjSpec, p: PhysicsOptions) -> None:
    """The physics of a dynamic scene on every geom and equality of ``spec`` (the module docstring)."""
    o = spec.option
    o.timestep = p.timestep
    o.integrator = {"euler": mujoco.mjtIntegrator.mjINT_EULER, "implicitfast": mujoco.mjtIntegrator.mjINT_IMPLICITFAST,
                    "implicit": mujoco.mjtIntegrator.mjINT_IMPLICIT, "rk4": mujoco.mjtIntegrator.mjINT_RK4}[p.integrator]
    o.cone = {"elliptic": mujoco.mjtCone.mjCONE_ELLIPTIC, "pyramidal": mujoco.mjtCone.mjCONE_PYRAMIDAL}[p.cone]
    o.impratio = p.impratio
    o.noslip_iterations = p.noslip_iterations
    o.iterations = p.iterations
    for g in spec.geoms:
        g.friction = [p.mu, p.torsional, p.rolling]
        g.margin = 0.0
        g.solref, g.solimp = p.solref, p.solimp
        # Hand geoms also collide with each other (bit 4); parent-child pairs stay filtered, and
        # visual-only geoms (no collision bits) stay visual.
        if g.contype or g.conaffinity:
            g.contype |= 4
            g.conaffinity |= 4
    for eq in spec.equalities:
        eq.solref, eq.solimp = p.eq_solref, p.eq_solimp
