"""The Barrett hand (BH8-280): DOFs, coupling, eigengrasps and fingertip kinematics.

Frames follow GraspIt!: the palm frame has its origin at the centre of the palm surface and +z is
the approach direction. A hand pose is ``T_object_palm`` (4, 4): the palm frame in the object frame.

DOFs (radians), in this order everywhere: ``spread`` (F1 and F2 mirrored, 0..pi) and one closing DOF
per finger ``f1 f2 f3`` (0..140 deg). A closing DOF ``q`` drives the proximal joint at
``q - 2.46 deg`` and the distal joint at ``q/3 + 42.46 deg`` (GraspIt!'s BH8-280 coupling). After
breakaway the proximal joint stays where it stopped while the DOF, and with it the distal joint,
goes on (GraspIt! keeps the q/3 rate).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import mujoco
import numpy as np

from cgdb_mj.errors import CgdbInputError
from cgdb_mj.hands.base import Controller, Hand, check_pose, dofs_within, pose_to_mocap  # noqa: F401 (re-exported)

if TYPE_CHECKING:
    from cgdb_mj.scene import GraspScene, PhysicsOptions

ASSET = Path(__file__).resolve().parents[2] / "assets" / "barrett" / "bh8_280.xml"

DOF_NAMES = ("spread", "f1", "f2", "f3")
FINGERS = ("f1", "f2", "f3")
# Links in the order GraspResult reports them; the palm includes F3's fixed mount.
LINK_NAMES = (
    "palm",
    "f1_knuckle", "f1_proximal", "f1_distal",
    "f2_knuckle", "f2_proximal", "f2_distal",
    "f3_proximal", "f3_distal",
)
# Joint order of `joint_angles` (8,), the hand's qpos order in its MJCF.
JOINT_NAMES = (
    "f1_spread", "f1_proximal", "f1_distal",
    "f2_spread", "f2_proximal", "f2_distal",
    "f3_proximal", "f3_distal",
)

PROXIMAL_OFFSET = np.deg2rad(-2.46)
DISTAL_OFFSET = np.deg2rad(42.46)
DOF_LOWER = np.array([0.0, 0.0, 0.0, 0.0])
DOF_UPPER = np.array([np.pi, np.deg2rad(140.0), np.deg2rad(140.0), np.deg2rad(140.0)])

# GraspIt!'s barrett_eigen.xml: EG1 = spread, EG2 = all fingers together, about this origin.
EIGENGRASPS = np.array([[1.0, 0.0, 0.0, 0.0], [0.0, 1.0, 1.0, 1.0]])
EIGENGRASP_ORIGIN = np.array([1.13, 0.79, 0.79, 0.79])


def proximal_angle(q: np.ndarray) -> np.ndarray:
    """Proximal joint angle (rad) for closing DOF values ``q`` (rad)."""
    return np.asarray(q) + PROXIMAL_OFFSET


def distal_angle(q: np.ndarray) -> np.ndarray:
    """Coupled distal joint angle (rad) for closing DOF values ``q`` (rad)."""
    return np.asarray(q) / 3.0 + DISTAL_OFFSET


def joint_angles(dofs: np.ndarray, proximal_dofs: np.ndarray | None = None) -> np.ndarray:
    """The 8 joint angles (JOINT_NAMES order, rad) for DOFs (4,).

    ``proximal_dofs`` (3,) are the DOF values at which each proximal joint stopped (breakaway);
    by default they equal the finger DOFs (no breakaway).
    """
    dofs = np.asarray(dofs, dtype=float)
    qp = dofs[1:] if proximal_dofs is None else np.asarray(proximal_dofs, dtype=float)
    prox, dist = proximal_angle(qp), distal_angle(dofs[1:])
    s = dofs[0]
    return np.array([s, prox[0], dist[0], s, prox[1], dist[1], prox[2], dist[2]])


def check_dofs(dofs: np.ndarray) -> np.ndarray:
    """DOFs (4,) as float64, or CgdbInputError naming the DOF outside its limits."""
    return dofs_within(dofs, "Barrett", DOF_NAMES, DOF_LOWER, DOF_UPPER)


# Closing (static analysis): 6 deg steps (the fingertip moves 13 mm, less than a link is thick, so
# no part of the object slips between two steps), bisected to 0.05 deg; at least 1e-4 rad (a closing
# of 2.44 rad in at most 24,400 steps).
CLOSING_STEP = float(np.deg2rad(6.0))
CLOSING_TOLERANCE = float(np.deg2rad(0.05))
MIN_CLOSING_STEP = 1e-4
# Clearance (m) beyond the fingertip reference points: the distal links are boxes 21 mm thick
# centred on them, so no part of the hand reaches further than 11 mm past a tip.
TIP_CLEARANCE = 0.015
# Actuator groups of the dynamic scene's motors, finger i: proximal motor PROXIMAL_GROUP + i,
# distal motor DISTAL_GROUP + i (MuJoCo switches actuators off by group: opt.disableactuator).
PROXIMAL_GROUP = 1
DISTAL_GROUP = 4


@dataclass(frozen=True)
class BarrettMotors:
    """The dynamic scene's motors: per finger a velocity servo on the proximal joint (drives the
    coupled finger) and one on the distal joint (drives it alone after breakaway), gain ``kv``
    N m s/rad towards ``close_speed`` rad/s (the real hand closes 140 deg in about a second), at
    most ``proximal_torque`` / ``distal_torque`` N m (the MJCF's effort; the maker's fingertip
    torque range is about ±1 N m)."""

    kv: float = 2.0
    close_speed: float = 2.0
    proximal_torque: float = 1.5
    distal_torque: float = 0.75

    def __post_init__(self) -> None:
        for name in ("kv", "close_speed", "proximal_torque", "distal_torque"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or v <= 0:
                raise CgdbInputError(f"BarrettMotors.{name} must be a positive finite number, got {v!r}")


_PROXIMAL_LINKS = tuple(LINK_NAMES.index(f"{f}_proximal") for f in FINGERS)
_DISTAL_LINKS = tuple(LINK_NAMES.index(f"{f}_distal") for f in FINGERS)
_PROXIMAL_OFFSET, _DISTAL_OFFSET = float(PROXIMAL_OFFSET), float(DISTAL_OFFSET)


class BarrettHand(Hand):
    """The BH8-280 loaded from its MJCF: limits, eigengrasps, kinematics, and a spec to compose scenes.

    The palm is a mocap body, so a scene places the hand by setting its mocap pose; the object
    stays at the world origin and the world frame is the object frame.
    """

    name = "barrett"
    dof_names = DOF_NAMES
    link_names = LINK_NAMES
    joint_names = JOINT_NAMES
    dof_lower = DOF_LOWER
    dof_upper = DOF_UPPER
    eigengrasps = EIGENGRASPS
    eigengrasp_origin = EIGENGRASP_ORIGIN
    closing_step = CLOSING_STEP
    closing_tolerance = CLOSING_TOLERANCE
    min_closing_step = MIN_CLOSING_STEP
    n_clutches = 3

    def __init__(self, xml_path: str | Path = ASSET, motors: BarrettMotors = BarrettMotors()):
        path = Path(xml_path)
        if not path.is_file():
            raise CgdbInputError(f"Barrett hand MJCF not found at {path}")
        if not isinstance(motors, BarrettMotors):
            raise CgdbInputError(f"motors must be a BarrettMotors, got {type(motors).__name__}")
        self.xml_path = path
        self.motors = motors
        self.model = mujoco.MjModel.from_xml_path(str(path))
        self._data = mujoco.MjData(self.model)
        self._qadr = np.array([self.model.joint(n).qposadr[0] for n in JOINT_NAMES])
        self._tips = np.array([self.model.site(f"{f}_tip").id for f in FINGERS])

    def spec(self) -> mujoco.MjSpec:
        """A fresh MjSpec of the hand alone, to attach into a scene."""
        return mujoco.MjSpec.from_file(str(self.xml_path))

    def joint_angles(self, dofs: np.ndarray, proximal_dofs: np.ndarray | None = None) -> np.ndarray:
        """The 8 joint angles (JOINT_NAMES order, rad) of DOFs (4,); see the module's `joint_angles`."""
        return joint_angles(dofs, proximal_dofs)

    def check_dofs(self, dofs: np.ndarray) -> np.ndarray:
        return check_dofs(dofs)

    def dofs_from_eigen(self, amplitudes: np.ndarray) -> np.ndarray:
        """DOFs (4,) = origin + amplitudes (2,) @ eigengrasps, clipped to the DOF limits."""
        d = EIGENGRASP_ORIGIN + np.asarray(amplitudes, dtype=float) @ EIGENGRASPS
        return np.clip(d, DOF_LOWER, DOF_UPPER)

    def fingertips(
        self,
        dofs: np.ndarray,
        T_object_palm: np.ndarray | None = None,
        proximal_dofs: np.ndarray | None = None,
    ) -> np.ndarray:
        """Fingertip reference points (3, 3) in metres, rows F1 F2 F3, in the object frame
        (the palm frame when ``T_object_palm`` is None)."""
        dofs = check_dofs(dofs)
        d = self._data
        d.qpos[self._qadr] = joint_angles(dofs, proximal_dofs)
        mujoco.mj_kinematics(self.model, d)
        tips = d.site_xpos[self._tips].copy()
        if T_object_palm is not None:
            T = check_pose(T_object_palm)
            tips = tips @ T[:3, :3].T + T[:3, 3]
        return tips

    # --- the planner's search space: spread (EG1) and a common closure of the fingers (EG2) ---

    def open_dofs(self, rng: np.random.Generator) -> np.ndarray:
        """A random spread, fingers open."""
        return np.array([rng.uniform(0.0, np.pi), 0.0, 0.0, 0.0])

    def random_posture(self, rng: np.random.Generator, config) -> tuple[float, float]:
        """(spread, closure) rad: spread uniform in [0, pi], closure in [0, ``max_pregrasp_closure``]."""
        return rng.uniform(0.0, np.pi), rng.uniform(0.0, config.max_pregrasp_closure)

    def perturb_posture(self, posture: tuple[float, float], rng: np.random.Generator, config) -> tuple[float, float]:
        spread, closure = posture
        return (float(np.clip(spread + rng.normal(scale=config.spread_sigma), 0.0, np.pi)),
                float(np.clip(closure + rng.normal(scale=config.closure_sigma), 0.0, config.max_pregrasp_closure)))

    def dofs_from_posture(self, posture: tuple[float, float]) -> np.ndarray:
        """DOFs (4,) of (spread, closure) in the eigengrasp span (EG1 spread, EG2 closure)."""
        origin = self.eigengrasp_origin
        return self.dofs_from_eigen(np.array([posture[0] - origin[0], posture[1] - origin[1]]))

    def footprint(self) -> float:
        """The widest the hand gets around its approach axis (spread at 90 deg, fingers open)."""
        tips = self.fingertips(np.array([np.pi / 2, 0.0, 0.0, 0.0]))
        return float(np.linalg.norm(tips[:, :2], axis=1).max()) + TIP_CLEARANCE

    def reach(self, dofs: np.ndarray) -> float:
        return max(float(self.fingertips(dofs)[:, 2].max()), 0.0) + TIP_CLEARANCE

    # --- static closing: autoGrasp with breakaway ---

    def close_fingers(self, scene: GraspScene, dofs: np.ndarray, step: float,
                      tolerance: float) -> tuple[np.ndarray, np.ndarray]:
        """autoGrasp with breakaway, all three fingers at once; the spread does not move.

        A finger's DOF moves in steps of ``step``; a step that makes one of its links penetrate is
        bisected down to ``tolerance``. A distal link that touches stops its finger; a proximal link
        that touches stops the proximal joint only (breakaway): the DOF, and the distal joint at
        DOF/3 as in GraspIt!, go on until the distal link touches too or the DOF reaches its limit.
        Fingers are independent (they never collide with each other), so each step and each
        bisection round of all fingers shares one collision query.

        Plain Python floats per finger: with three fingers, numpy's per-call overhead cost twice the
        collision queries themselves (the arithmetic is the same IEEE double, so the result is too)."""
        adr = scene.qpos_adr
        prox_adr, dist_adr = adr[[1, 4, 6]].tolist(), adr[[2, 5, 7]].tolist()
        qpos = scene.data.qpos

        def penetration(qd: list[float], qp: list[float]) -> tuple[list[bool], list[bool]]:
            # Six scalar stores: a fancy-indexed store costs 20 times as much, and closings call this
            # tens of thousands of times.
            for a, p, b, q in zip(prox_adr, qp, dist_adr, qd):
                qpos[a] = p + _PROXIMAL_OFFSET
                qpos[b] = q / 3.0 + _DISTAL_OFFSET
            links = scene.penetrating_links()
            return [i in links for i in _PROXIMAL_LINKS], [i in links for i in _DISTAL_LINKS]

        upper = [float(u) for u in DOF_UPPER[1:]]
        fingers = range(3)
        qd = [float(q) for q in dofs[1:]]  # each finger's DOF (drives the distal joint)
        qp = qd[:]  # where each proximal joint is (it stops at breakaway)
        breakaway = [False] * 3
        moving = [qd[i] < upper[i] for i in fingers]
        with scene.only_links():
            while any(moving):
                # Only the moving fingers' links can newly penetrate: the others leave the query.
                scene.colliding_links([link for i in fingers if moving[i] for link in (_PROXIMAL_LINKS[i], _DISTAL_LINKS[i])])
                new_qd = [min(qd[i] + step, upper[i]) if moving[i] else qd[i] for i in fingers]
                new_qp = [new_qd[i] if moving[i] and not breakaway[i] else qp[i] for i in fingers]
                prox_pen, dist_pen = penetration(new_qd, new_qp)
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
                        pp, dp = penetration(mid_d, mid_p)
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
        final = np.concatenate([[dofs[0]], qd])
        return final, joint_angles(final, np.array(qp))

    # --- dynamic analysis: motors, clutch locks, the spread lock ---

    def add_dynamics(self, spec: mujoco.MjSpec, physics: PhysicsOptions, prefix: str) -> None:
        """Each proximal link may overlap the palm (their boxes meet at the joint housings by
        design); the spread locked by an equality (its worm drive is not back-drivable); per finger
        a proximal lock (the breakaway clutch, off until breakaway) and the two velocity servos of
        `BarrettMotors`, switched by actuator group."""
        for f in FINGERS:
            ex = spec.add_exclude()
            ex.bodyname1, ex.bodyname2 = prefix + "palm", prefix + f"{f}_proximal"
        joint = mujoco.mjtEq.mjEQ_JOINT
        spec.add_equality(name=prefix + "spread_lock", type=joint, name1=prefix + "f1_spread",
                          solref=physics.eq_solref, solimp=physics.eq_solimp)
        for f in FINGERS:
            # The breakaway clutch: holds the proximal joint where it stopped (polycoef[0] set then).
            spec.add_equality(name=prefix + f"{f}_lock", type=joint, name1=prefix + f"{f}_proximal",
                              active=False, solref=physics.eq_solref, solimp=physics.eq_solimp)
        for a in list(spec.actuators):
            spec.delete(a)
        mo = self.motors
        for group, part, torque in ((PROXIMAL_GROUP, "proximal", mo.proximal_torque),
                                    (DISTAL_GROUP, "distal", mo.distal_torque)):
            for i, f in enumerate(FINGERS):
                a = spec.add_actuator(name=prefix + f"{f}_{part}_motor", target=prefix + f"{f}_{part}",
                                      trntype=mujoco.mjtTrn.mjTRN_JOINT, group=group + i)
                a.set_to_velocity(kv=mo.kv)
                a.forcelimited = True
                a.forcerange = [-torque, torque]

    def controller(self, scene: GraspScene) -> BarrettController:
        return BarrettController(self, scene)

    def broken_clutches(self, q: np.ndarray) -> np.ndarray:
        """(3,) bool: the fingers of a static closing's joint angles ``q`` (8,) that broke away
        (the distal joint past its proximal joint's coupled angle)."""
        return q[[2, 5, 7]] > distal_angle(q[[1, 4, 6]] - PROXIMAL_OFFSET) + 1e-9


class BarrettController(Controller):
    """The BH8-280's motors in a dynamic scene, with its breakaway clutch.

    Each finger's motor drives its proximal joint and, through the coupling (distal = proximal/3 +
    43.28 deg), its distal joint. When the proximal link is stopped by contact (pressing on the
    object and its joint slower than ``stall_speed`` for ``stall_time``, and not before ``arm_time``,
    so that a link touching at the pre-grasp does not break away at once) the clutch disengages:
    the coupling is switched off, the proximal joint is locked where it stopped and the finger's
    distal motor closes the distal joint alone (the real hand's behaviour). Stalls are detected
    from contact and joint velocity, never from torque (a servo is saturated throughout the free
    swing)."""

    def __init__(self, hand: BarrettHand, scene: GraspScene):
        from cgdb_mj.scene import HAND_PREFIX

        self.hand, self.scene, self.config = hand, scene, None
        m = scene.model
        eq = lambda n: m.equality(HAND_PREFIX + n).id  # noqa: E731
        self.coupling_eq = np.array([eq(f"{f}_coupling") for f in FINGERS])
        self.lock_eq = np.array([eq(f"{f}_lock") for f in FINGERS])
        self.spread_lock_eq = eq("spread_lock")
        self.proximal_dof = scene.hand_dof_adr[[1, 4, 6]]
        self.proximal_qpos = scene.qpos_adr[[1, 4, 6]]
        # geom -> finger (0-2) of a proximal-link geom, -1 for any other geom.
        self.geom_proximal_finger = np.full(m.ngeom, -1)
        for i, link in enumerate(_PROXIMAL_LINKS):
            self.geom_proximal_finger[scene.geom_link == link] = i
        self.broken = np.zeros(3, bool)
        self.stall = np.zeros(3)

    def start(self, q0: np.ndarray, broken: np.ndarray, config) -> None:
        m, d = self.scene.model, self.scene.data
        self.config = config
        self.broken = broken.copy()
        self.stall = np.zeros(3)
        # The spread lock and any clutch already disengaged (squeeze protocol) hold the start angles.
        m.eq_data[self.spread_lock_eq, 0] = q0[0]
        m.eq_data[self.spread_lock_eq, 1:] = 0
        m.eq_data[self.lock_eq, :] = 0
        m.eq_data[self.lock_eq, 0] = q0[[1, 4, 6]]
        d.eq_active[self.coupling_eq] = ~self.broken
        d.eq_active[self.lock_eq] = self.broken
        m.opt.disableactuator = _disable_bits(self.broken)
        d.ctrl[:] = self.hand.motors.close_speed

    def update(self, t: float, dt: float, pressing_geoms: np.ndarray) -> bool:
        cfg = self.config
        if t < cfg.arm_time:
            return False
        m, d = self.scene.model, self.scene.data
        pressing = np.zeros(3, bool)  # proximal links pressing on the object, per finger
        if len(pressing_geoms):
            fingers = self.geom_proximal_finger[pressing_geoms].max(axis=1)
            pressing[fingers[fingers >= 0]] = True
        broken = self.broken
        self.stall = np.where(pressing & (np.abs(d.qvel[self.proximal_dof]) < cfg.stall_speed) & ~broken,
                              self.stall + dt, 0.0)
        newly = self.stall >= cfg.stall_time
        if not newly.any():
            return False
        broken |= newly
        m.eq_data[self.lock_eq[newly], 0] = d.qpos[self.proximal_qpos][newly]
        d.eq_active[self.coupling_eq[newly]] = 0
        d.eq_active[self.lock_eq[newly]] = 1
        m.opt.disableactuator = _disable_bits(broken)
        return True

    def final_dofs(self, q: np.ndarray) -> np.ndarray:
        """A broken-away finger's DOF is its distal joint's, DOF = 3 (distal - 42.46 deg)."""
        prox_dof = q[[1, 4, 6]] - PROXIMAL_OFFSET
        finger_dof = np.where(self.broken, 3.0 * (q[[2, 5, 7]] - DISTAL_OFFSET), prox_dof)
        return np.concatenate([[q[0]], finger_dof])

    @property
    def breakaway(self) -> np.ndarray:
        return self.broken

    def hand_state(self) -> tuple[np.ndarray, int]:
        """The spread lock's and the three clutch locks' angles (4,), the motors' group bits."""
        m = self.scene.model
        return m.eq_data[np.r_[self.spread_lock_eq, self.lock_eq], 0].copy(), int(m.opt.disableactuator)

    def restore(self, lock_angles: np.ndarray, actuator_disable: int) -> None:
        m = self.scene.model
        m.eq_data[self.lock_eq, 0] = lock_angles[1:]
        m.eq_data[self.spread_lock_eq, 0] = lock_angles[0]
        m.opt.disableactuator = actuator_disable


def _disable_bits(broken: np.ndarray) -> int:
    """Actuator groups off: the distal motor of a coupled finger, the proximal motor of a broken one."""
    bits = 0
    for i, b in enumerate(broken):
        bits |= 1 << ((PROXIMAL_GROUP if b else DISTAL_GROUP) + i)
    return bits
