"""Dynamic grasp analysis (paper §IV): the hand's motors close on a free object, time-stepped in MuJoCo.

The palm is held at the pre-grasp pose; the object is free, with its mass, centre of mass and
inertia; there is no gravity and no table (the paper judges "the intrinsic quality of the grasp").
The hand's own motors close it (``Hand.add_dynamics``, driven by ``Hand.controller``): the Barrett's
velocity servos through its finger coupling, with the breakaway clutch that disengages a finger's
proximal joint when its link is stopped by contact (``arm_time``, ``stall_speed``, ``stall_time``;
`cgdb_mj.hands.barrett.BarrettController`); a gripper's force-limited servos on its jaws. The
system is stepped until it settles (every hand joint and the object slower than the bounds below
for ``settle_time``) or ``time_limit`` passes. A grasp is *held* when the object settled in contact
with the hand, no step pressed a link deeper than ``max_penetration`` into it, and the Ferrari-Canny
ε of the final contacts (``cgdb_mj.quality``, the same μ) is > 0.

Two protocols: ``"paper"`` closes the fingers from the pre-grasp on the free object (they may push
it: the paper's analysis); ``"squeeze"`` closes them statically on the fixed object
(``static_grasp``), then frees the object with the motors on, which judges the grasp that ε rated.

Beyond the paper, :func:`disturbance_test` (as DexGraspBench does) applies 10 m/s² times the object's
mass at its centre of mass along ±x, ±y, ±z of the object frame in turn, each from the same
settled state for 1 s; a direction holds when the object moves less than 2 cm and 15°. A direction
stops early once it failed, or (``disturbance_early_exit``) once the object has been at rest under
the load for 100 ms (slower than the settle bounds) and, drifting at those bounds for the rest of the
second, would still stay within the thresholds; the benchmark measures how often this agrees with
stepping the whole second.

Physics options (``cgdb_mj.scene.PhysicsOptions``), each set on purpose; measured with
``python benchmarks/bench_dynamics.py --study`` (docs/dynamics.md has the figures):

- **Friction**: one μ (default 0.5, ``grasping.DEFAULT_MU``) on every hand *and* object geom, since
  MuJoCo combines a pair's frictions by the maximum and the object's default 1.0 would otherwise win;
  ε uses the same μ. condim 4 (torsional 0.005 m, rolling 1e-4).
- **Integrator implicitfast, elliptic cones, impratio 10, 3 noslip iterations, multi-CCD**: with
  Euler, pyramidal cones and impratio 1 a settled grasp crept mm per second with no load; these
  stop the creep (sliding is resolved by the noslip pass, and a flat pad on a flat face gets a
  contact patch instead of one point it rocks on).
- **Contacts solref (0.004, 1), solimp (0.95, 0.99, 1 mm)**: a stiff contact (time constant twice
  the step) with high impedance keeps penetration under the motors' torque within a millimetre
  (MuJoCo's default (0.02, 1) / (0.9, 0.95) let links sink several mm). The couplings and locks take
  the same, so the coupling barely lags under load.
- **margin 0**: MuJoCo 4.0 adds the two geoms' margins and pushes a pair apart to that distance
  whatever the gap (measured: margin = gap = 1 mm made links hover 2 mm off the surface), so the
  dynamic scene has no margin and only touching pairs exert force; the final contacts for ε are
  those within 1 mm (``TOUCH_DISTANCE``, as in static analysis), from one extra collision query.
- **timestep 2 ms**: the largest at which the stiff contacts stay stable with 40 g distal links.
- **Motors** are the hand's: the Barrett's velocity servos (gain 2 N m s/rad) close at 2 rad/s
  (the real hand closes 140° in about a second), torque-limited to 1.5 N m on the proximal joint and
  0.75 N m on the distal joint after breakaway (`hands.barrett.BarrettMotors`); a stalled finger
  presses with its limit. Other hands' motors are in their modules (`cgdb_mj.hands`).
- **Settling**: joints < 0.02 rad/s, the object < 2 mm/s and < 0.02 rad/s, for 50 ms; time limit
  3 s of simulated time (on the benchmark sample, 2 s left 7% more grasps unsettled). The controller runs every ``check_every`` = 5 steps (10 ms); between checks
  MuJoCo steps in C (``mj_step(nstep=...)``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import mujoco
import numpy as np

from cgdb_mj.errors import CgdbInputError
from cgdb_mj.grasping import DEFAULT_MU, PENETRATION_TOLERANCE, GraspResult, static_grasp
from cgdb_mj.hands.base import Hand, check_pose
from cgdb_mj.objects import ObjectModel
from cgdb_mj.quality import NO_CLOSURE, epsilon
from cgdb_mj.scene import TOUCH_DISTANCE, GraspScene, PhysicsOptions

PROTOCOLS = ("paper", "squeeze")
# The 6 disturbance directions, object frame: +x -x +y -y +z -z.
DIRECTIONS = np.array([[1, 0, 0], [-1, 0, 0], [0, 1, 0], [0, -1, 0], [0, 0, 1], [0, 0, -1]], float)

# Everything a step depends on in mjData (mocap pose, equalities' active flags, controls, warm start):
# a settled state restored from it steps bit for bit as the original.
_STATE = mujoco.mjtState.mjSTATE_INTEGRATION


@dataclass(frozen=True)
class DynamicsConfig:
    """Controller, settling and disturbance settings of the dynamic analysis (SI units).

    ``max_penetration`` is the bound no checked step may exceed (deeper fails with reason
    "penetration"); ``eject_distance`` the object displacement (m) past which it has left the hand.
    ``disturbance_all`` False stops the disturbance test at the first direction that fails (the
    rest are not run: not held, their displacement NaN): all that ``held_against_all`` needs,
    for the planner's check and the sweep's judging.
    """

    physics: PhysicsOptions = PhysicsOptions()
    time_limit: float = 3.0
    check_every: int = 5
    arm_time: float = 0.05
    stall_speed: float = 0.05
    stall_time: float = 0.03
    settle_joint_speed: float = 0.02
    settle_speed: float = 0.002
    settle_angular_speed: float = 0.02
    settle_time: float = 0.05
    max_penetration: float = 1.5e-3
    eject_distance: float = 0.1
    disturbance_accel: float = 10.0
    disturbance_time: float = 1.0
    hold_distance: float = 0.02
    hold_angle: float = math.radians(15.0)
    disturbance_early_exit: bool = True
    disturbance_all: bool = True

    def __post_init__(self) -> None:
        for name in ("time_limit", "stall_speed", "stall_time", "settle_joint_speed", "settle_speed",
                     "settle_angular_speed", "settle_time", "max_penetration", "eject_distance",
                     "disturbance_time", "hold_distance", "hold_angle"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise CgdbInputError(f"DynamicsConfig.{name} must be a positive finite number, got {v!r}")
        if not (isinstance(self.check_every, int) and not isinstance(self.check_every, bool) and self.check_every >= 1):
            raise CgdbInputError(f"DynamicsConfig.check_every must be an integer >= 1, got {self.check_every!r}")
        for name in ("arm_time", "disturbance_accel"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) and v >= 0):
                raise CgdbInputError(f"DynamicsConfig.{name} must be a finite number >= 0, got {v!r}")
        for name in ("disturbance_early_exit", "disturbance_all"):
            if not isinstance(getattr(self, name), bool):
                raise CgdbInputError(f"DynamicsConfig.{name} must be True or False, got {getattr(self, name)!r}")
        if not isinstance(self.physics, PhysicsOptions):
            raise CgdbInputError(f"DynamicsConfig.physics must be a PhysicsOptions, got {type(self.physics).__name__}")


UNTIL_FAILURE = DynamicsConfig(disturbance_all=False)
"""The default analysis with the disturbance test stopped at the first failed direction: what
needs only ``held_against_all`` (the planner's dynamic check, the evaluate sweep's judging) uses it."""


@dataclass(frozen=True, eq=False)
class DynamicResult:
    """The outcome of a dynamic analysis; points and poses in the object's frame at the start.

    ``held``: the object settled in contact with the hand, within the penetration bound, with ε > 0
    on the final contacts. ``reason`` says why not ("" when held): "pregrasp in collision",
    "ejected", "not settled", "no contacts", "penetration", "no closure". ``dofs`` (n_dofs,) final
    DOFs (a broken-away Barrett finger's DOF is its distal joint's, DOF = 3 (distal − 42.46°)),
    ``joint_angles`` (the hand's ``joint_names``), ``breakaway`` (n_clutches,) which clutches
    disengaged (the Barrett's three fingers; empty for a hand without). ``contact_points``/``normals`` (n, 3)
    and ``contact_links`` (n,) are in the object's own (moved) frame, normals into the object.
    ``displacement`` (m) and ``rotation`` (rad): how far the object's centre of mass moved and
    turned while closing and settling; ``max_penetration`` (m) the deepest hand-object contact at any
    checked step; ``settle_time`` (s) simulated time to settle (the time limit when it did not),
    ``steps`` MuJoCo steps. ``directions_held`` (0-6), ``disturbance_held`` (6,) and
    ``disturbance_displacement``/``disturbance_rotation`` (6,) (m, rad: the largest reached in each
    direction, +x -x +y -y +z -z) and ``disturbance_penetration`` (6,) (m, the deepest
    hand-object contact at its checks, every 50 ms) are filled by :func:`disturbance_test`
    (None before; zeros for a grasp that was not held; NaN for the directions after the first
    failed one when ``DynamicsConfig.disturbance_all`` is False, which were not run).
    ``settled_state`` (MuJoCo's mjSTATE_INTEGRATION vector), ``lock_angles`` (the hand's locks:
    the Barrett's spread lock's and three clutch locks' angles) and ``actuator_disable`` (the motors'
    group bits) are what the disturbance test restores the scene from. ``start_self_penetration`` (m) is how
    deep hand links overlapped each other at the start (static analysis lets fingers pass through
    each other, so a squeeze can start from a closure the real hand cannot reach).
    """

    protocol: str
    valid: bool
    held: bool
    reason: str
    mu: float
    dofs: np.ndarray
    joint_angles: np.ndarray = field(repr=False)
    breakaway: np.ndarray = field(repr=False)
    contact_points: np.ndarray = field(repr=False)
    contact_normals: np.ndarray = field(repr=False)
    contact_links: np.ndarray = field(repr=False)
    epsilon: float
    displacement: float
    rotation: float
    max_penetration: float
    settle_time: float
    steps: int
    T_object_palm: np.ndarray = field(repr=False)
    start_self_penetration: float = 0.0
    settled_state: np.ndarray | None = field(repr=False, default=None)
    lock_angles: np.ndarray | None = field(repr=False, default=None)
    actuator_disable: int = field(repr=False, default=0)
    directions_held: int | None = None
    disturbance_held: np.ndarray | None = field(repr=False, default=None)
    disturbance_displacement: np.ndarray | None = field(repr=False, default=None)
    disturbance_rotation: np.ndarray | None = field(repr=False, default=None)
    disturbance_penetration: np.ndarray | None = field(repr=False, default=None)

    @property
    def n_contacts(self) -> int:
        return len(self.contact_links)

    @property
    def form_closure(self) -> bool:
        return self.epsilon > 0

    @property
    def held_against_all(self) -> bool:
        """Held, and held in every direction of :func:`disturbance_test` (False before it ran)."""
        return bool(self.held and self.directions_held == len(DIRECTIONS))


def dynamic_scene(hand: Hand, obj: ObjectModel, physics: PhysicsOptions) -> GraspScene:
    """The dynamic scene of ``hand`` and ``obj`` with ``physics``, built once and kept with ``obj``."""
    per_obj = obj.__dict__.setdefault("_dynamic_scenes", {})
    key = (id(hand), physics)
    scene = per_obj.get(key)
    if scene is None or scene.hand is not hand:
        scene = per_obj[key] = _DynamicScene(hand, obj, physics)
    return scene


class _DynamicScene(GraspScene):
    """A GraspScene with the ids the simulation needs and the hand's controller."""

    def __init__(self, hand: Hand, obj: ObjectModel, physics: PhysicsOptions):
        super().__init__(hand, obj, physics=physics)
        m = self.model
        obj_joint = m.body(self.object_body).jntadr[0]
        self.obj_qpos = m.jnt_qposadr[obj_joint]
        self.obj_dof = m.jnt_dofadr[obj_joint]
        self.nstate = mujoco.mj_stateSize(m, _STATE)
        self.controller = hand.controller(self)


def dynamic_grasp(
    hand: Hand,
    obj: ObjectModel,
    T_object_palm: np.ndarray,
    pregrasp_dofs: np.ndarray,
    *,
    protocol: str = "paper",
    mu: float = DEFAULT_MU,
    config: DynamicsConfig = DynamicsConfig(),
    time_limit: float | None = None,
    disturb: bool = False,
    closed: GraspResult | None = None,
) -> DynamicResult:
    """Close the hand's motors from the pre-grasp (palm pose (4, 4) in the object frame, DOFs
    (n_dofs,)) on the free object and time-step until it settles; with ``disturb``, run
    :func:`disturbance_test` on a held grasp too. ``mu`` overrides ``config.physics.mu`` (one μ for
    the simulation and for ε); ``time_limit`` (s) overrides ``config.time_limit``. ``closed``: the
    `static_grasp` of this very pre-grasp on ``obj``'s geometry, when the caller has it already
    (the squeeze protocol starts from it; the mass does not change a static closing)."""
    if not isinstance(config, DynamicsConfig):
        raise CgdbInputError(f"config must be a DynamicsConfig, got {type(config).__name__}")
    if time_limit is not None:
        config = replace(config, time_limit=time_limit)
    T, d0, physics = _check_inputs(hand, T_object_palm, pregrasp_dofs, protocol, mu, config)
    sc = dynamic_scene(hand, obj, physics)
    sc.set_palm_pose(T)
    sc.set_joint_angles(hand.joint_angles(d0))
    sc.data.qpos[sc.obj_qpos: sc.obj_qpos + 7] = [0, 0, 0, 1, 0, 0, 0]
    if sc.link_distances().min() < -PENETRATION_TOLERANCE:
        return _invalid(hand, protocol, mu, d0, T)
    if protocol == "paper":
        q0, broken = hand.joint_angles(d0), np.zeros(hand.n_clutches, bool)
    else:
        if closed is None:
            closed = static_grasp(hand, obj, T, d0, mu=mu)
        elif not (np.array_equal(closed.T_object_palm, T) and np.array_equal(closed.pregrasp_dofs, d0)
                  and closed.mu == mu):
            raise CgdbInputError("dynamic_grasp: closed is the static closing of another pre-grasp or μ")
        q0 = closed.joint_angles
        broken = hand.broken_clutches(q0)
    result = _simulate(sc, obj, T, q0, broken, protocol, mu, config)
    if disturb and result.held:
        result = disturbance_test(hand, obj, result, config=config)
    return result


def disturbance_test(hand: Hand, obj: ObjectModel, result: DynamicResult, *,
                     config: DynamicsConfig = DynamicsConfig()) -> DynamicResult:
    """``result`` with the 6-direction disturbance test filled in: from its settled state, a force
    ``disturbance_accel`` × mass at the object's centre of mass along ±x, ±y, ±z (object frame) in
    turn, for ``disturbance_time`` s each; a direction holds when the object moves less than
    ``hold_distance`` and turns less than ``hold_angle`` from where it settled (a direction stops
    early once it failed; with ``config.disturbance_all`` False, the test stops there). A grasp
    that was not held holds no direction."""
    if not result.held or result.settled_state is None:
        zeros = np.zeros(6)
        return replace(result, directions_held=0, disturbance_held=np.zeros(6, bool),
                       disturbance_displacement=zeros, disturbance_rotation=zeros, disturbance_penetration=zeros)
    physics = replace(config.physics, mu=result.mu)
    sc = dynamic_scene(hand, obj, physics)
    m, d = sc.model, sc.data
    force = config.disturbance_accel * obj.mass
    chunk = max(1, int(round(0.05 / m.opt.timestep)))  # 50 ms between checks
    n_chunks = int(math.ceil(config.disturbance_time / m.opt.timestep / chunk))
    held, disp, rot, pen = np.zeros(6, bool), np.zeros(6), np.zeros(6), np.zeros(6)
    for k, direction in enumerate(DIRECTIONS):
        _restore(sc, result)
        x0, q0 = d.xipos[sc.object_body].copy(), d.xquat[sc.object_body].copy()
        d.xfrc_applied[sc.object_body, :3] = force * direction
        ok, calm = True, 0
        for c in range(n_chunks):
            mujoco.mj_step(m, d, nstep=chunk)
            dx = float(np.linalg.norm(d.xipos[sc.object_body] - x0))
            da = _angle_between(q0, d.xquat[sc.object_body])
            disp[k], rot[k] = max(disp[k], dx), max(rot[k], da)
            _, dist, _, _ = sc.current_contacts()
            if len(dist):
                pen[k] = max(pen[k], -float(dist.min()))
            if dx >= config.hold_distance or da >= config.hold_angle or not np.isfinite(dx):
                ok = False
                break
            if config.disturbance_early_exit:
                # At rest under the load, and even drifting at the settle bounds for the rest of the
                # second it would stay within the thresholds: held.
                ov = d.qvel[sc.obj_dof: sc.obj_dof + 6]
                still = (np.linalg.norm(ov[:3]) < config.settle_speed
                         and np.linalg.norm(ov[3:]) < config.settle_angular_speed)
                calm = calm + 1 if still else 0
                left = (n_chunks - c - 1) * chunk * m.opt.timestep
                if (calm >= 2 and dx + config.settle_speed * left < config.hold_distance
                        and da + config.settle_angular_speed * left < config.hold_angle):
                    break
        held[k] = ok
        d.xfrc_applied[:] = 0
        if not ok and not config.disturbance_all:
            disp[k + 1:] = rot[k + 1:] = pen[k + 1:] = np.nan
            break
    return replace(result, directions_held=int(held.sum()), disturbance_held=held,
                   disturbance_displacement=disp, disturbance_rotation=rot, disturbance_penetration=pen)


def _check_inputs(hand, T_object_palm, pregrasp_dofs, protocol, mu, config):
    if protocol not in PROTOCOLS:
        raise CgdbInputError(f"protocol={protocol!r}: choose one of {PROTOCOLS}")
    if not isinstance(mu, (int, float, np.floating)) or not math.isfinite(mu) or mu <= 0:
        raise CgdbInputError(f"mu={mu!r}: the friction coefficient must be a positive finite number")
    return check_pose(T_object_palm), hand.check_dofs(pregrasp_dofs), replace(config.physics, mu=float(mu))


def _invalid(hand, protocol, mu, d0, T) -> DynamicResult:
    e = np.empty((0, 3))
    return DynamicResult(
        protocol=protocol, valid=False, held=False, reason="pregrasp in collision", mu=float(mu), dofs=d0.copy(),
        joint_angles=hand.joint_angles(d0), breakaway=np.zeros(hand.n_clutches, bool), contact_points=e, contact_normals=e,
        contact_links=np.empty(0, int), epsilon=NO_CLOSURE, displacement=0.0, rotation=0.0,
        max_penetration=0.0, settle_time=0.0, steps=0, T_object_palm=T,
    )


def _restore(sc: _DynamicScene, result: DynamicResult) -> None:
    """``sc`` put back at ``result``'s settled state: first the model-level settings the state
    relies on (the hand's locks, the motors' groups), then the state itself (its applied forces,
    none when settled, included)."""
    sc.controller.restore(result.lock_angles, result.actuator_disable)
    mujoco.mj_setState(sc.model, sc.data, result.settled_state, _STATE)
    mujoco.mj_forward(sc.model, sc.data)


def _simulate(sc: _DynamicScene, obj: ObjectModel, T, q0, broken, protocol, mu, config) -> DynamicResult:
    """One closing, start to verdict: the scene at the pre-grasp (`_start`), the motors run until the
    object settles or a limit is hit (`_close_and_settle`), the final contacts and their ε
    (`_final_contacts`), the verdict (`verdict`)."""
    m, d, ctl = sc.model, sc.data, sc.controller
    x0, quat0, self_pen = _start(sc, T, q0, broken, config)
    steps, max_pen, settled, reason = _close_and_settle(sc, x0, config)
    state = np.empty(sc.nstate)
    mujoco.mj_getState(m, d, state, _STATE)
    points, normals, link = _final_contacts(sc)
    eps = float(epsilon(points, normals, obj.center_of_mass, obj.max_radius, mu)) if len(points) else NO_CLOSURE
    reason = reason or verdict(settled, len(points), max_pen, eps, config.max_penetration)
    q = d.qpos[sc.qpos_adr].copy()
    lock_angles, disabled = ctl.hand_state()
    return DynamicResult(
        protocol=protocol, valid=True, held=not reason, reason=reason, mu=float(mu),
        # A joint pressed into its limit passes it by the soft limit's give: the DOFs stay within.
        dofs=np.clip(ctl.final_dofs(q), sc.hand.dof_lower, sc.hand.dof_upper), joint_angles=q,
        breakaway=ctl.breakaway.copy(),
        contact_points=points, contact_normals=normals, contact_links=link, epsilon=eps,
        displacement=math.dist(d.xipos[sc.object_body], x0),
        rotation=_angle_between(quat0, d.xquat[sc.object_body]), max_penetration=max_pen,
        settle_time=steps * m.opt.timestep, steps=steps, T_object_palm=T, start_self_penetration=self_pen,
        settled_state=state, lock_angles=lock_angles, actuator_disable=disabled,
    )


def _start(sc: _DynamicScene, T, q0, broken, cfg) -> tuple[tuple, np.ndarray, float]:
    """The scene reset to the pre-grasp: palm at ``T``, the hand at joint angles ``q0``, the
    object at rest at its origin, the motors started. (the object's centre of mass, its
    orientation, the deepest hand-hand contact at the start, m)."""
    m, d = sc.model, sc.data
    mujoco.mj_resetData(m, d)
    sc.set_palm_pose(T)
    sc.set_joint_angles(q0)
    d.qpos[sc.obj_qpos: sc.obj_qpos + 7] = [0, 0, 0, 1, 0, 0, 0]
    sc.controller.start(q0, broken, cfg)
    mujoco.mj_forward(m, d)
    self_pen = 0.0
    n = d.ncon
    if n:
        g = d.contact.geom[:n]
        hand_pairs = ~sc.is_object_geom[g[:, 0]] & ~sc.is_object_geom[g[:, 1]]
        if hand_pairs.any():
            self_pen = max(0.0, -float(d.contact.dist[:n][hand_pairs].min()))
    return tuple(d.xipos[sc.object_body]), d.xquat[sc.object_body].copy(), self_pen


def _close_and_settle(sc: _DynamicScene, x0: tuple, cfg) -> tuple[int, float, bool, str]:
    """The motors run, checked every ``cfg.check_every`` steps, until hand and object have been
    still for ``cfg.settle_time`` or ``cfg.time_limit`` is reached; the object leaving the hand
    (past ``cfg.eject_distance`` from ``x0``) ends it early. (steps run, the deepest hand-object
    contact seen, m, settled, "ejected" or "")."""
    m, d, ctl = sc.model, sc.data, sc.controller
    dt = m.opt.timestep * cfg.check_every
    max_steps = math.ceil(cfg.time_limit / m.opt.timestep)
    settled_for, max_pen, steps = 0.0, 0.0, 0
    is_obj = sc.is_object_geom
    body, dof = sc.object_body, sc.obj_dof
    hand_dof = sc.hand_dof_adr
    no_pairs = np.empty((0, 2), int)
    while steps < max_steps:
        mujoco.mj_step(m, d, nstep=cfg.check_every)
        steps += cfg.check_every
        pressing = no_pairs  # hand-object geom pairs in penetrating contact
        n = d.ncon
        if n:
            con = d.contact
            g, dist = con.geom[:n], con.dist[:n]
            mixed = is_obj[g[:, 0]] != is_obj[g[:, 1]]
            if mixed.any():
                max_pen = max(max_pen, -float(dist[mixed].min()))
                pressing = g[mixed & (dist < 0)]
        dx = math.dist(d.xipos[body], x0)
        if not math.isfinite(dx) or dx > cfg.eject_distance:
            return steps, max_pen, False, "ejected"
        if ctl.update(steps * m.opt.timestep, dt, pressing):
            settled_for = 0.0
            continue
        v = d.qvel
        # Free joint velocity: linear in the world frame, angular in the body frame.
        ov = v[dof: dof + 6]
        calm = (np.abs(v[hand_dof]).max() < cfg.settle_joint_speed
                and math.hypot(*ov[:3]) < cfg.settle_speed and math.hypot(*ov[3:]) < cfg.settle_angular_speed)
        settled_for = settled_for + dt if calm else 0.0
        if settled_for >= cfg.settle_time:
            return steps, max_pen, True, ""
    return steps, max_pen, False, ""


def _final_contacts(sc: _DynamicScene) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The hand-object contacts within the touch band, in the object's own (moved) frame:
    points (n, 3), normals (n, 3), the hand link of each (n,)."""
    d = sc.data
    link, dist, points, normals = sc.touching_contacts()
    touching = dist < TOUCH_DISTANCE
    R, p = d.xmat[sc.object_body].reshape(3, 3), d.xpos[sc.object_body]
    return (points[touching] - p) @ R, normals[touching] @ R, link[touching]


def verdict(settled: bool, n_contacts: int, max_penetration: float, epsilon: float, bound: float) -> str:
    """Why a simulated closing did not hold ("" if it held), checked in this order: the object never
    came to rest ("not settled" while touched, else "ejected"), rests untouched ("no contacts"),
    some checked step pressed a link deeper than ``bound`` m ("penetration"), or its final contacts
    resist no wrench (``epsilon`` <= 0, "no closure")."""
    if not settled:
        return "not settled" if n_contacts else "ejected"
    if not n_contacts:
        return "no contacts"
    if max_penetration > bound:
        return "penetration"
    if epsilon <= 0:
        return "no closure"
    return ""


def _angle_between(q0: np.ndarray, q1: np.ndarray) -> float:
    """Rotation angle (rad) between two unit quaternions."""
    c = abs(float(np.dot(q0, q1)))
    return 2.0 * math.acos(min(1.0, c))
