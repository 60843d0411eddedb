"""A hand from a third-party MJCF or URDF file plus a short description (`HandDescription`).

MuJoCo compiles both formats, so one path serves a robosuite gripper's MJCF and a lab's own URDF.
The description says what the file cannot: where GraspIt!'s palm frame is (a site of the file, or a
position and approach axis in the frame of the hand's root body), which joints each DOF drives and
how (joint = offset + gain * DOF, the DOF 0 when open), and the motors of the dynamic analysis (the
file's own position actuators, or velocity servos with a force limit for a file without any, as a
URDF is). Every name is checked against the file before anything is built; a description that names
a body, site, joint or actuator the file lacks, a hand with no closing joint or no actuator, or a
file that fails to compile is a one-line `CgdbInputError`.

The hand spec (`MjcfHand.spec`) puts the whole file under a mocap body ``palm`` whose frame is the
palm frame, its names prefixed with the hand's name (``panda/finger_joint1``). Geoms that collide in the file (any contype or conaffinity bit) become the hand's
collision geoms (contype 2 / conaffinity 1: they touch objects only, as the Barrett's); the others
stay visual. A link is a jointed body with the bodies rigidly attached to it; the root body and
what is rigidly attached to it are the link ``palm``.

Static closing is GraspIt!'s autoGrasp: every closing DOF moves at once; a DOF stops where one of
the links its joints move touches the object or another link of the hand (a thumb closing onto a
finger; pairs the file excludes, parent-child pairs and pairs touching at the pre-grasp aside),
bisected to ``closing_tolerance``. The DOFs are
independent in this closing; a coupled pair of jaws is described as two DOFs that the planner's
posture (``eigengrasps``) moves together, so that an off-centre jaw closes on the fixed object as
the real gripper's compliance (or the arm's) would let it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import mujoco
import numpy as np

from cgdb_mj.errors import CgdbInputError
from cgdb_mj.hands.base import PALM_BODY, SEARCH_SETTINGS, Controller, Hand, pose_to_mocap

if TYPE_CHECKING:
    from cgdb_mj.scene import GraspScene, PhysicsOptions


@dataclass(frozen=True)
class DofSpec:
    """One DOF: the ``joints`` it drives, each at ``offsets[i] + gains[i] * dof`` (rad or m), the
    DOF within [0, ``upper``] (0 open); ``closes`` False for a posture DOF that closing holds
    (a spread)."""

    name: str
    joints: tuple[str, ...]
    upper: float
    gains: tuple[float, ...] = ()
    offsets: tuple[float, ...] = ()
    closes: bool = True

    def __post_init__(self) -> None:
        if not self.joints:
            raise CgdbInputError(f"DOF {self.name!r} drives no joint: give its joints")
        n = len(self.joints)
        for what in ("gains", "offsets"):
            v = getattr(self, what)
            if v and len(v) != n:
                raise CgdbInputError(f"DOF {self.name!r}: {len(v)} {what} for {n} joints")
        if not (isinstance(self.upper, (int, float)) and math.isfinite(self.upper) and self.upper > 0):
            raise CgdbInputError(f"DOF {self.name!r}: upper={self.upper!r} must be a positive finite number")


@dataclass(frozen=True)
class MotorSpec:
    """Velocity servos on every closing joint: closing at ``speed`` (DOF units/s), gain ``kv``
    (N s/m or N m s/rad), at most ``force`` (N or N m) per joint. A stalled jaw presses with
    ``force`` when ``kv * speed >= force``. ``damping`` (N s/m or N m s/rad) and ``armature``
    (kg or kg m², a geared motor's reflected inertia) replace the file's on every hand joint when
    given: a free finger's speed is bounded by ``force / damping``, so a file's damping chosen for
    its own stronger servos can keep a weaker motor from ever closing. ``backdrivable`` False: a
    drive that cannot be pushed back (a lead screw, a worm gear) holds a joint once it has stalled:
    its servo becomes a position servo pressing with ``force`` at the stall angle and resisting
    being opened with ``HOLD_STIFFNESS`` per unit of ``force`` up to ``HOLD_FACTOR`` times ``force``
    (a constant-force servo would let a multi-finger grasp creep, one finger yielding to the others,
    however slowly)."""

    speed: float
    force: float
    kv: float
    damping: float | None = None
    armature: float | None = None
    backdrivable: bool = True

    def __post_init__(self) -> None:
        for name in ("speed", "force", "kv", "damping", "armature"):
            v = getattr(self, name)
            if v is None and name in ("damping", "armature"):
                continue
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise CgdbInputError(f"MotorSpec.{name} must be a positive finite number, got {v!r}")


@dataclass(frozen=True)
class HandDescription:
    """What a hand file needs besides itself to be a `Hand`.

    ``file``: the MJCF or URDF; ``root_body``: the hand's base body in it. The palm frame is the
    frame of site ``palm_site`` when given, else at ``palm_pos`` (3,) m in the root body's frame
    with +z along ``approach`` (3,) and +y along ``closing_axis`` (3,) (both in the root body's
    frame; by default the axis of the first closing DOF's first joint, for a gripper's jaws).
    ``dofs``: the DOFs (`DofSpec`). ``motor``: velocity servos for the dynamic analysis (`MotorSpec`),
    or None to use the file's own position actuators (each on a joint of a DOF). ``eigengrasps``:
    rows over the DOFs in fractions of each DOF's range, spanning the planner's pre-grasp postures
    (default one row, every closing DOF together), each amplitude within [0, ``pregrasp_closure``].
    ``closing_step`` / ``closing_tolerance`` in ``dof_unit``; ``clearance`` (m) is added around
    the hand's geometry where the planner needs its extent; ``max_part_width`` (m): the widest
    convex part the open hand can take. ``search``: the planner's random candidates, "approach"
    lines towards the centre of mass or "antipodal" jaws (palm +y) along a surface normal.
    ``posture_ranges``: the largest amplitude of each eigengrasp row (default ``pregrasp_closure``
    for every row). ``max_mesh_faces``: a mesh file with more faces is lightened when the hand is built
    (cached on disk by content), for files whose CAD meshes would make every scene slow to compile:
    a colliding geom's mesh becomes its convex hull (what MuJoCo collides with anyway: exact), a
    visual mesh is decimated to about this many faces. ``grasps_must_hold``: the build stores only
    grasps the dynamic analysis holds (`Hand.grasps_must_hold`). ``give_up_after``: candidates
    without a form closure before the planner gives up on an object, when more than the planner's
    own (`Hand.give_up_after`); ``max_candidates`` and ``held_checks`` likewise raise the planner's
    budget and the build's held checks (`Hand.max_candidates`, `Hand.held_checks`).
    """

    name: str
    file: str | Path
    root_body: str
    dofs: tuple[DofSpec, ...]
    palm_site: str | None = None
    palm_pos: tuple[float, float, float] = (0.0, 0.0, 0.0)
    approach: tuple[float, float, float] = (0.0, 0.0, 1.0)
    closing_axis: tuple[float, float, float] | None = None
    motor: MotorSpec | None = None
    eigengrasps: tuple[tuple[float, ...], ...] | None = None
    pregrasp_closure: float = 0.0
    closing_step: float = 0.004
    closing_tolerance: float = 2e-5
    min_closing_step: float = 1e-5
    dof_unit: str = "m"
    clearance: float = 0.005
    max_part_width: float = float("inf")
    search: str = "approach"
    posture_ranges: tuple[float, ...] | None = None
    max_mesh_faces: int | None = None
    grasps_must_hold: bool = False
    give_up_after: int = 0
    max_candidates: int = 0
    held_checks: int = 0


class MjcfHand(Hand):
    """A `Hand` from an MJCF or URDF file and a `HandDescription` (see the module docstring)."""

    def __init__(self, description: HandDescription):
        if not isinstance(description, HandDescription):
            raise CgdbInputError(f"description must be a HandDescription, got {type(description).__name__}")
        self.description = desc = description
        self.name = desc.name
        path = Path(desc.file)
        if not path.is_file():
            raise CgdbInputError(f"hand {desc.name!r}: file not found: {path}")
        self.xml_path = path
        file_model = _compile_file(path, desc.name)
        self._check_names(file_model)
        if not desc.dofs or not any(d.closes for d in desc.dofs):
            raise CgdbInputError(f"hand {desc.name!r} has no closing DOF: give at least one DofSpec with closes=True")
        self.dof_names = tuple(d.name for d in desc.dofs)
        self.dof_lower = np.zeros(len(desc.dofs))
        self.dof_upper = np.array([float(d.upper) for d in desc.dofs])
        self._ns = f"{desc.name}/"
        file_joints = tuple(dict.fromkeys(j for d in desc.dofs for j in d.joints))
        self.joint_names = tuple(self._ns + j for j in file_joints)
        self.closing_step, self.closing_tolerance = desc.closing_step, desc.closing_tolerance
        self.min_closing_step, self.dof_unit = desc.min_closing_step, desc.dof_unit
        self.max_part_width = desc.max_part_width
        if desc.search not in ("approach", "antipodal"):
            raise CgdbInputError(f"hand {desc.name!r}: search={desc.search!r}: use 'approach' or 'antipodal'")
        self.search = desc.search
        if not isinstance(desc.grasps_must_hold, bool):
            raise CgdbInputError(f"hand {desc.name!r}: grasps_must_hold must be true or false, got {desc.grasps_must_hold!r}")
        self.grasps_must_hold = desc.grasps_must_hold
        for key in SEARCH_SETTINGS:
            value = getattr(desc, key)
            if not (type(value) is int and value >= 0):
                raise CgdbInputError(f"hand {desc.name!r}: {key} must be a whole number >= 0, got {value!r}")
            setattr(self, key, value)
        # joint = offset + gain * dof, as one (n_joints, n_dofs) matrix and an offset vector.
        self._gain = np.zeros((len(self.joint_names), len(desc.dofs)))
        self._offset = np.zeros(len(self.joint_names))
        for k, d in enumerate(desc.dofs):
            for i, j in enumerate(d.joints):
                r = file_joints.index(j)
                self._gain[r, k] = d.gains[i] if d.gains else 1.0
                self._offset[r] = d.offsets[i] if d.offsets else 0.0
        self._closes = np.array([d.closes for d in desc.dofs])
        E = np.array(desc.eigengrasps, float) if desc.eigengrasps else self._closes[None].astype(float)
        if E.ndim != 2 or E.shape[1] != len(desc.dofs):
            raise CgdbInputError(f"hand {desc.name!r}: eigengrasps must be rows of {len(desc.dofs)} values")
        self.eigengrasps = E
        ranges = desc.posture_ranges if desc.posture_ranges is not None else (desc.pregrasp_closure,) * len(E)
        if len(ranges) != len(E) or not all(math.isfinite(r) and 0 <= r <= 1 for r in ranges):
            raise CgdbInputError(f"hand {desc.name!r}: posture_ranges must be {len(E)} values within [0, 1], "
                                 f"got {ranges!r}")
        self._posture_upper = np.array(ranges, float)
        if desc.max_mesh_faces is not None and not (isinstance(desc.max_mesh_faces, int) and desc.max_mesh_faces >= 4):
            raise CgdbInputError(f"hand {desc.name!r}: max_mesh_faces={desc.max_mesh_faces!r} must be an integer >= 4")
        self._light_meshes: dict = {}  # lightened mesh arrays by file, read once per hand (spec() runs per scene)
        self._T_world_palm = self._palm_frame(file_model)
        self._links(file_model)
        self._motors(file_model)
        self.model = self.spec().compile()
        self._data = mujoco.MjData(self.model)
        self._qadr = np.array([self.model.joint(n).qposadr[0] for n in self.joint_names])
        self._collision = np.flatnonzero((self.model.geom_contype | self.model.geom_conaffinity) != 0)
        self._self_collision_model()

    # --- building ---

    def _check_names(self, m: mujoco.MjModel) -> None:
        desc = self.description
        have = {"body": {m.body(i).name for i in range(m.nbody)}, "site": {m.site(i).name for i in range(m.nsite)},
                "joint": {m.joint(i).name for i in range(m.njnt)}}
        wanted = [("body", desc.root_body)] + ([("site", desc.palm_site)] if desc.palm_site else [])
        wanted += [("joint", j) for d in desc.dofs for j in d.joints]
        for kind, name in wanted:
            if name not in have[kind]:
                raise CgdbInputError(f"hand {desc.name!r}: {self.xml_path.name} has no {kind} {name!r}")
        for d in desc.dofs:
            for j in d.joints:
                if int(m.joint(j).type[0]) not in (int(mujoco.mjtJoint.mjJNT_HINGE), int(mujoco.mjtJoint.mjJNT_SLIDE)):
                    raise CgdbInputError(f"hand {desc.name!r}: joint {j!r} of DOF {d.name!r} is not a hinge or slide")
        driven = {j for d in desc.dofs for j in d.joints}
        free = sorted(have["joint"] - driven)
        if free:
            raise CgdbInputError(f"hand {desc.name!r}: joints {free} are driven by no DOF: add them to a DofSpec")

    def _palm_frame(self, m: mujoco.MjModel) -> np.ndarray:
        """The palm frame (4, 4) in the file's world frame, at the file's reference posture."""
        desc = self.description
        d = mujoco.MjData(m)
        mujoco.mj_kinematics(m, d)
        T = np.eye(4)
        if desc.palm_site:
            s = m.site(desc.palm_site).id
            T[:3, :3], T[:3, 3] = d.site_xmat[s].reshape(3, 3), d.site_xpos[s]
            return T
        b = m.body(desc.root_body).id
        R_root, p_root = d.xmat[b].reshape(3, 3), d.xpos[b]
        z = _unit(np.asarray(desc.approach, float), "approach")
        if desc.closing_axis is not None:
            y = np.asarray(desc.closing_axis, float)
        else:
            j = m.joint(next(d_.joints[0] for d_ in desc.dofs if d_.closes)).id
            y = R_root.T @ d.xaxis[j]  # the joint axis, world -> root frame
        y = _unit(y - (y @ z) * z, "closing_axis (across the approach)")
        R = np.column_stack([np.cross(y, z), y, z])
        T[:3, :3], T[:3, 3] = R_root @ R, p_root + R_root @ np.asarray(desc.palm_pos, float)
        return T

    def _links(self, m: mujoco.MjModel) -> None:
        """Links: the palm (the root body and what is rigidly attached to it), then each jointed body
        with its rigid attachments, in body order; and the links each DOF's joints move."""
        root = m.body(self.description.root_body).id  # 0: a URDF's fixed root, fused into the world

        def under_root(a: int) -> bool:
            while a != 0 and a != root:
                a = m.body_parentid[a]
            return a == root

        link_of: dict[int, str] = {}
        bodies: dict[str, list[str]] = {"palm": [PALM_BODY]}
        for b in range(1, m.nbody):
            a = b
            while a != 0 and a != root and m.body_jntnum[a] == 0:
                a = m.body_parentid[a]
            if not under_root(a):
                continue  # not part of the hand
            name = "palm" if a == root else m.body(a).name
            link_of[b] = name
            if b != 0:
                bodies.setdefault(name, []).append(self._ns + m.body(b).name)
        self.link_names = tuple(bodies)
        self._link_bodies = {k: tuple(v) for k, v in bodies.items()}
        # DOF k moves link l when one of its joints is on the path from l's body to the root.
        moves = np.zeros((len(self.dof_names), len(self.link_names)), bool)
        for b, name in link_of.items():
            a = b
            while a != 0 and a != root:
                for jn in range(m.body_jntadr[a], m.body_jntadr[a] + m.body_jntnum[a]):
                    for k, dof in enumerate(self.description.dofs):
                        if m.joint(jn).name in dof.joints:
                            moves[k, self.link_names.index(name)] = True
                a = m.body_parentid[a]
        self._dof_links = [set(np.flatnonzero(moves[k]).tolist()) for k in range(len(self.dof_names))]

    def _motors(self, m: mujoco.MjModel) -> None:
        desc = self.description
        if desc.motor is not None:
            return
        if m.nu == 0:
            raise CgdbInputError(f"hand {desc.name!r}: {self.xml_path.name} has no actuator: give HandDescription.motor")
        for a in range(m.nu):
            name = m.actuator(a).name
            j = m.actuator_trnid[a, 0]
            if m.actuator_trntype[a] != mujoco.mjtTrn.mjTRN_JOINT or self._ns + m.joint(j).name not in self.joint_names:
                raise CgdbInputError(f"hand {desc.name!r}: actuator {name!r} drives no joint of a DOF: "
                                     "give HandDescription.motor instead")
            if m.actuator_gaintype[a] != mujoco.mjtGain.mjGAIN_FIXED or m.actuator_biastype[a] != mujoco.mjtBias.mjBIAS_AFFINE:
                raise CgdbInputError(f"hand {desc.name!r}: actuator {name!r} is not a position servo: "
                                     "give HandDescription.motor instead")

    def spec(self) -> mujoco.MjSpec:
        """The file under a mocap body ``palm`` at the palm frame, geoms as collision or visual."""
        child = mujoco.MjSpec.from_file(str(self.xml_path))
        if self.description.max_mesh_faces is not None:
            _lighten_meshes(child, self.xml_path, self.description.max_mesh_faces, self._light_meshes)
        for g in child.geoms:
            if g.contype or g.conaffinity:
                g.contype, g.conaffinity = 2, 1
                g.condim = 4
            else:
                g.contype = g.conaffinity = 0
        spec = mujoco.MjSpec()
        spec.compiler.autolimits = True
        palm = spec.worldbody.add_body(name=PALM_BODY, mocap=True)
        pos, quat = pose_to_mocap(np.linalg.inv(self._T_world_palm))  # the file's world frame in the palm frame
        frame = palm.add_frame(pos=pos.tolist(), quat=quat.tolist())
        spec.attach(child, prefix=self._ns, frame=frame)
        return spec

    def _self_collision_model(self) -> None:
        """The hand alone with its links colliding with each other as in the dynamic scene (bit 4;
        parent-child pairs and the file's excludes filtered), for static closing to stop a finger
        where it meets another (a thumb closing onto the index finger)."""
        spec = self.spec()
        for g in spec.geoms:
            if g.contype or g.conaffinity:
                g.contype |= 4
                g.conaffinity |= 4
        self._self_model = m = spec.compile()
        self._self_data = mujoco.MjData(m)
        self._self_qadr = np.array([m.joint(n).qposadr[0] for n in self.joint_names])
        link_of = {b: i for i, link in enumerate(self.link_names) for b in self._link_bodies[link]}
        self._self_geom_link = np.array([link_of.get(m.body(int(b)).name, -1) for b in m.geom_bodyid])

    def _touching_links(self, q: np.ndarray) -> set[tuple[int, int]]:
        """Pairs of hand links (a < b) that penetrate each other at joint angles ``q``."""
        m, d = self._self_model, self._self_data
        d.qpos[self._self_qadr] = q
        mujoco.mj_kinematics(m, d)
        mujoco.mj_collision(m, d)
        n = d.ncon
        if not n:
            return set()
        g, dist = d.contact.geom[:n], d.contact.dist[:n]
        links = self._self_geom_link[g[dist < 0]]
        return {(int(min(a, b)), int(max(a, b))) for a, b in links if a >= 0 and b >= 0}

    def link_bodies(self, link: str) -> tuple[str, ...]:
        return self._link_bodies[link]

    # --- kinematics and the planner's search space ---

    def joint_angles(self, dofs: np.ndarray) -> np.ndarray:
        return self._offset + self._gain @ np.asarray(dofs, float)

    def open_dofs(self, rng: np.random.Generator) -> np.ndarray:
        return np.zeros(self.n_dofs)

    def random_posture(self, rng: np.random.Generator, config) -> tuple[float, ...]:
        return tuple(float(x) for x in rng.uniform(0.0, self._posture_upper))

    def perturb_posture(self, posture: tuple[float, ...], rng: np.random.Generator, config) -> tuple[float, ...]:
        c = self._posture_upper
        step = rng.normal(size=len(posture)) * 0.25 * c if c.any() else np.zeros(len(posture))
        return tuple(float(x) for x in np.clip(np.asarray(posture) + step, 0.0, c))

    def dofs_from_posture(self, posture: tuple[float, ...]) -> np.ndarray:
        frac = np.clip(np.asarray(posture, float) @ self.eigengrasps, 0.0, 1.0)
        return frac * self.dof_upper

    def _corners(self, dofs: np.ndarray) -> np.ndarray:
        """The corners (8 g, 3) of every collision geom's bounding box, palm frame, at ``dofs``."""
        m, d = self.model, self._data
        d.qpos[self._qadr] = self.joint_angles(dofs)
        mujoco.mj_kinematics(m, d)
        signs = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)], float)
        out = []
        for g in self._collision:
            c, h = m.geom_aabb[g, :3], m.geom_aabb[g, 3:]
            R = d.geom_xmat[g].reshape(3, 3)
            out.append(d.geom_xpos[g] + (c + signs * h) @ R.T)
        return np.concatenate(out)

    def footprint(self) -> float:
        p = self._corners(np.zeros(self.n_dofs))
        return float(np.linalg.norm(p[:, :2], axis=1).max()) + self.description.clearance

    def reach(self, dofs: np.ndarray) -> float:
        return max(float(self._corners(dofs)[:, 2].max()), 0.0) + self.description.clearance

    # --- static closing ---

    def close_fingers(self, scene: GraspScene, dofs: np.ndarray, step: float,
                      tolerance: float) -> tuple[np.ndarray, np.ndarray]:
        """autoGrasp: every closing DOF at once, each stopping where one of its links touches."""
        upper = self.dof_upper
        q = np.array(dofs, float)
        moving = self._closes & (q < upper)

        # Links that already touch each other at the pre-grasp do not stop the closing.
        touching_at_start = self._touching_links(self.joint_angles(q))

        def blocked_by(qd: np.ndarray, which: np.ndarray) -> np.ndarray:
            angles = self.joint_angles(qd)
            scene.set_joint_angles(angles)
            links = set(scene.penetrating_links())
            for pair in self._touching_links(angles) - touching_at_start:
                links.update(pair)
            return np.array([bool(which[k] and self._dof_links[k] & links) for k in range(len(qd))])

        with scene.only_links():
            while moving.any():
                # Only the moving DOFs' links can newly penetrate: the others leave the query.
                scene.colliding_links(set().union(*(self._dof_links[k] for k in np.flatnonzero(moving))))
                new = np.where(moving, np.minimum(q + step, upper), q)
                blocked = blocked_by(new, moving)
                q = np.where(moving & ~blocked, new, q)
                if blocked.any():
                    lo, hi = q.copy(), new.copy()  # lo free, hi penetrates, for the blocked DOFs
                    while (blocked & (hi - lo > tolerance)).any():
                        mid = np.where(blocked, (lo + hi) / 2, q)
                        pen = blocked_by(mid, blocked)
                        hi = np.where(blocked & pen, mid, hi)
                        lo = np.where(blocked & ~pen, mid, lo)
                    q = np.where(blocked, lo, q)
                    moving &= ~blocked
                moving &= q < upper - 1e-12
        return q, self.joint_angles(q)

    # --- dynamic analysis ---

    def add_dynamics(self, spec: mujoco.MjSpec, physics: PhysicsOptions, prefix: str) -> None:
        """Velocity servos of ``motor`` on every closing joint (replacing the file's actuators) and
        stiff position servos without a force limit holding a posture DOF's joints (a thumb's
        swing) at the pre-grasp's angles; or the file's position servos as they are."""
        mo = self.description.motor
        if mo is None:
            return
        for a in list(spec.actuators):
            spec.delete(a)
        ours = prefix + self._ns
        for j in spec.joints:
            if j.name.startswith(ours):
                if mo.damping is not None:
                    j.damping = [mo.damping, 0.0, 0.0]
                if mo.armature is not None:
                    j.armature = mo.armature
        for k, d in enumerate(self.description.dofs):
            for j in d.joints:
                a = spec.add_actuator(name=prefix + self._ns + f"{j}_motor", target=prefix + self._ns + j,
                                      trntype=mujoco.mjtTrn.mjTRN_JOINT)
                if d.closes:
                    a.set_to_velocity(kv=mo.kv)
                    a.forcelimited = True
                    a.forcerange = [-mo.force, mo.force]
                else:  # a posture DOF (a thumb's swing) is held as a non-backdrivable drive holds it
                    a.set_to_position(kp=100.0 * mo.force, kv=mo.force)

    def controller(self, scene: GraspScene) -> Controller:
        return _ServoController(self, scene)


# A non-backdrivable drive's hold after a stall: stiffness (per N or N m of the motor's force, per
# m or rad) and the most it resists, in units of the force. 1 / 0.02: the servo's target lies 0.02
# rad (or 2 cm per 100 N) past the stall angle.
HOLD_STIFFNESS = 50.0
HOLD_FACTOR = 10.0


class _ServoController(Controller):
    """Closes every closing DOF: velocity servos at the motor's speed, or the file's position servos
    towards the fully closed posture (a posture DOF's servo holds the pre-grasp's value); a jaw that
    meets the object presses with its force limit. A non-backdrivable motor's joint that has
    stalled (slower than ``stall_speed`` for ``stall_time``, after ``arm_time``) is then held (see
    `MotorSpec`)."""

    def __init__(self, hand: MjcfHand, scene: GraspScene):
        from cgdb_mj.scene import HAND_PREFIX

        m = scene.model
        self.hand, self.scene = hand, scene
        motor = hand.description.motor
        closed = hand.joint_angles(hand.dof_upper * hand._closes)
        rate = hand._gain @ (hand._closes * (motor.speed if motor else 0.0))
        # Per actuator: the row of its joint in joint_names, and whether a closing DOF drives it.
        self.rows = np.array([hand.joint_names.index(m.joint(m.actuator_trnid[a, 0]).name.removeprefix(HAND_PREFIX))
                              for a in range(m.nu)], int)
        self.closing = (hand._gain[self.rows] != 0) @ hand._closes
        self.ctrl = rate[self.rows] if motor is not None else closed[self.rows]
        self.holds = motor is not None and not motor.backdrivable
        if self.holds:
            self.dof = scene.hand_dof_adr[self.rows]
            self.qpos = scene.qpos_adr[self.rows]
            self.sign = np.sign(rate[self.rows])  # the closing direction of each actuator's joint
            # The joint's limit in its closing direction: a held target never passes it (a servo
            # pressing into a limit chatters against the limit's soft constraint).
            jnt = m.actuator_trnid[:, 0]
            self.limit = np.where(self.sign > 0, m.jnt_range[jnt, 1], m.jnt_range[jnt, 0])
            self.velocity_params = (m.actuator_gainprm[:, :3].copy(), m.actuator_biasprm[:, :3].copy(),
                                    m.actuator_forcerange.copy())
            self.held = np.zeros(m.nu, bool)
            self.stall = np.zeros(m.nu)
        self.config = None

    def start(self, q0: np.ndarray, broken: np.ndarray, config) -> None:
        self.config = config
        self.scene.data.ctrl[:] = np.where(self.closing, self.ctrl, q0[self.rows])
        if self.holds:
            self.held[:] = False
            self.stall[:] = 0.0
            self.restore(np.full(len(self.rows), np.nan), 0)

    def update(self, t: float, dt: float, pressing_geoms: np.ndarray) -> bool:
        if not self.holds or t < self.config.arm_time:
            return False
        d = self.scene.data
        at_limit = np.abs(d.qpos[self.qpos] - self.limit) < 1e-3  # where a velocity servo chatters
        slow = self.closing & ~self.held & ((np.abs(d.qvel[self.dof]) < self.config.stall_speed) | at_limit)
        self.stall = np.where(slow, self.stall + dt, 0.0)
        newly = self.stall >= self.config.stall_time
        if not newly.any():
            return False
        targets = np.full(len(self.rows), np.nan)
        targets[self.held] = d.ctrl[self.held]
        pressed = d.qpos[self.qpos[newly]] + self.sign[newly] / HOLD_STIFFNESS
        limit, sign = self.limit[newly], self.sign[newly]
        targets[newly] = np.where(sign > 0, np.minimum(pressed, limit), np.maximum(pressed, limit))
        self.held |= newly
        d.ctrl[newly] = targets[newly]
        self.restore(targets, 0)
        return True

    def hand_state(self) -> tuple[np.ndarray, int]:
        """The held joints' servo targets (NaN where still closing), per actuator."""
        if not self.holds:
            return np.zeros(0), 0
        return np.where(self.held, self.scene.data.ctrl, np.nan), 0

    def restore(self, lock_angles: np.ndarray, actuator_disable: int) -> None:
        if not self.holds:
            return
        m = self.scene.model
        gain, bias, frange = self.velocity_params
        m.actuator_gainprm[:, :3], m.actuator_biasprm[:, :3], m.actuator_forcerange[:] = gain, bias, frange
        held = ~np.isnan(lock_angles)
        self.held = held.copy()
        if held.any():
            f = self.hand.description.motor.force
            kp = HOLD_STIFFNESS * f
            m.actuator_gainprm[held, 0] = kp
            m.actuator_biasprm[held, 1] = -kp
            m.actuator_forcerange[held] = [-HOLD_FACTOR * f, HOLD_FACTOR * f]

    def final_dofs(self, q: np.ndarray) -> np.ndarray:
        h = self.hand
        out = np.zeros(h.n_dofs)
        for k, dof in enumerate(h.description.dofs):
            r = h.joint_names.index(h._ns + dof.joints[0])
            out[k] = (q[r] - h._offset[r]) / h._gain[r, k]
        return out


def _lighten_meshes(spec: mujoco.MjSpec, xml_path: Path, max_faces: int, memo: dict) -> None:
    """Replace each mesh file of ``spec`` with more than ``max_faces`` faces by lighter vertices and
    faces given to MjSpec directly: a mesh of a colliding geom by its convex hull (exact: MuJoCo
    collides with the hull anyway), a visual mesh by its quadric decimation. Cached by content on
    disk, and in ``memo`` by (file, hull) for the hand's later specs."""
    colliding = {g.meshname for g in spec.geoms if g.type == mujoco.mjtGeom.mjGEOM_MESH and (g.contype or g.conaffinity)}
    base = xml_path.parent / (spec.meshdir or "")
    for mesh in spec.meshes:
        if not mesh.file:
            continue
        path = Path(mesh.file) if Path(mesh.file).is_absolute() else base / mesh.file
        hull = mesh.name in colliding
        arrays = memo.get((path, hull))
        if arrays is None:
            arrays = memo[path, hull] = _lightened(path, max_faces, hull)
        mesh.file = ""
        mesh.uservert = arrays["vertices"].ravel().tolist()
        mesh.userface = arrays["faces"].ravel().tolist()


def _lightened(path: Path, max_faces: int, hull: bool) -> dict[str, np.ndarray]:
    """One mesh file's lightened arrays (see `_lighten_meshes`), from the disk cache when there."""
    import trimesh

    from cgdb_mj import cache

    key = cache.content_key(np.frombuffer(path.read_bytes(), np.uint8), max_faces, hull, "hull-or-quadric-1")
    arrays = cache.load_arrays("hand_meshes", key)
    if arrays is None:
        tm = trimesh.load(path, force="mesh", process=True)
        if len(tm.faces) > max_faces:
            tm = tm.convex_hull if hull else tm.simplify_quadric_decimation(face_count=max_faces)
        arrays = {"vertices": np.asarray(tm.vertices, np.float64), "faces": np.asarray(tm.faces, np.int32)}
        cache.store_arrays("hand_meshes", key, arrays)
    return arrays


def _compile_file(path: Path, name: str) -> mujoco.MjModel:
    try:
        return mujoco.MjModel.from_xml_path(str(path))
    except Exception as exc:  # MuJoCo's parse and compile errors are plain ValueErrors with its message
        first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        raise CgdbInputError(f"hand {name!r}: {path.name} does not compile: {first}") from exc


def _unit(v: np.ndarray, what: str) -> np.ndarray:
    n = float(np.linalg.norm(v))
    if v.shape != (3,) or not math.isfinite(n) or n < 1e-9:
        raise CgdbInputError(f"{what} must be a non-zero 3-vector, got {v!r}")
    return v / n
