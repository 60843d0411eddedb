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

from pathlib import Path

import mujoco
import numpy as np

from cgdb_mj.errors import CgdbInputError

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
    try:
        d = np.asarray(dofs, dtype=float)
    except (TypeError, ValueError) as exc:
        raise CgdbInputError(f"Barrett DOFs must be 4 finite values {DOF_NAMES}, got {type(dofs).__name__} "
                             f"that is not numbers ({exc})") from exc
    if d.shape != (4,) or not np.all(np.isfinite(d)):
        raise CgdbInputError(f"Barrett DOFs must be 4 finite values {DOF_NAMES}, got {d!r}")
    bad = (d < DOF_LOWER - 1e-9) | (d > DOF_UPPER + 1e-9)
    if bad.any():
        i = int(np.flatnonzero(bad)[0])
        raise CgdbInputError(
            f"Barrett DOF {DOF_NAMES[i]}={d[i]:.4f} rad is outside [{DOF_LOWER[i]:.4f}, {DOF_UPPER[i]:.4f}]"
        )
    return d


_EYE3 = np.eye(3)
_ORTHO_TOL = 1e-6 + 1e-5 * _EYE3
_LAST_ROW = np.array([0.0, 0.0, 0.0, 1.0])
_LAST_ROW_TOL = 1e-8 + 1e-5 * _LAST_ROW


def check_pose(T: np.ndarray, what: str = "T_object_palm") -> np.ndarray:
    """A rigid 4x4 transform as float64, or CgdbInputError saying what is wrong with it."""
    try:
        T = np.asarray(T, dtype=float)
    except (TypeError, ValueError) as exc:
        raise CgdbInputError(f"{what} must be a finite 4x4 matrix of numbers ({exc})") from exc
    if T.shape != (4, 4) or not np.all(np.isfinite(T)):
        raise CgdbInputError(f"{what} must be a finite 4x4 matrix, got shape {T.shape}")
    R = T[:3, :3]
    # np.allclose's tests (atol 1e-6 and 1e-8, rtol 1e-5) written out: ten times cheaper on 3x3
    # arrays, and this runs once or twice per grasp.
    if (not (np.abs(R @ R.T - _EYE3) <= _ORTHO_TOL).all() or np.linalg.det(R) < 0
            or not (np.abs(T[3] - _LAST_ROW) <= _LAST_ROW_TOL).all()):
        raise CgdbInputError(f"{what} must be a rigid transform (orthonormal rotation, last row 0 0 0 1)")
    return T


def pose_to_mocap(T: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Position (3,) and MuJoCo quaternion (w, x, y, z) of a 4x4 pose."""
    quat = np.empty(4)
    mujoco.mju_mat2Quat(quat, np.ascontiguousarray(T[:3, :3]).ravel())
    return T[:3, 3].copy(), quat


class BarrettHand:
    """The BH8-280 loaded from its MJCF: limits, eigengrasps, kinematics, and a spec to compose scenes.

    The palm is a mocap body, so a scene places the hand by setting its mocap pose; the object
    stays at the world origin and the world frame is the object frame.
    """

    dof_names = DOF_NAMES
    link_names = LINK_NAMES
    joint_names = JOINT_NAMES
    dof_lower = DOF_LOWER
    dof_upper = DOF_UPPER
    eigengrasps = EIGENGRASPS
    eigengrasp_origin = EIGENGRASP_ORIGIN

    def __init__(self, xml_path: str | Path = ASSET):
        path = Path(xml_path)
        if not path.is_file():
            raise CgdbInputError(f"Barrett hand MJCF not found at {path}")
        self.xml_path = path
        self.model = mujoco.MjModel.from_xml_path(str(path))
        self._data = mujoco.MjData(self.model)
        self._qadr = np.array([self.model.joint(n).qposadr[0] for n in JOINT_NAMES])
        self._tips = np.array([self.model.site(f"{f}_tip").id for f in FINGERS])

    def spec(self) -> mujoco.MjSpec:
        """A fresh MjSpec of the hand alone, to attach into a scene."""
        return mujoco.MjSpec.from_file(str(self.xml_path))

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
