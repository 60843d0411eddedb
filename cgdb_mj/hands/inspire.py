"""The Inspire five-finger right hand (RH56 series), from robosuite 1.5.2's MJCF (MIT licence,
``assets/hands/inspire/README.md`` says what was copied and checked).

Palm frame (GraspIt!'s convention): origin at the centre of the palm's inner face, +z out of the
palm (the approach: the side the fingers curl towards), +y along the fingers, towards the tips.

DOFs, as the real hand's six linear actuators, each a fraction of its range (0 open .. 1 closed):
``thumb_rotate`` (the thumb's swing into opposition, a posture DOF that closing holds),
``thumb`` (its three flexion joints together), ``index``, ``middle``, ``ring``, ``pinky`` (each
finger's two joints together, in the ratio of their ranges, as the real hand's linkage couples
them). The planner searches two eigengrasps: the thumb's opposition and the closure of all five.

Motors: velocity servos on every flexion joint closing the whole range in 1 s, at most 1 N m per
joint (about 20 N at a fingertip 5 cm from its knuckle, the order of the RH56 series' grip force;
our choice, robosuite's file has 20 N m position servos), gain 5 N m s/rad; the thumb's swing is
held at the pre-grasp's angle by a stiff position servo without a force limit (the real drives
are lead screws, not backdrivable). Joint damping 0.05 N m s/rad (the file's
1 N m s/rad would cap a free finger at 1 rad/s) and armature 0.01 kg m² (the geared linear
actuators' reflected inertia; without it the light links chatter and eject the object): both our
choices, measured on three model-scales (``assets/hands/inspire/README.md``). The CAD meshes (225,000
faces) are lightened when the hand is built: each collision mesh becomes its convex hull (exact,
MuJoCo collides with the hull), each visual mesh is decimated to 2,000 faces.
"""

from __future__ import annotations

from pathlib import Path

from cgdb_mj.hands.mjcf import DofSpec, HandDescription, MjcfHand, MotorSpec

ASSET = Path(__file__).resolve().parents[2] / "assets" / "hands" / "inspire" / "inspire_right_hand.xml"


def _finger(name: str, joints: tuple[str, ...], ranges: tuple[float, ...]) -> DofSpec:
    return DofSpec(name, tuple(f"joint_r_{j}" for j in joints), 1.0, gains=ranges)


DESCRIPTION = HandDescription(
    name="inspire",
    file=ASSET,
    root_body="right_hand",
    # In the root body's frame: the palm's inner face is x = -23 mm, the fingers grow along -y from
    # the wrist (y = 0) to their knuckles (y = -100 mm), and curl towards -x.
    palm_pos=(-0.023, -0.06, 0.0),
    approach=(-1.0, 0.0, 0.0),
    closing_axis=(0.0, -1.0, 0.0),
    dofs=(
        DofSpec("thumb_rotate", ("joint_r_thumb_proximal_1",), 1.0, gains=(1.30,), closes=False),
        _finger("thumb", ("thumb_proximal_2", "thumb_middle", "thumb_distal"), (0.68, 0.68, 0.77)),
        _finger("index", ("index_proximal", "index_distal"), (1.62, 1.82)),
        _finger("middle", ("middle_proximal", "middle_distal"), (1.62, 1.82)),
        _finger("ring", ("ring_proximal", "ring_distal"), (1.62, 1.75)),
        _finger("pinky", ("pinky_proximal", "pinky_distal"), (1.62, 1.87)),
    ),
    motor=MotorSpec(speed=1.0, force=1.0, kv=5.0, damping=0.05, armature=0.01, backdrivable=False),
    eigengrasps=((1.0, 0, 0, 0, 0, 0), (0, 1.0, 1.0, 1.0, 1.0, 1.0)),
    posture_ranges=(1.0, 0.3),
    closing_step=0.02,
    closing_tolerance=1e-4,
    min_closing_step=1e-4,
    dof_unit="fraction of range",
    max_mesh_faces=2000,
    # The opposed, open thumb's tip stands 90 mm in front of the palm: a convex part wider than
    # that less 5 mm in every direction cannot be wrapped between them.
    max_part_width=0.085,
    # Half its static closures do not hold once the fingers push (docs/hands.md): the build keeps
    # only those that hold.
    grasps_must_hold=True,
    # A five-finger closure is rare: on 12 of 14 objects where 300 candidates found none, 1000 found
    # 15 grasps (benchmarks/bench_give_up.py, docs/hands.md).
    give_up_after=1000,
    # Of the 23 default-database model-scales where 1000 candidates and 60 held checks kept fewer
    # than 5 grasps, 16 reach 5 with 3000 and 120 (benchmarks/bench_hand_budget.py, docs/hands.md).
    max_candidates=3000,
    held_checks=120,
)


def inspire_hand() -> MjcfHand:
    """The Inspire right hand (see the module docstring)."""
    return MjcfHand(DESCRIPTION)
