"""The hand interface: the registry, the Panda gripper through every stage, hands from MJCF / URDF."""

from __future__ import annotations

import dataclasses
import json
import re
from dataclasses import replace

import mujoco
import numpy as np
import pytest
import trimesh

from cgdb_mj import CgdbInputError, ObjectModel, dynamic_grasp, plan_grasps, PlannerConfig, static_grasp
from cgdb_mj import hands
from cgdb_mj.dynamics import dynamic_scene
from cgdb_mj.hands import DofSpec, HandDescription, MjcfHand, MotorSpec
from cgdb_mj.hands.files import read_description
from cgdb_mj.hands.panda import DESCRIPTION as PANDA
from cgdb_mj.masses import with_mass
from cgdb_mj.scene import PhysicsOptions

# Palm above the object looking down (approach -z of the object), the jaws' travel along object x.
DOWN = np.array([[0.0, 1.0, 0.0, 0.0], [1.0, 0.0, 0.0, 0.0], [0.0, 0.0, -1.0, 0.0], [0.0, 0.0, 0.0, 1.0]])
OPENING = 0.079  # m between the Panda's open pads


def box(x, y, z, name="box") -> ObjectModel:
    b = trimesh.creation.box((x, y, z))
    return ObjectModel.from_parts(b, ((np.asarray(b.vertices), np.asarray(b.faces, np.int32)),), name)


def above(obj: ObjectModel, height: float, shift=(0.0, 0.0)) -> np.ndarray:
    T = DOWN.copy()
    T[:3, 3] = [shift[0], shift[1], obj.extents[2] / 2 + height]
    return T


@pytest.fixture(scope="module")
def panda():
    return hands.load("panda")


def test_registry_names_and_load():
    assert hands.names() == ("barrett", "panda", "inspire")
    assert isinstance(hands.load("barrett"), hands.BarrettHand)
    for name in hands.names():
        h = hands.load(name)
        assert isinstance(h, hands.Hand) and h.name == name
    with pytest.raises(CgdbInputError, match="unknown hand 'robotiq'.*barrett, panda, inspire"):
        hands.load("robotiq")


def test_panda_palm_frame_and_open_pads(panda):
    """GraspIt!'s frame: the pads face each other across palm y, 79 mm apart when open, centred on
    the approach axis 19-35 mm past the palm surface."""
    m, d = panda.model, mujoco.MjData(panda.model)
    for dofs, gap in ((np.zeros(2), OPENING), (np.array([0.02, 0.01]), OPENING - 0.03)):
        d.qpos[:] = panda.joint_angles(dofs)
        mujoco.mj_kinematics(m, d)
        pads = [m.geom(f"panda/finger{i}_pad_collision").id for i in (1, 2)]
        y = d.geom_xpos[pads, 1]
        inner = np.abs(y) - 0.004  # the pad boxes are 8 mm thick across the travel
        assert y[0] > 0 > y[1]
        assert inner.sum() == pytest.approx(gap, abs=1e-4)
        np.testing.assert_allclose(d.geom_xpos[pads, 0], 0.0, atol=1e-6)
        np.testing.assert_allclose(d.geom_xpos[pads, 2], 0.0274, atol=5e-4)
    assert panda.reach(np.zeros(2)) == pytest.approx(0.040 + 0.005 + 0.0035, abs=1e-3)


@pytest.mark.parametrize("width", [0.02, 0.0333, 0.04, 0.06])  # 33.3 mm: a contact off the bisection's dyadic points
def test_panda_jaws_close_on_the_object_sides(panda, width):
    obj = box(width, 0.05, 0.08)
    r = static_grasp(panda, obj, above(obj, 0.03), np.zeros(2))
    assert r.valid and r.form_closure
    np.testing.assert_allclose(r.dofs, (OPENING - width) / 2, atol=2e-4)
    assert set(r.contact_link_names) == {"leftfinger", "rightfinger"}
    # Contacts on the box's two x faces, normals pointing into it.
    assert np.allclose(np.abs(r.contact_points[:, 0]), width / 2, atol=1e-3)
    assert np.all(r.contact_normals[:, 0] * np.sign(r.contact_points[:, 0]) < -0.9)
    # Each jaw stopped within the closing tolerance of touching: one tolerance more and it penetrates.
    from cgdb_mj.grasping import static_scene

    scene = static_scene(panda, obj)
    scene.set_palm_pose(r.T_object_palm)
    for k, link in enumerate(("leftfinger", "rightfinger")):
        dofs = r.dofs.copy()
        dofs[k] += panda.closing_tolerance
        scene.set_joint_angles(panda.joint_angles(dofs))
        assert scene.penetrating_links() == {panda.link_names.index(link)}
    scene.set_joint_angles(r.joint_angles)  # ... and where it stopped, it does not
    assert scene.link_distances().min() >= -1e-7


def test_contact_patches_where_they_are_asked_for(panda):
    """A flat pad on a flat face touches along a patch (multi-CCD): `contacts(patches=True)`, what
    a static grasp's contacts are, and a dynamic scene with `PhysicsOptions.multiccd` on (the
    default) give several points per jaw; a plain query and a dynamic scene with it off, fewer."""
    from cgdb_mj.grasping import static_scene

    obj = box(0.04, 0.05, 0.08)
    T, q = above(obj, 0.03), panda.joint_angles(np.full(2, (OPENING - 0.04) / 2 - 1e-4))  # pads 0.1 mm off
    scene = static_scene(panda, obj)
    scene.set_palm_pose(T)
    scene.set_joint_angles(q)
    plain, patches = (np.bincount(scene.contacts(patches=p)[0], minlength=3)[1:] for p in (False, True))
    assert np.all(plain >= 1) and np.all(patches >= 2 * plain)
    per_jaw = []
    for multiccd in (True, False):
        dyn = dynamic_scene(panda, obj, replace(PhysicsOptions(), multiccd=multiccd))
        dyn.set_palm_pose(T)
        dyn.set_joint_angles(q)
        per_jaw.append(np.bincount(dyn.touching_contacts()[0], minlength=3)[1:])
    np.testing.assert_array_equal(per_jaw, [patches, plain])


def test_panda_off_centre_each_jaw_stops_at_its_side(panda):
    obj = box(0.04, 0.05, 0.08)
    r = static_grasp(panda, obj, above(obj, 0.03, shift=(0.01, 0.0)), np.zeros(2))
    # The palm 1 cm towards +x: the jaw on +x (palm +y... object +x) travels 1 cm less.
    assert r.form_closure
    assert sorted(r.dofs) == pytest.approx([0.0195 - 0.01, 0.0195 + 0.01], abs=2e-4)


def test_panda_too_wide_and_in_collision(panda):
    wide = box(0.10, 0.05, 0.08)
    r = static_grasp(panda, wide, above(wide, 0.05), np.zeros(2))
    assert r.valid and not r.form_closure  # the fingers close above the box, on nothing
    r = static_grasp(panda, wide, above(wide, -0.01), np.zeros(2))
    assert not r.valid


def test_panda_dynamic_grasp_holds_with_its_force_limit(panda):
    """70 N per jaw and μ 0.5 hold a 1 kg box against 10 m/s² in all six directions; 0.5 N cannot."""
    obj = with_mass(box(0.04, 0.05, 0.08), 1.0)
    T = above(obj, 0.03)
    for protocol in ("squeeze", "paper"):
        res = dynamic_grasp(panda, obj, T, np.zeros(2), protocol=protocol, disturb=True)
        assert res.held and res.directions_held == 6, (protocol, res.reason)
        np.testing.assert_allclose(res.dofs, 0.0195, atol=1e-3)
        assert res.max_penetration < 1.5e-3 and res.breakaway.shape == (0,)
    weak = MjcfHand(replace(PANDA, motor=replace(PANDA.motor, force=0.5)))
    res = dynamic_grasp(weak, obj, T, np.zeros(2), protocol="squeeze", disturb=True)
    assert res.directions_held < 6


@pytest.mark.parametrize("name", ["panda", "inspire"])
def test_shipped_hand_no_self_penetration_open(name):
    h = hands.load(name)
    sc = dynamic_scene(h, box(0.04, 0.05, 0.08), PhysicsOptions())
    T = np.eye(4)
    T[:3, 3] = [1.0, 1.0, 1.0]  # far from the object
    sc.set_palm_pose(T)
    sc.set_joint_angles(h.joint_angles(np.zeros(h.n_dofs)))
    mujoco.mj_forward(sc.model, sc.data)
    assert sc.data.ncon == 0


def test_panda_planner_finds_distinct_grasps(panda):
    p = plan_grasps(panda, box(0.04, 0.05, 0.08), PlannerConfig(max_candidates=300, seed=0))
    assert p.n_grasps >= 5 and np.all(p.epsilon > 0)
    assert p.pregrasp_dofs.shape == (p.n_grasps, 2) and np.all(p.pregrasp_dofs == 0)
    assert not plan_grasps(panda, box(0.12, 0.12, 0.12), PlannerConfig(max_candidates=50)).n_grasps


URDF = """<robot name="jaw">
  <link name="base">
    <inertial><mass value="0.5"/><inertia ixx="1e-3" iyy="1e-3" izz="1e-3" ixy="0" ixz="0" iyz="0"/></inertial>
    <collision><origin xyz="0 0 -0.02"/><geometry><box size="0.04 0.12 0.04"/></geometry></collision>
  </link>
  <link name="left">
    <inertial><mass value="0.05"/><inertia ixx="1e-5" iyy="1e-5" izz="1e-5" ixy="0" ixz="0" iyz="0"/></inertial>
    <collision><origin xyz="0 0 0.03"/><geometry><box size="0.02 0.01 0.06"/></geometry></collision>
  </link>
  <link name="right">
    <inertial><mass value="0.05"/><inertia ixx="1e-5" iyy="1e-5" izz="1e-5" ixy="0" ixz="0" iyz="0"/></inertial>
    <collision><origin xyz="0 0 0.03"/><geometry><box size="0.02 0.01 0.06"/></geometry></collision>
  </link>
  <joint name="left_slide" type="prismatic"><parent link="base"/><child link="left"/><origin xyz="0 0.05 0"/>
    <axis xyz="0 -1 0"/><limit lower="0" upper="0.045" effort="50" velocity="0.1"/></joint>
  <joint name="right_slide" type="prismatic"><parent link="base"/><child link="right"/><origin xyz="0 -0.05 0"/>
    <axis xyz="0 1 0"/><limit lower="0" upper="0.045" effort="50" velocity="0.1"/></joint>
</robot>
"""


def urdf_description(tmp_path, **changes) -> HandDescription:
    path = tmp_path / "jaw.urdf"
    path.write_text(URDF)
    base = HandDescription(name="jaw", file=path, root_body="world",
                           dofs=(DofSpec("left", ("left_slide",), 0.045), DofSpec("right", ("right_slide",), 0.045)),
                           motor=MotorSpec(speed=0.05, force=40.0, kv=1000.0))
    return replace(base, **changes)


def test_urdf_hand_grasps(tmp_path):
    """A lab's own gripper from a URDF: the jaws' inner faces start 9 cm apart, a 3 cm box is
    gripped after 3 cm of travel each, and the motors hold it."""
    h = MjcfHand(urdf_description(tmp_path))
    assert h.link_names == ("palm", "left", "right")
    obj = box(0.03, 0.03, 0.08)
    T = np.eye(4)
    T[:3, :3] = np.diag([1.0, -1.0, -1.0])
    T[:3, 3] = [0, 0, 0.08]
    r = static_grasp(h, obj, T, np.zeros(2))
    assert r.form_closure
    np.testing.assert_allclose(r.dofs, 0.03, atol=2e-4)
    assert dynamic_grasp(h, obj, T, np.zeros(2), protocol="squeeze").held


def test_urdf_hand_extent_and_palm_frame_from_its_boxes(tmp_path):
    """The jaw's palm frame is the URDF's turned half a turn about z (+y along the left slide's
    axis, URDF -y), so its left finger sits at palm y = -5 cm. The footprint and reach come from
    the file's boxes: the base's corner (20, 60) mm out from the approach axis and the fingers'
    tops 60 mm past the palm, plus the 5 mm clearance. A closing axis given with a component
    along the approach is taken across it: the same hand."""
    h = MjcfHand(urdf_description(tmp_path))
    d = mujoco.MjData(h.model)
    mujoco.mj_kinematics(h.model, d)
    left = d.body("jaw/left").xpos
    np.testing.assert_allclose(left, [0.0, -0.05, 0.0], atol=1e-9)
    assert h.footprint() == pytest.approx(np.hypot(0.02, 0.06) + 0.005, abs=1e-9)
    for dofs in (np.zeros(2), np.array([0.045, 0.01])):
        assert h.reach(dofs) == pytest.approx(0.06 + 0.005, abs=1e-9)
    slanted = MjcfHand(urdf_description(tmp_path, closing_axis=(0.0, -1.0, 0.3)))
    ds = mujoco.MjData(slanted.model)
    mujoco.mj_kinematics(slanted.model, ds)
    np.testing.assert_allclose(ds.geom_xpos, d.geom_xpos, atol=1e-9)
    np.testing.assert_allclose(ds.geom_xmat, d.geom_xmat, atol=1e-9)


SITE_JAW = """<mujoco model="sitejaw"><worldbody><body name="base">
  <geom type="box" size="0.02 0.06 0.02" pos="0 0 -0.02"/>
  <site name="tcp" pos="0 0 0.01" xyaxes="0 0 1 1 0 0"/>
  <body name="left" pos="0 0.05 0"><joint name="left_slide" type="slide" axis="0 -1 0" range="0 0.045"/>
    <geom type="box" size="0.01 0.005 0.03" pos="0 0 0.03"/></body>
  <body name="right" pos="0 -0.05 0"><joint name="right_slide" type="slide" axis="0 1 0" range="0 0.045"/>
    <geom type="box" size="0.01 0.005 0.03" pos="0 0 0.03"/></body>
</body></worldbody></mujoco>"""


def test_a_palm_site_is_the_palm_frame(tmp_path):
    """With ``palm_site`` the palm frame is that site's: here 1 cm above the base, its x along the
    file's z and its y along the file's x (so the approach, its z, is the file's +y), so the left
    finger's body, at (0, 5, 0) cm in the file, is at (-1, 0, 5) cm in the palm frame."""
    path = tmp_path / "sitejaw.xml"
    path.write_text(SITE_JAW)
    h = MjcfHand(HandDescription(name="sitejaw", file=path, root_body="base", palm_site="tcp",
                                 dofs=(DofSpec("left", ("left_slide",), 0.045), DofSpec("right", ("right_slide",), 0.045)),
                                 motor=MotorSpec(speed=0.05, force=40.0, kv=1000.0)))
    d = mujoco.MjData(h.model)
    mujoco.mj_kinematics(h.model, d)
    np.testing.assert_allclose(d.body("sitejaw/left").xpos, [-0.01, 0.0, 0.05], atol=1e-9)
    np.testing.assert_allclose(d.body("sitejaw/right").xpos, [-0.01, 0.0, -0.05], atol=1e-9)
    # Its extent in that turned frame: the base's corner (file z, x) = (-4, 2) cm is 5 cm down the
    # palm's x from the site, 2 cm along its y; the base's end at file y = 6 cm the furthest ahead.
    assert h.footprint() == pytest.approx(np.hypot(0.05, 0.02) + 0.005, abs=1e-9)
    assert h.reach(np.zeros(2)) == pytest.approx(0.06 + 0.005, abs=1e-9)


def test_a_motors_damping_and_armature_replace_the_files(tmp_path):
    """`MotorSpec.damping` and `.armature` are every hand joint's in the dynamic scene."""
    motor = MotorSpec(speed=0.05, force=40.0, kv=1000.0, damping=0.3, armature=0.02)
    h = MjcfHand(urdf_description(tmp_path, motor=motor))
    sc = dynamic_scene(h, box(0.03, 0.03, 0.08), PhysicsOptions())
    np.testing.assert_array_equal(sc.model.dof_damping[sc.hand_dof_adr], 0.3)
    np.testing.assert_array_equal(sc.model.dof_armature[sc.hand_dof_adr], 0.02)


def test_links_that_overlap_at_the_pregrasp_do_not_stop_the_closing(tmp_path):
    """Each jaw carries a plate behind the palm, the two overlapping whatever the travel (as
    interleaved links may): a pair touching at the pre-grasp does not stop a closing, so the jaws
    still close 3 cm each onto the 3 cm box, as the plain jaw's do (`test_urdf_hand_grasps`)."""
    def plate(xyz, size):
        return f'    <collision><origin xyz="{xyz}"/><geometry><box size="{size}"/></geometry></collision>\n  </link>\n'

    urdf = URDF.replace('  </link>\n  <link name="right">', plate("0 -0.05 -0.045", "0.01 0.12 0.004") + '  <link name="right">')
    urdf = urdf.replace('  </link>\n  <joint name="left_slide"', plate("0 0 -0.045", "0.01 0.02 0.004") + '  <joint name="left_slide"')
    path = tmp_path / "plates.urdf"
    path.write_text(urdf)
    h = MjcfHand(urdf_description(tmp_path, file=path))
    assert h.link_names == ("palm", "left", "right")
    T = np.eye(4)
    T[:3, :3] = np.diag([1.0, -1.0, -1.0])
    T[:3, 3] = [0, 0, 0.08]
    r = static_grasp(h, box(0.03, 0.03, 0.08), T, np.zeros(2))
    assert r.form_closure
    np.testing.assert_allclose(r.dofs, 0.03, atol=2e-4)


@pytest.mark.parametrize("changes, message", [
    ({"root_body": "base_link"}, "has no body 'base_link'"),
    ({"palm_site": "tcp"}, "has no site 'tcp'"),
    ({"dofs": (DofSpec("left", ("left_slide",), 0.045), DofSpec("right", ("rigth_slide",), 0.045))},
     "has no joint 'rigth_slide'"),
    ({"dofs": (DofSpec("left", ("left_slide",), 0.045),)}, r"joints \['right_slide'\] are driven by no DOF"),
    ({"dofs": (DofSpec("left", ("left_slide",), 0.045, closes=False),
               DofSpec("right", ("right_slide",), 0.045, closes=False))}, "has no closing DOF"),
    ({"motor": None}, "has no actuator: give HandDescription.motor"),
    ({"file": "missing.urdf"}, "file not found"),
])
def test_bad_descriptions_are_one_line_errors(tmp_path, changes, message):
    with pytest.raises(CgdbInputError, match=message) as err:
        MjcfHand(urdf_description(tmp_path, **changes))
    assert "\n" not in str(err.value)


def test_file_that_does_not_compile(tmp_path):
    bad = tmp_path / "bad.xml"
    bad.write_text("<mujoco><worldbody><body name='b'><joint name='j' type='slide'/><geom type='box'/></body>"
                   "</worldbody></mujoco>")
    with pytest.raises(CgdbInputError, match="bad.xml does not compile") as err:
        MjcfHand(urdf_description(tmp_path, file=bad))
    assert "\n" not in str(err.value)


def test_plan_from_scan_refuses_a_hand_the_store_has_no_grasps_for(tmp_path):
    from cgdb_mj import Database, plan_from_scan
    from cgdb_mj.demo import DEFAULT_DATABASE

    db = Database(DEFAULT_DATABASE)
    with pytest.raises(CgdbInputError, match="holds grasps for barrett, .*not for the hand .jaw.: add them with"):
        plan_from_scan(None, db, hand=MjcfHand(urdf_description(tmp_path)))


def _files(folder) -> dict:
    return {p.relative_to(folder).as_posix(): p.read_bytes() for p in sorted(folder.rglob("*")) if p.is_file()}


def test_a_store_keeps_grasps_per_hand(tmp_path):
    """A hand's grasps and dynamics added to a finished store: the Barrett's arrays keep every byte,
    the store lists both hands, verify covers the new arrays, and a second run computes nothing."""
    from cgdb_mj import BuildConfig, Database
    from cgdb_mj.build import build
    from cgdb_mj.collections import Collection, primitives

    src = primitives(1, seed=5)
    coll = Collection(src.name, src.models[:2], src.missing)
    config = BuildConfig(planner=PlannerConfig(max_candidates=40, plateau=40, give_up_after=40), scales=(1.0, 1.25))
    out = build(coll, tmp_path / "db.zarr", config, steps=["objects", "grasps"], workers=1, progress=False)
    before = _files(out / "grasps") | {"objects:" + k: v for k, v in _files(out / "parts").items()}
    assert Database(out).hands == ("barrett",)
    with pytest.raises(CgdbInputError, match="holds no grasps for the hand 'panda'.*--hand panda --steps grasps"):
        Database(out).grasps(coll.models[0].name, 1.0, hand="panda")
    build(coll, out, config, steps=["grasps", "dynamics"], workers=1, progress=False, hand="panda")
    after = _files(out / "grasps") | {"objects:" + k: v for k, v in _files(out / "parts").items()}
    assert after == before
    db = Database(out)
    assert db.hands == ("barrett", "panda") and db.has("dynamics:panda") and not db.has("dynamics")
    db.verify()
    counts = db.grasp_counts("panda")
    assert counts.shape == (2, 2) and counts.sum() > 0
    i, j = np.unravel_index(int(np.argmax(counts)), counts.shape)
    name, scale = coll.models[i].name, config.scales[j]
    g = db.grasps(name, scale, hand="panda")
    assert g["pregrasp_dofs"].shape == (counts[i, j], 2) and np.all(g["epsilon"] > 0)
    assert len(db.dynamic_results(name, scale, hand="panda")["squeeze_held"]) == counts[i, j]
    with pytest.raises(CgdbInputError, match="unknown hand"):
        build(coll, out, config, steps=["grasps"], workers=1, progress=False, hand="robotiq")
    # Already complete: a second run rewrites nothing.
    panda = _files(out / "hands")
    build(coll, out, config, steps=["grasps", "dynamics"], workers=1, progress=False, hand="panda")
    assert _files(out / "hands") == panda


# --- the Inspire five-finger hand ---

@pytest.fixture(scope="module")
def inspire():
    return hands.load("inspire")


def _geom_points(h, geom: str, dofs) -> np.ndarray:
    """The world (palm-frame) vertices of a collision geom's mesh at ``dofs``."""
    m, d = h.model, mujoco.MjData(h.model)
    d.qpos[:] = h.joint_angles(np.asarray(dofs, float))
    mujoco.mj_kinematics(m, d)
    g = m.geom(geom).id
    i = m.geom_dataid[g]
    v = m.mesh_vert[m.mesh_vertadr[i]: m.mesh_vertadr[i] + m.mesh_vertnum[i]]
    return d.geom_xpos[g] + v @ d.geom_xmat[g].reshape(3, 3).T


def test_inspire_palm_frame_fingers_and_couplings(inspire):
    """GraspIt!'s frame: the palm's inner face at z = 0 with the hand behind it, the fingers
    along +y curling towards +z (the approach) as they close, the opposed thumb in front of the
    palm; each finger's two joints move in the ratio of their ranges."""
    palm = _geom_points(inspire, "inspire/r_palm_col", np.zeros(6))
    assert palm[:, 2].max() == pytest.approx(0.0, abs=1e-3) and palm[:, 2].min() < -0.04
    open_tip = _geom_points(inspire, "inspire/r_index_distal_col", np.zeros(6))
    closed_tip = _geom_points(inspire, "inspire/r_index_distal_col", [0, 0, 1, 0, 0, 0])
    assert open_tip[:, 1].min() > 0.06 and open_tip[:, 2].max() < 0.0
    assert closed_tip[:, 2].max() > 0.0 and closed_tip[:, 1].max() < open_tip[:, 1].min()
    thumb = _geom_points(inspire, "inspire/r_thumb_distal_col", [1, 0, 0, 0, 0, 0])
    assert thumb[:, 2].min() > 0.05
    # The widest part it takes: the opposed thumb's reach in front of the palm less 5 mm.
    assert inspire.max_part_width == pytest.approx(thumb[:, 2].max() - 0.005, abs=1e-3)
    q = inspire.joint_angles([0.5, 0.5, 0.5, 0, 0, 0])
    names = [n.split("/")[1] for n in inspire.joint_names]
    assert q[names.index("joint_r_index_distal")] == pytest.approx(0.91)
    assert q[names.index("joint_r_thumb_proximal_1")] == pytest.approx(0.65)
    assert q[names.index("joint_r_middle_proximal")] == 0.0


def test_inspire_collision_meshes_are_exact_hulls(inspire):
    """Lightening the CAD meshes keeps every collision hull to within a micrometre (MuJoCo collides
    with the hull) and makes the hand's meshes 4x lighter."""
    full = MjcfHand(replace(inspire.description, max_mesh_faces=None))
    assert inspire.model.nmeshface * 4 < full.model.nmeshface
    for g in range(inspire.model.ngeom):
        if not inspire.model.geom_contype[g]:
            continue
        name = inspire.model.geom(g).name
        light, exact = _geom_points(inspire, name, np.full(6, 0.3)), _geom_points(full, name, np.full(6, 0.3))
        np.testing.assert_allclose(light.min(0), exact.min(0), atol=1e-6)
        np.testing.assert_allclose(light.max(0), exact.max(0), atol=1e-6)


def _cylinder(radius: float, mass: float) -> ObjectModel:
    c = trimesh.creation.cylinder(radius=radius, height=0.15, sections=24)
    return with_mass(ObjectModel.from_parts(c, ((np.asarray(c.vertices), np.asarray(c.faces, np.int32)),), "cyl"), mass)


def test_inspire_wraps_a_cylinder_and_holds_it(inspire):
    """A 200 g cylinder (4 cm across) held between the curling fingers and the opposed thumb, 6 cm
    along the palm and 1 mm in front of it: every finger and the thumb close on it with ε > 0, and
    the hand's motors hold it through the squeeze against all six disturbances; with the thumb
    short of full opposition the closing has no closure."""
    obj = _cylinder(0.02, 0.2)
    T = np.eye(4)
    T[:3, :3] = np.column_stack([[0, 0, 1], [1, 0, 0], [0, 1, 0]])  # palm x along the axis
    T[:3, 3] = -(T[:3, :3] @ [0.0, 0.06, 0.021])  # the axis at palm (y, z) = (60, 21) mm
    pre = np.array([1.0, 0, 0, 0, 0, 0])
    r = static_grasp(inspire, obj, T, pre)
    assert r.valid and r.form_closure and r.epsilon > 0.01, r
    assert {"r_thumb_distal", "r_index_distal", "r_pinky_distal"} <= set(r.contact_link_names)
    assert np.all(r.dofs[1:] > 0.2) and r.dofs[0] == 1.0
    held = dynamic_grasp(inspire, obj, T, pre, protocol="squeeze", disturb=True)
    assert held.held and held.directions_held == 6, held.reason
    assert held.dofs[0] == pytest.approx(1.0, abs=0.02)  # the thumb's swing held where it was
    assert not static_grasp(inspire, obj, T, np.array([0.7, 0, 0, 0, 0, 0])).form_closure


def test_an_inspire_closing_on_nothing_reports_dofs_within_its_limits(inspire):
    """Closing on empty space, the thumb's swing sags past its lower limit by the soft limit's give
    (about 1e-4 rad): the simulation reports the DOFs within the limits, which check_dofs accepts."""
    cube = box(0.02, 0.02, 0.02)
    r = dynamic_grasp(inspire, cube, above(cube, 0.5), np.zeros(6), protocol="squeeze")
    assert r.reason == "no contacts"
    assert np.all(r.dofs >= inspire.dof_lower) and np.all(r.dofs <= inspire.dof_upper), r.dofs
    inspire.check_dofs(r.dofs)


def test_inspire_planner_searches_opposition_and_closure(inspire):
    p = plan_grasps(inspire, _cylinder(0.025, 0.2), PlannerConfig(max_candidates=200, seed=0))
    assert p.n_grasps >= 5 and np.all(p.epsilon > 0)
    pre = p.pregrasp_dofs
    assert pre.shape == (p.n_grasps, 6)
    np.testing.assert_allclose(pre[:, 1:], pre[:, 1:2] * np.ones(5))  # one closure for all five
    assert np.all(pre[:, 1] <= 0.3) and np.ptp(pre[:, 0]) > 0.1  # the thumb's swing searched


def test_posture_ranges_are_checked(inspire):
    with pytest.raises(CgdbInputError, match="posture_ranges must be 2 values within"):
        MjcfHand(replace(inspire.description, posture_ranges=(1.0, 1.5)))


def test_pictures_leave_out_a_hand_files_marker_sites(panda):
    """robosuite's files carry marker sites (a 20 m green grip-axis cylinder): a picture shows the
    hand, not them."""
    from cgdb_mj.pictures import render_scene

    rgb = render_scene(panda, [(np.eye(4), np.zeros(2))], width=200, height=150).astype(int)
    green = rgb[..., 1] - np.maximum(rgb[..., 0], rgb[..., 2]) > 60
    assert green.mean() < 0.001, green.mean()


def test_pictures_draw_a_closed_grasp_where_the_closing_left_the_fingers():
    """A Barrett finger whose clutch broke away stops its proximal link and curls its distal one:
    its DOF no longer gives its joint angles, so a picture of a closed grasp draws the result's own
    (the mug's best stored grasp breaks f1's clutch away)."""
    from cgdb_mj import BarrettHand
    from cgdb_mj.database import Database
    from cgdb_mj.demo import DEFAULT_DATABASE
    from cgdb_mj.grasping import static_grasp
    from cgdb_mj.pictures import _pose_and_joints

    db = Database(DEFAULT_DATABASE)
    hand = BarrettHand()
    g = db.grasps("025_mug", 1.0)
    r = static_grasp(hand, db.object_model("025_mug", 1.0), g["T_object_palm"][0], g["pregrasp_dofs"][0])
    assert np.abs(hand.joint_angles(r.dofs) - r.joint_angles).max() > 0.3
    T, q = _pose_and_joints(hand, r)
    np.testing.assert_array_equal(q, r.joint_angles)
    np.testing.assert_array_equal(T, r.T_object_palm)
    T, q = _pose_and_joints(hand, (r.T_object_palm, r.pregrasp_dofs))
    np.testing.assert_allclose(q, hand.joint_angles(r.pregrasp_dofs))


# --- a lab's own hand from a URDF and a TOML description ---

JAW = """\
name = "jaw"
file = "jaw.urdf"
root_body = "world"

[motor]
speed = 0.05
force = 40.0
kv = 1000.0

[[dofs]]
name = "left"
joints = ["left_slide"]
upper = 0.045

[[dofs]]
name = "right"
joints = ["right_slide"]
upper = 0.045
"""

PANDA_TOML = f"""\
name = "panda"
file = "{PANDA.file}"
root_body = "right_gripper"
palm_pos = [0.0, 0.0, 0.066]
search = "antipodal"
max_part_width = 0.079

[motor]
speed = 0.05
force = 70.0
kv = 2000.0

[[dofs]]
name = "left"
joints = ["finger_joint1"]
upper = 0.04
gains = [-1.0]
offsets = [0.04]

[[dofs]]
name = "right"
joints = ["finger_joint2"]
upper = 0.04
gains = [1.0]
offsets = [-0.04]
"""


def _jaw(folder, text: str = JAW):
    (folder / "jaw.urdf").write_text(URDF)
    path = folder / "jaw.toml"
    path.write_text(text)
    return path


def test_a_description_file_reads_as_the_description_in_code(tmp_path):
    """The jaw's TOML gives the same HandDescription as the code's, its file found beside it;
    the Panda's gives the shipped Panda's, and the hand it loads closes on a box like it."""
    assert read_description(_jaw(tmp_path)) == dataclasses.replace(urdf_description(tmp_path), file=(tmp_path / "jaw.urdf").resolve())
    mine = tmp_path / "mine.toml"
    mine.write_text(PANDA_TOML.replace('name = "panda"', 'name = "my_panda"'))
    assert read_description(mine) == dataclasses.replace(PANDA, name="my_panda")
    h, shipped = hands.load(mine), hands.load("panda")
    T = np.eye(4)
    T[:3, :3] = np.diag([1.0, -1.0, -1.0])
    T[:3, 3] = [0, 0, 0.06]
    obj = box(0.03, 0.05, 0.08)
    a, b = static_grasp(h, obj, T, np.zeros(2)), static_grasp(shipped, obj, T, np.zeros(2))
    assert h.name == "my_panda" and a.form_closure
    np.testing.assert_allclose(a.dofs, 0.0145, atol=1e-4)
    np.testing.assert_array_equal(a.dofs, b.dofs)
    assert a.epsilon == b.epsilon


@pytest.mark.parametrize("edit, message", [
    (lambda t: t.replace('root_body = "world"\n', ""), "no 'root_body' .required"),
    (lambda t: t + 'grip = "firm"\n', "unknown key 'grip'"),
    (lambda t: t.replace("kv = 1000.0", "kv = 1000.0\ntorque = 2.0"), r"\[motor\]: unknown key 'torque'"),
    (lambda t: t.replace('root_body = "world"', 'root_body = "world"\npalm_pos = [0.0, 0.1]'), r"palm_pos = \[0.0, 0.1\]: give 3"),
    (lambda t: t.replace('root_body = "world"', 'root_body = "world"\nclearance = "5 mm"'), "clearance = '5 mm': give a finite"),
    (lambda t: t.replace("upper = 0.045\n\n[[dofs]]", "\n[[dofs]]", 1), r"\[\[dofs\]\] 1: .*upper"),
    (lambda t: t.replace('joints = ["left_slide"]', 'joints = ["left_slid"]'), "has no joint 'left_slid'"),
    (lambda t: t.replace('name = "jaw"', 'name = "panda"'), "its name 'panda' is a shipped hand's"),
    (lambda t: t.replace('file = "jaw.urdf"', 'file = "gone.urdf"'), "file not found"),
    (lambda t: t.replace("[motor]", "[motor"), "is not valid TOML"),
    (lambda t: t.replace("[motor]\nspeed = 0.05", "[motor]\nspeed = -0.05"), "MotorSpec.speed must be a positive"),
    (lambda t: t.replace('name = "jaw"', 'name = "../jaw"'), "name = '../jaw': use letters, digits"),
    (lambda t: t.replace('name = "jaw"', 'name = "jaw/left"'), "name = 'jaw/left': use letters, digits"),
    (lambda t: t.replace('joints = ["left_slide"]', 'joints = ["left_slide"]\ngains = ["one"]'), r"\[\[dofs\]\] 1: gains"),
    (lambda t: t.replace('joints = ["left_slide"]', 'joints = ["left_slide"]\ncloses = "no"'), "closes = 'no': give true or false"),
    (lambda t: t.replace("upper = 0.045", "upper = true", 1), "upper = True: give a number"),
    (lambda t: t.replace('root_body = "world"', 'root_body = "world"\ngrasps_must_hold = "yes"'),
     "grasps_must_hold must be true or false, got 'yes'"),
    (lambda t: t.replace('root_body = "world"', 'root_body = "world"\ngive_up_after = 2.5'),
     "give_up_after must be a whole number >= 0, got 2.5"),
    (lambda t: t.replace('root_body = "world"', 'root_body = "world"\nmax_candidates = -1'),
     "max_candidates must be a whole number >= 0, got -1"),
    (lambda t: t.split("[[dofs]]")[0], "no 'dofs' .required"),
    (lambda t: t.split("[[dofs]]")[0].replace('root_body = "world"', 'root_body = "world"\ndofs = []'),
     "dofs must be one or more"),
    (lambda t: t.replace('root_body = "world"', 'root_body = ""'), "root_body = '': give a non-empty string"),
    (lambda t: t.replace('name = "left"', 'name = ""'), r"\[\[dofs\]\] 1: name = '': give a non-empty"),
    (lambda t: t.replace('joints = ["left_slide"]', 'joints = [""]'), r"\[\[dofs\]\] 1: joints = \[''\]: give the file's"),
    (lambda t: t.replace('joints = ["left_slide"]', 'joints = ["left_slide"]\ngains = 1.0'),
     r"\[\[dofs\]\] 1: gains must be a list"),
    (lambda t: t.replace('root_body = "world"', 'root_body = "world"\napproach = [0.0, 1.0]'), r"approach = \[0.0, 1.0\]: give 3"),
    (lambda t: t.replace('root_body = "world"', 'root_body = "world"\nclearance = true'), "clearance = True: give a finite"),
    (lambda t: t.replace('root_body = "world"', 'root_body = "world"\nclearance = inf'), "clearance = inf: give a finite"),
    (lambda t: t.replace('root_body = "world"', 'root_body = "world"\nmax_mesh_faces = 0'),
     "max_mesh_faces = 0: give a positive whole number"),
    (lambda t: t.replace("[motor]\nspeed = 0.05\nforce = 40.0\nkv = 1000.0\n", "").replace(
        'root_body = "world"', 'root_body = "world"\nmotor = 5'), r"motor must be a \[motor\] table"),
    (lambda t: t.replace('root_body = "world"', 'root_body = "world"\neigengrasps = []'), "eigengrasps must be a list of rows"),
    (lambda t: t.replace('root_body = "world"', 'root_body = "world"\neigengrasps = [[1.0]]'),
     r"eigengrasps row = \[1.0\]: give 2 finite numbers"),
    (lambda t: t.replace('root_body = "world"', 'root_body = "world"\neigengrasps = [[1.0, 1.0]]\nposture_ranges = [0.5, 0.5]'),
     r"posture_ranges = \[0.5, 0.5\]: give 1 finite number"),
])
def test_bad_description_files_are_one_line_errors(tmp_path, edit, message):
    with pytest.raises(CgdbInputError, match=message) as err:
        hands.load(_jaw(tmp_path, edit(JAW)))
    assert "\n" not in str(err.value)


def test_a_description_may_make_the_planner_more_patient(tmp_path):
    patient = hands.load(_jaw(tmp_path, JAW.replace('root_body = "world"', 'root_body = "world"\ngive_up_after = 900')))
    assert patient.give_up_after == 900 and hands.load("panda").give_up_after == 0
    assert hands.load("inspire").give_up_after == 1000
    tireless = hands.load(_jaw(tmp_path, JAW.replace('root_body = "world"', 'root_body = "world"\nmax_candidates = 3000\n'
                                                     'held_checks = 120')))
    assert (tireless.max_candidates, tireless.held_checks) == (3000, 120)


def test_a_store_records_the_search_its_hands_grasps_were_planned_with(tmp_path):
    """The grasps step records a hand's search settings where they are more than the planner's
    own, so that adding or merging grasps planned with others is refused; held checks only for a
    hand whose grasps must hold (no other is checked)."""
    from cgdb_mj.build import main as build_main
    from cgdb_mj.database import Database

    desc = _jaw(tmp_path, JAW.replace('root_body = "world"', 'root_body = "world"\ngive_up_after = 500\n'
                                                  'max_candidates = 30\nheld_checks = 80'))
    out = tmp_path / "db.zarr"
    args = ["--source", "primitives:1:5", "--limit", "1", "--out", str(out), "--workers", "1", "--quiet",
            "--planner-candidates", "20"]
    assert build_main([*args, "--steps", "objects"]) == 0
    assert build_main([*args, "--steps", "grasps", "--hand", str(desc)]) == 0
    assert build_main([*args, "--steps", "grasps"]) == 0
    steps = Database(out).steps
    assert steps["grasps:jaw"]["give_up_after"] == 500 and "give_up_after" not in steps["grasps"]
    assert steps["grasps:jaw"]["max_candidates"] == 30 and "max_candidates" not in steps["grasps"]
    assert "held_checks" not in steps["grasps:jaw"]


def test_a_missing_description_file_is_named(tmp_path):
    with pytest.raises(CgdbInputError, match="hand description .*nothere.toml does not exist"):
        hands.load(tmp_path / "nothere.toml")


def test_a_grasps_step_killed_and_resumed_with_an_edited_hand_is_refused(tmp_path):
    """The staged grasps of a killed step are the hand's as it was: resumed after its description
    changed, the step says so instead of storing two hands' grasps as one's."""
    import os
    import signal
    import subprocess
    import sys
    import time

    from cgdb_mj.build import main as build_main
    from cgdb_mj.build import work_dir
    from cgdb_mj.database import Database

    desc = _jaw(tmp_path)
    out = tmp_path / "db.zarr"
    args = ["--source", "primitives:2:2", "--out", str(out), "--workers", "1", "--quiet", "--planner-candidates", "150"]
    assert build_main([*args, "--steps", "objects"]) == 0
    cmd = [sys.executable, "-m", "cgdb_mj.build", *args, "--steps", "grasps", "--hand", str(desc)]
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
    staging = work_dir(out) / "staging" / "grasps:jaw"
    deadline = time.time() + 120
    while not list(staging.glob("*.npz")) and proc.poll() is None and time.time() < deadline:
        time.sleep(0.05)
    assert proc.poll() is None, "the step finished before it could be killed"
    os.killpg(proc.pid, signal.SIGKILL)
    proc.wait()
    desc.write_text(JAW.replace('root_body = "world"', 'root_body = "world"\ngive_up_after = 900'))
    resumed = subprocess.run(cmd, capture_output=True, text=True)
    assert resumed.returncode == 2
    assert re.search(r"unfinished grasps:jaw step was started with another hand \(hand_sha1 '[0-9a-f]+' then, "
                     r"'[0-9a-f]+' now, give_up_after 0 then, 900 now\)", resumed.stderr), resumed.stderr
    desc.write_text(JAW)
    assert subprocess.run(cmd, capture_output=True).returncode == 0
    assert "grasps:jaw" in Database(out).steps


def test_a_hand_step_staged_before_a_setting_existed_resumes_while_it_is_off(tmp_path):
    """Staging from before a hand setting existed resumes when the setting is off now, and is
    refused when it is on (the staged grasps were planned without it)."""
    from cgdb_mj.build import _check_staged_settings, work_dir

    store = tmp_path / "s.zarr"
    staged = work_dir(store) / "staging" / "grasps:jaw" / "settings.json"
    staged.parent.mkdir(parents=True)
    staged.write_text(json.dumps({"hand_sha1": "ab", "give_up_after": 0, "grasps_must_hold": False}))
    now = {"hand_sha1": "ab", "give_up_after": 0, "max_candidates": 0, "held_checks": 0, "grasps_must_hold": False}
    _check_staged_settings(store, "grasps:jaw", now)
    with pytest.raises(CgdbInputError, match=r"another hand \(max_candidates None then, 3000 now\)"):
        _check_staged_settings(store, "grasps:jaw", {**now, "max_candidates": 3000})
    with pytest.raises(CgdbInputError, match=r"another hand \(give_up_after 0 then, 900 now\)"):
        _check_staged_settings(store, "grasps:jaw", {**now, "give_up_after": 900})


def test_build_takes_a_description_file_and_the_store_remembers_it(tmp_path, capsys, monkeypatch):
    """`build --hand FILE` stores the hand's grasps under its name with the file's absolute path
    (given relative to the working folder); the store then loads it by name (`database show --hand
    jaw` writes its page), and a moved file is named."""
    from cgdb_mj.build import main as build_main
    from cgdb_mj.database import Database
    from cgdb_mj.database import main as database_main

    desc = _jaw(tmp_path)
    out = tmp_path / "db.zarr"
    args = ["--source", "primitives:1:5", "--limit", "2", "--out", str(out), "--workers", "1", "--quiet",
            "--planner-candidates", "40"]
    assert build_main([*args, "--steps", "objects"]) == 0
    monkeypatch.chdir(tmp_path)
    assert build_main([*args, "--steps", "grasps", "--hand", desc.name]) == 0
    monkeypatch.chdir(tmp_path.parent)  # the store finds the hand wherever it is opened from
    db = Database(out)
    assert db.hands == ("jaw",)
    assert db.steps["grasps:jaw"]["hand_file"] == str(desc.resolve())
    assert db.grasp_counts("jaw").sum() > 0
    assert db.load_hand("jaw").link_names == ("palm", "left", "right")
    assert len(db.steps["grasps:jaw"]["hand_sha1"]) == 40
    capsys.readouterr()
    assert database_main(["info", str(out)]) == 0
    info = json.loads(capsys.readouterr().out)["info"]
    assert info["hands"] == ["jaw"] and info["hand_files"] == {"jaw": str(desc.resolve())}
    name = db.names[int(np.argmax(db.grasp_counts("jaw").sum(axis=1)))]
    page = tmp_path / "jaw.html"
    assert database_main(["show", str(out), name, "--hand", "jaw", "--out", str(page)]) == 0
    assert page.stat().st_size > 0
    other = tmp_path / "other" / "jaw.toml"
    other.parent.mkdir()
    _jaw(other.parent)
    capsys.readouterr()
    assert build_main([*args, "--steps", "grasps", "--hand", str(other)]) == 2
    assert re.search("keeps grasps of a hand named 'jaw' built from .*, not .*other/jaw.toml", capsys.readouterr().err)
    # An edit since the build (a stronger motor) is said: the stored grasps were the hand as it was.
    text = desc.read_text()
    desc.write_text(text.replace("force = 40.0", "force = 80.0"))
    with pytest.warns(UserWarning, match="jaw.toml or the hand file it names changed since"):
        Database(out).load_hand("jaw")
    desc.write_text(text)
    urdf = tmp_path / "jaw.urdf"
    urdf.write_text(URDF.replace("<robot", "<!-- heavier fingers -->\n<robot", 1))
    with pytest.warns(UserWarning, match="changed since"):
        Database(out).load_hand("jaw")
    urdf.write_text(URDF)
    desc.rename(tmp_path / "moved.toml")
    with pytest.raises(CgdbInputError, match="described by .*jaw.toml, which no longer exists"):
        Database(out).load_hand("jaw")


def test_a_hand_whose_grasps_must_hold_stores_only_grasps_that_hold(tmp_path):
    """`grasps_must_hold`: the build keeps only closures the squeeze protocol holds, so its own
    dynamics step holds every stored grasp; where the same hand without the check held all its
    grasps anyway, the two store the same grasps (the check leaves the search as it was)."""
    from cgdb_mj.build import main as build_main
    from cgdb_mj.database import Database

    _jaw(tmp_path)
    held = tmp_path / "jaw_held.toml"
    held.write_text(JAW.replace('name = "jaw"', 'name = "jaw_held"\ngrasps_must_hold = true'))
    out = tmp_path / "db.zarr"
    args = ["--source", "primitives:1:5", "--limit", "3", "--out", str(out), "--workers", "2", "--quiet",
            "--planner-candidates", "60"]
    assert build_main([*args, "--steps", "objects"]) == 0
    for desc in (tmp_path / "jaw.toml", held):
        assert build_main([*args, "--steps", "grasps,dynamics", "--hand", str(desc)]) == 0
    db = Database(out)
    plain, checked = db.steps["dynamics:jaw"]["squeeze"]["held"], db.steps["dynamics:jaw_held"]["squeeze"]["held"]
    assert plain < 1.0 and checked == 1.0
    assert db.steps["grasps:jaw_held"]["refused_by_held_check"] >= 1 and "refused_by_held_check" not in db.steps["grasps:jaw"]
    same = 0
    for name in db.names:
        for s in db.scales:
            if db.dynamic_results(name, s, "jaw")["squeeze_held"].all():
                a, b = db.grasps(name, s, "jaw"), db.grasps(name, s, "jaw_held")
                np.testing.assert_array_equal(a["T_object_palm"], b["T_object_palm"])
                same += len(a["epsilon"]) > 0
    assert same >= 3
    # The build's held checks per model-scale are a bound (`build.plan_model(max_checks=)`).
    from cgdb_mj.build import plan_model

    i, j = np.unravel_index(np.argmax(db.grasp_counts("jaw_held")), db.grasp_counts("jaw_held").shape)
    checked = {n: plan_model(str(out), db.names[i], float(db.scales[j]), db.config, str(held), max_checks=n)
               for n in (1, 60)}
    checked = {n: len(r["epsilon"]) + r["refused"] for n, r in checked.items()}
    assert checked[1] == 1 and checked[60] > 1, checked
