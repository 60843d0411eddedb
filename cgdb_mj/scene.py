"""MJCF scenes that host the hand and an object, composed with MjSpec.

The object sits at the world origin, so the world frame is the object frame; the hand's palm is a
mocap body placed at ``T_object_palm``. The object is fixed (static analysis) or free (dynamic
analysis). Hand geoms collide only with object geoms (contype/conaffinity bits), so finger-finger
and finger-palm overlaps never stop a finger.
"""

from __future__ import annotations

import mujoco
import numpy as np

from cgdb_mj.hands.barrett import JOINT_NAMES, LINK_NAMES, BarrettHand, check_pose, pose_to_mocap
from cgdb_mj.objects import ObjectModel

HAND_PREFIX = "hand/"
OBJECT_BODY = "object"
# Distance (m) within which a hand link counts as touching the object; MuJoCo reports contacts up
# to this separation because it is the geoms' margin.
TOUCH_DISTANCE = 1e-3


class GraspScene:
    """A compiled hand + object model and its data. Close it (or use ``with``) when done.

    Geometry queries are kinematic (``mj_kinematics`` + ``mj_collision``): no time stepping, which
    is what static analysis needs and what makes it fast.
    """

    def __init__(self, hand: BarrettHand, obj: ObjectModel, *, free_object: bool = False):
        self.hand = hand
        self.obj = obj
        self.free_object = free_object
        spec = mujoco.MjSpec()
        spec.option.gravity = [0.0, 0.0, 0.0]
        spec.attach(hand.spec(), prefix=HAND_PREFIX, frame=spec.worldbody.add_frame())
        for g in spec.geoms:
            g.margin = TOUCH_DISTANCE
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
        self.model = spec.compile()
        self.data = mujoco.MjData(self.model)
        m = self.model
        self.qpos_adr = np.array([m.joint(HAND_PREFIX + n).qposadr[0] for n in JOINT_NAMES])
        self._proximal_adr = self.qpos_adr[[1, 4, 6]]
        self._distal_adr = self.qpos_adr[[2, 5, 7]]
        self.mocap_id = m.body(HAND_PREFIX + "palm").mocapid[0]
        # geom -> hand link index (LINK_NAMES), -1 for object geoms.
        body_link = {m.body(HAND_PREFIX + n).id: i for i, n in enumerate(LINK_NAMES)}
        body_link[m.body(HAND_PREFIX + "palm").id] = LINK_NAMES.index("palm")
        self.geom_link = np.array([body_link.get(int(b), -1) for b in m.geom_bodyid])
        self.object_body = m.body(OBJECT_BODY).id
        self.is_object_geom = m.geom_bodyid == self.object_body
        # One contact per convex pair while searching (fast); patches only when asked for.
        self._multiccd_off = int(mujoco.mjtDisableBit.mjDSBL_MULTICCD)
        m.opt.disableflags |= self._multiccd_off

    def set_palm_pose(self, T_object_palm: np.ndarray) -> None:
        """Place the palm frame at ``T_object_palm`` (4, 4) in the object frame."""
        pos, quat = pose_to_mocap(check_pose(T_object_palm))
        self.data.mocap_pos[self.mocap_id] = pos
        self.data.mocap_quat[self.mocap_id] = quat

    def set_palm_position(self, position: np.ndarray) -> None:
        """Move the palm frame's origin to ``position`` (3,) m, object frame, keeping its orientation."""
        self.data.mocap_pos[self.mocap_id] = position

    def set_joint_angles(self, q: np.ndarray) -> None:
        """Set the hand's 8 joint angles (JOINT_NAMES order, rad)."""
        self.data.qpos[self.qpos_adr] = q

    def set_finger_angles(self, proximal: np.ndarray, distal: np.ndarray) -> None:
        """Set the proximal and distal joint angles (3,) each, rad, fingers F1 F2 F3; the spread stays."""
        self.data.qpos[self._proximal_adr] = proximal
        self.data.qpos[self._distal_adr] = distal

    def contacts(self, *, patches: bool = False) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Hand-object contacts at the current configuration, within TOUCH_DISTANCE.

        Returns ``link`` (n,) int (LINK_NAMES index), ``dist`` (n,) m (negative = penetration),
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
        n = d.ncon
        if n == 0:
            return np.empty(0, int), np.empty(0), np.empty((0, 3)), np.empty((0, 3))
        con = d.contact
        g = con.geom[:n]
        obj_first = self.is_object_geom[g[:, 0]]
        hand_geom = np.where(obj_first, g[:, 1], g[:, 0])
        # MuJoCo's normal points from geom1 to geom2; flip it where the object is geom1.
        normals = con.frame[:n, :3] * np.where(obj_first, -1.0, 1.0)[:, None]
        return self.geom_link[hand_geom], con.dist[:n].copy(), con.pos[:n].copy(), normals

    def link_distances(self) -> np.ndarray:
        """Smallest hand-object distance per link (len(LINK_NAMES),) in m; inf where none is within
        TOUCH_DISTANCE."""
        m, d = self.model, self.data
        mujoco.mj_kinematics(m, d)
        mujoco.mj_collision(m, d)
        out = np.full(len(LINK_NAMES), np.inf)
        n = d.ncon
        if n:
            # Hand geoms only ever touch object geoms, so the larger link index of a pair is the hand's.
            con = d.contact
            np.minimum.at(out, self.geom_link[con.geom[:n]].max(axis=1), con.dist[:n])
        return out

    def close(self) -> None:
        """Release the model and data."""
        self.model = self.data = None

    def __enter__(self) -> GraspScene:
        return self

    def __exit__(self, *exc) -> None:
        self.close()
