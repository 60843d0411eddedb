"""What every stage needs of a hand: the interface `Hand`, and the pose helpers all hands share.

Frames follow GraspIt!: the palm frame has its origin at the centre of the palm surface and +z is
the approach direction (out of the palm). A hand pose is ``T_object_palm`` (4, 4), the palm frame in
the object frame; every hand's MJCF (``Hand.spec``) has a mocap body named ``palm`` whose frame is
that palm frame, so a scene places the hand by setting one mocap pose.

A hand's DOFs are its postural degrees of freedom, ``dof_names`` order, each within
[``dof_lower``, ``dof_upper``] (rad for hinges, m for slides); by convention a closing DOF is
open at its lower limit and closes towards its upper limit. ``joint_angles(dofs)`` maps DOFs to the
hand's joints (``joint_names`` order) through the hand's couplings. ``link_names`` are the bodies
that may touch an object, the palm first; contacts report a link as an index into it.

What differs from hand to hand sits behind four methods:

- ``close_fingers``: static closing from a pre-grasp (GraspIt!'s autoGrasp; the Barrett adds its
  breakaway clutch);
- ``random_posture`` / ``perturb_posture`` / ``dofs_from_posture``: the pre-grasp postures the
  grasp planner searches (a synergy or eigengrasp span) and ``open_dofs`` those
  ``sample_pregrasps`` draws;
- ``footprint`` / ``reach``: how wide the open hand is around its approach axis and how far it
  reaches past the palm, so that the planner starts its approaches clear of the object;
- ``add_dynamics`` / ``controller``: the motors of the dynamic analysis and the controller that
  drives them (position or velocity servos with force limits, the Barrett's clutch).
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from typing import TYPE_CHECKING, Any

import mujoco
import numpy as np

from cgdb_mj.errors import CgdbInputError

if TYPE_CHECKING:
    from cgdb_mj.scene import GraspScene, PhysicsOptions

PALM_BODY = "palm"

# A hand's own search settings (`Hand.give_up_after`, `.max_candidates`, `.held_checks`), each
# raising the planner's where it is more (`planner.for_hand`): what a hand's stored grasps depend
# on besides the store's configuration.
SEARCH_SETTINGS = ("give_up_after", "max_candidates", "held_checks")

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


def dofs_within(dofs: Any, hand: str, names: tuple[str, ...], lower: np.ndarray, upper: np.ndarray,
                unit: str = "rad") -> np.ndarray:
    """``dofs`` as float64 (len(names),), or CgdbInputError naming ``hand``'s DOF outside its
    limits [``lower``, ``upper``] (``unit``)."""
    n = len(names)
    try:
        d = np.asarray(dofs, dtype=float)
    except (TypeError, ValueError) as exc:
        raise CgdbInputError(f"{hand} DOFs must be {n} finite values {names}, got "
                             f"{type(dofs).__name__} that is not numbers ({exc})") from exc
    if d.shape != (n,) or not np.all(np.isfinite(d)):
        shown = np.array2string(d.ravel()[:8], precision=4, max_line_width=10**6)  # one line, whatever its size
        raise CgdbInputError(f"{hand} DOFs must be {n} finite values {names}, got shape {d.shape}: {shown}")
    bad = (d < lower - 1e-9) | (d > upper + 1e-9)
    if bad.any():
        i = int(np.flatnonzero(bad)[0])
        raise CgdbInputError(f"{hand} DOF {names[i]}={d[i]:.4f} {unit} is outside [{lower[i]:.4f}, {upper[i]:.4f}]")
    return d


def pose_to_mocap(T: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Position (3,) and MuJoCo quaternion (w, x, y, z) of a 4x4 pose."""
    quat = np.empty(4)
    mujoco.mju_mat2Quat(quat, np.ascontiguousarray(T[:3, :3]).ravel())
    return T[:3, 3].copy(), quat


class Controller(ABC):
    """Drives a hand's motors in one dynamic scene (`cgdb_mj.dynamics`); made by `Hand.controller`.

    The simulation loop calls ``start`` once, then ``update`` after every ``check_every`` steps,
    and reads the hand's state back with ``final_dofs`` and ``hand_state``; the disturbance test
    puts a settled state back with ``restore``.
    """

    @abstractmethod
    def start(self, q0: np.ndarray, broken: np.ndarray, config) -> None:
        """Set the motors (and any model-level hand state) for a closing from joint angles ``q0``
        (``joint_names`` order) under ``config`` (`dynamics.DynamicsConfig`); ``broken``
        (n_clutches,) bool: clutches already disengaged."""

    def update(self, t: float, dt: float, pressing_geoms: np.ndarray) -> bool:
        """After a check at simulated time ``t`` s (``dt`` s since the last): react to the hand's
        state; ``pressing_geoms`` (p, 2) are the geom pairs of penetrating hand-object contacts.
        Returns True when the hand changed mode (then the settling clock restarts)."""
        return False

    @abstractmethod
    def final_dofs(self, q: np.ndarray) -> np.ndarray:
        """The DOFs (n_dofs,) of joint angles ``q`` reached by this closing (the simulation clips
        them to the hand's limits, which a joint pressed into its soft limit passes)."""

    @property
    def breakaway(self) -> np.ndarray:
        """(n_clutches,) bool: which clutches disengaged (empty for a hand without clutches)."""
        return np.zeros(0, bool)

    def hand_state(self) -> tuple[np.ndarray, int]:
        """Model-level state a settled data relies on: (lock angles, the motors' disabled groups)."""
        return np.zeros(0), 0

    def restore(self, lock_angles: np.ndarray, actuator_disable: int) -> None:
        """Put back what ``hand_state`` returned."""


class Hand(ABC):
    """A hand model: its MJCF, DOFs, couplings, planner search space, static closing and motors.

    Subclasses set the class or instance attributes below and implement the abstract methods;
    `cgdb_mj.hands.load` makes the shipped ones by name.
    """

    name: str
    dof_names: tuple[str, ...]
    dof_lower: np.ndarray
    dof_upper: np.ndarray
    joint_names: tuple[str, ...]
    link_names: tuple[str, ...]
    # Static closing: the DOF step and the bisection's tolerance (rad or m, the DOFs' unit), and the
    # smallest step allowed (keeps a closing to a few tens of thousands of collision queries).
    closing_step: float
    closing_tolerance: float
    min_closing_step: float
    dof_unit: str = "rad"
    # The widest convex part (m, in its narrowest direction) the open hand can take: wider objects
    # are not searched (`planner.PlannerConfig.max_part_width` bounds it too).
    max_part_width: float = float("inf")
    # The planner's random candidates (`planner`): "approach" lines towards the centre of mass (the
    # Barrett's), or "antipodal" jaws closing along a surface normal (a parallel jaw, palm +y).
    search: str = "approach"
    # The build stores only grasps that the dynamic analysis's squeeze protocol holds
    # (`build.held_check`): for a hand whose static closures often fail to hold (the Inspire's).
    grasps_must_hold: bool = False
    # The planner's patience on an object with no form closure yet: it gives up after this many
    # candidates or `planner.PlannerConfig.give_up_after`, whichever is more, for a hand whose
    # closures are rare (the Inspire's five fingers must all settle).
    give_up_after: int = 0
    # The planner's candidate budget per object (`planner.PlannerConfig.max_candidates`, or this
    # when more), and the build's held checks per model-scale (`planner.HELD_CHECKS`, or this when
    # more), for a hand whose closures rarely hold (the Inspire's).
    max_candidates: int = 0
    held_checks: int = 0
    # Clutches the dynamic controller may disengage (the Barrett's breakaway, one per finger).
    n_clutches: int = 0

    @property
    def n_dofs(self) -> int:
        return len(self.dof_names)

    @abstractmethod
    def spec(self) -> mujoco.MjSpec:
        """A fresh MjSpec of the hand alone, its palm a mocap body named ``palm`` at the palm frame."""

    def link_bodies(self, link: str) -> tuple[str, ...]:
        """The bodies of ``spec()`` that make up link ``link`` (by default the body of its name)."""
        return (link,)

    @abstractmethod
    def joint_angles(self, dofs: np.ndarray) -> np.ndarray:
        """Joint values (len(joint_names),) rad or m for DOFs (n_dofs,)."""

    def check_dofs(self, dofs: Any) -> np.ndarray:
        """DOFs (n_dofs,) as float64, or CgdbInputError naming the DOF outside its limits."""
        return dofs_within(dofs, self.name, self.dof_names, self.dof_lower, self.dof_upper, self.dof_unit)

    @abstractmethod
    def close_fingers(self, scene: GraspScene, dofs: np.ndarray, step: float,
                      tolerance: float) -> tuple[np.ndarray, np.ndarray]:
        """Close from pre-grasp DOFs ``dofs`` in ``scene`` (palm placed, object fixed): final DOFs
        (n_dofs,) and joint angles. Each closing DOF moves in steps of ``step``; a step that makes
        one of its links penetrate the object is bisected down to ``tolerance``."""

    @abstractmethod
    def open_dofs(self, rng: np.random.Generator) -> np.ndarray:
        """Random open pre-grasp DOFs (n_dofs,) for `grasping.sample_pregrasps`."""

    @abstractmethod
    def random_posture(self, rng: np.random.Generator, config) -> tuple[float, ...]:
        """A random pre-grasp posture of the planner's search space (`planner.PlannerConfig`)."""

    @abstractmethod
    def perturb_posture(self, posture: tuple[float, ...], rng: np.random.Generator, config) -> tuple[float, ...]:
        """A small random change of ``posture``, within the search space."""

    @abstractmethod
    def dofs_from_posture(self, posture: tuple[float, ...]) -> np.ndarray:
        """The DOFs (n_dofs,) of a posture."""

    @abstractmethod
    def footprint(self) -> float:
        """Radius (m) around the approach axis within which the open hand may touch an object."""

    @abstractmethod
    def reach(self, dofs: np.ndarray) -> float:
        """How far (m) past the palm surface, along the approach, the hand at ``dofs`` may touch."""

    @abstractmethod
    def add_dynamics(self, spec: mujoco.MjSpec, physics: PhysicsOptions, prefix: str) -> None:
        """Add the hand's parts of a dynamic scene to ``spec`` (the hand attached with ``prefix``):
        its motors, locks and the collision exclusions its links need."""

    @abstractmethod
    def controller(self, scene: GraspScene) -> Controller:
        """The controller of this hand's motors in the dynamic ``scene`` (made once per scene)."""

    def broken_clutches(self, q: np.ndarray) -> np.ndarray:
        """(n_clutches,) bool: the clutches that a static closing's joint values ``q`` show
        disengaged (a squeeze starts from them); none for a hand without clutches."""
        return np.zeros(self.n_clutches, bool)

    def __repr__(self) -> str:
        return f"<{type(self).__name__} {self.name!r}: {self.n_dofs} DOFs {self.dof_names}>"
