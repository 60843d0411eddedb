"""The Franka Emika Panda hand: a parallel-jaw gripper, from robosuite 1.5.2's MJCF (MIT licence,
``assets/hands/panda/README.md`` says what was copied and checked).

Palm frame (GraspIt!'s convention): origin at the centre of the hand's top face (z = 66 mm in the
file's hand frame, where the fingers come out), +z along the fingers (the approach), +y along the
jaws' travel. DOFs ``left`` and ``right`` (m, 0 open .. 0.04 closed): each finger's travel from
fully open (the jaws' inner faces 79 mm apart) towards the centre line. The real hand couples the
two fingers; the planner's posture moves them together and static closing lets each stop where
its pad touches (the object, or the arm's compliance, centres a real grasp).

Motors: velocity servos on both finger joints, closing at 0.05 m/s per finger, at most 70 N each
(the hand's published continuous grasp force; robosuite's file has 20 N position servos), gain
2000 N s/m (a stalled jaw presses with the full 70 N).
"""

from __future__ import annotations

from pathlib import Path

from cgdb_mj.hands.mjcf import DofSpec, HandDescription, MjcfHand, MotorSpec

ASSET = Path(__file__).resolve().parents[2] / "assets" / "hands" / "panda" / "panda_gripper.xml"
STROKE = 0.04  # m per finger (80 mm between open jaws' fingertips)

DESCRIPTION = HandDescription(
    name="panda",
    file=ASSET,
    root_body="right_gripper",
    palm_pos=(0.0, 0.0, 0.066),
    approach=(0.0, 0.0, 1.0),
    dofs=(
        DofSpec("left", ("finger_joint1",), STROKE, gains=(-1.0,), offsets=(STROKE,)),
        DofSpec("right", ("finger_joint2",), STROKE, gains=(1.0,), offsets=(-STROKE,)),
    ),
    motor=MotorSpec(speed=0.05, force=70.0, kv=2000.0),
    pregrasp_closure=0.0,
    closing_step=0.004,
    closing_tolerance=2e-5,
    # The open jaws are 79 mm apart: a convex part wider than that in every direction cannot fit.
    max_part_width=0.079,
    search="antipodal",
)


def panda_hand() -> MjcfHand:
    """The Panda hand (see the module docstring)."""
    return MjcfHand(DESCRIPTION)
