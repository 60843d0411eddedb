"""Dynamic grasp analysis: real MuJoCo stepping of the hand's motors on a free object."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
import trimesh

from cgdb_mj import CgdbInputError, disturbance_test, dynamic_grasp, static_grasp
from cgdb_mj.dynamics import DynamicsConfig, dynamic_scene, verdict
from cgdb_mj.hands import barrett
from cgdb_mj.masses import YCB_MASSES, dynamic_mass, with_mass
from cgdb_mj.scene import PhysicsOptions
from tests.conftest import make_object, palm_above

DEG = np.pi / 180
# Every step checked for penetration (the default checks every 5th).
EVERY_STEP = DynamicsConfig(check_every=1)


@pytest.fixture(scope="module")
def cylinder():
    # Lying along x under the palm: the three fingers wrap round it.
    R = trimesh.transformations.rotation_matrix(np.pi / 2, [0, 1, 0])
    return make_object(trimesh.creation.cylinder(0.035, 0.14, sections=48, transform=R), "cylinder")


@pytest.fixture(scope="module")
def sphere():
    return make_object(trimesh.creation.icosphere(3, 0.025), "sphere")


WRAP = palm_above(0.036)  # palm 1 mm above the cylinder
PINCH = palm_above(0.10)  # only the fingertips reach the sphere


@pytest.mark.parametrize("protocol", ["paper", "squeeze"])
def test_three_finger_wrap_on_a_cylinder_holds_in_all_six_directions(hand, cylinder, protocol):
    r = dynamic_grasp(hand, cylinder, WRAP, np.zeros(4), protocol=protocol, config=EVERY_STEP)
    assert r.valid and r.held and r.reason == "" and r.epsilon > 0
    # All three distal links and the palm touch the settled object; it barely moved.
    assert {"palm", "f1_distal", "f2_distal", "f3_distal"} <= {barrett.LINK_NAMES[i] for i in r.contact_links}
    assert r.displacement < 5e-3 and r.rotation < 5 * DEG
    assert r.max_penetration <= 1e-3
    d = disturbance_test(hand, cylinder, r, config=EVERY_STEP)
    assert d.directions_held == 6 and d.disturbance_held.all()
    assert np.all(d.disturbance_displacement < 2e-3)


def test_fingertip_pinch_on_a_sphere_fails_with_little_friction(hand, sphere):
    slippery = dynamic_grasp(hand, sphere, PINCH, np.zeros(4), mu=0.1)
    assert slippery.valid and not slippery.held and slippery.reason == "ejected"
    assert disturbance_test(hand, sphere, slippery).directions_held == 0
    # The same pinch with rubber-like friction holds: the failure is the friction's.
    grippy = dynamic_grasp(hand, sphere, PINCH, np.zeros(4), mu=1.0)
    assert grippy.held


def test_the_disturbance_test_can_stop_at_the_first_failed_direction_with_the_same_verdict(hand, cylinder, box):
    # 5 g on a box held with μ 0.5 slips along +x, -x and -z (the fingers close across y).
    r = dynamic_grasp(hand, box, palm_above(0.051), np.zeros(4))
    loaded = DynamicsConfig(disturbance_accel=50.0)
    every = disturbance_test(hand, box, r, config=loaded)
    first = disturbance_test(hand, box, r, config=replace(loaded, disturbance_all=False))
    assert 0 < every.directions_held < 6 and not every.held_against_all and not first.held_against_all
    # Up to the first failed direction the same numbers; after it nothing run, nothing held.
    i = int(np.argmin(every.disturbance_held)) + 1
    assert np.array_equal(first.disturbance_held[:i], every.disturbance_held[:i]) and not first.disturbance_held[i:].any()
    for key in ("disturbance_displacement", "disturbance_rotation", "disturbance_penetration"):
        assert np.array_equal(getattr(first, key)[:i], getattr(every, key)[:i]), key
        assert np.isnan(getattr(first, key)[i:]).all(), key
    # A grasp that holds everywhere runs every direction either way, to the same numbers.
    w = dynamic_grasp(hand, cylinder, WRAP, np.zeros(4))
    a, b = disturbance_test(hand, cylinder, w), disturbance_test(hand, cylinder, w, config=DynamicsConfig(disturbance_all=False))
    assert a.held_against_all and b.held_against_all
    assert np.array_equal(a.disturbance_displacement, b.disturbance_displacement)


def test_same_inputs_give_the_same_result_bit_for_bit(hand, cylinder, box):
    first = disturbance_test(hand, cylinder, dynamic_grasp(hand, cylinder, WRAP, np.zeros(4)))
    # Another analysis in between, on the same cached scene and on another object.
    dynamic_grasp(hand, cylinder, palm_above(0.04, roll=0.3), np.array([0.2, 0.3, 0.3, 0.3]), protocol="squeeze")
    dynamic_grasp(hand, box, palm_above(0.051), np.zeros(4))
    again = disturbance_test(hand, cylinder, dynamic_grasp(hand, cylinder, WRAP, np.zeros(4)))
    assert first.steps == again.steps and first.reason == again.reason
    for key in ("dofs", "joint_angles", "contact_points", "contact_normals", "settled_state",
                "disturbance_displacement", "disturbance_rotation"):
        assert np.array_equal(getattr(first, key), getattr(again, key)), key
    assert first.epsilon == again.epsilon and first.max_penetration == again.max_penetration


def test_the_squeeze_protocol_reuses_a_static_closing_only_of_its_own_pregrasp(hand, cylinder):
    # The evaluation closes every candidate statically anyway; the squeeze starts from that closing.
    pose, dofs = palm_above(0.04, roll=0.3), np.array([0.2, 0.3, 0.3, 0.3])
    closing = static_grasp(hand, cylinder, pose, dofs)
    own = dynamic_grasp(hand, cylinder, pose, dofs, protocol="squeeze")
    reused = dynamic_grasp(hand, cylinder, pose, dofs, protocol="squeeze", closed=closing)
    assert own.steps == reused.steps and np.array_equal(own.settled_state, reused.settled_state)
    with pytest.raises(CgdbInputError, match="another pre-grasp"):
        dynamic_grasp(hand, cylinder, WRAP, np.zeros(4), protocol="squeeze", closed=closing)


def test_a_squeeze_computes_the_epsilon_of_its_final_contacts_only(hand, cylinder, monkeypatch):
    # A squeeze starts from a static closing's joint angles: that closing's ε, as costly as the
    # closing itself, is never read (the planner's dynamic check runs a dozen squeezes a plan).
    import cgdb_mj.dynamics
    import cgdb_mj.grasping
    from cgdb_mj.quality import epsilon

    calls = []
    for module in (cgdb_mj.grasping, cgdb_mj.dynamics):
        monkeypatch.setattr(module, "epsilon", lambda *a, _m=module.__name__, **k: calls.append(_m) or epsilon(*a, **k))
    pose, dofs = WRAP, np.zeros(4)
    r = dynamic_grasp(hand, cylinder, pose, dofs, protocol="squeeze")
    assert r.held and calls == ["cgdb_mj.dynamics"]
    # A static closing's ε is its contacts' when read, and read once.
    closing = static_grasp(hand, cylinder, pose, dofs)
    assert closing.epsilon == epsilon(closing.contact_points, closing.contact_normals, cylinder.center_of_mass,
                                      cylinder.max_radius, closing.mu) > 0
    assert closing.epsilon == closing.epsilon and calls == ["cgdb_mj.dynamics", "cgdb_mj.grasping"]


@pytest.mark.parametrize("protocol", ["paper", "squeeze"])
def test_no_step_exceeds_the_penetration_bound(hand, cylinder, sphere, box, protocol):
    cases = [(cylinder, WRAP, np.zeros(4)), (box, palm_above(0.051), np.zeros(4)),
             (box, palm_above(0.051, roll=np.pi / 2), np.array([0.5, 0.2, 0.2, 0.2])),
             (sphere, palm_above(0.09), np.zeros(4))]
    for obj, T, d in cases:
        r = dynamic_grasp(hand, obj, T, d, protocol=protocol, config=EVERY_STEP)
        assert r.valid and r.n_contacts > 0
        assert r.max_penetration <= 1e-3, (obj.name, r.max_penetration)
        if r.held:  # and under the disturbance (checked every 50 ms)
            x = disturbance_test(hand, obj, r, config=EVERY_STEP)
            assert np.all(x.disturbance_penetration <= 1e-3), (obj.name, x.disturbance_penetration)


def test_a_closing_holds_only_at_rest_touched_within_the_bound_and_in_closure():
    bound = 1.5e-3
    assert verdict(True, 4, 2e-4, 0.2, bound) == ""
    assert verdict(True, 4, 2e-4, 0.0, bound) == "no closure"  # resting in contact, resisting nothing
    assert verdict(True, 4, 2e-4, -1.0, bound) == "no closure"
    assert verdict(True, 4, 2e-3, 0.2, bound) == "penetration"
    assert verdict(True, 0, 0.0, -1.0, bound) == "no contacts"
    assert verdict(False, 3, 2e-4, 0.2, bound) == "not settled"
    assert verdict(False, 0, 0.0, -1.0, bound) == "ejected"
    assert verdict(False, 3, 2e-3, -1.0, bound) == "not settled"  # the first rule that fails names it


def test_a_grasp_that_presses_deeper_than_the_bound_is_not_held(hand, cylinder):
    # The wrap holds with contacts 0.2 mm deep; the same closing under a 0.01 mm bound fails on it.
    ok = dynamic_grasp(hand, cylinder, WRAP, np.zeros(4))
    assert ok.held and 1e-5 < ok.max_penetration < 1e-3
    tight = dynamic_grasp(hand, cylinder, WRAP, np.zeros(4), config=DynamicsConfig(max_penetration=1e-5))
    assert not tight.held and tight.reason == "penetration" and tight.max_penetration == ok.max_penetration
    assert disturbance_test(hand, cylinder, tight).directions_held == 0


def test_the_disturbance_is_an_acceleration_so_a_heavier_object_is_pushed_harder(hand, box):
    # 2 g on the box: 0.1 kg is held in every direction, 3 kg (a 30x larger force, the same
    # grip) slips in most. A force that ignored the mass would push both alike.
    config = DynamicsConfig(disturbance_accel=20.0)
    held = []
    for mass in (0.1, 3.0):
        heavy = with_mass(box, mass)
        held.append(disturbance_test(hand, heavy, dynamic_grasp(hand, heavy, palm_above(0.051), np.zeros(4)),
                                     config=config).directions_held)
    assert held[0] == 6 and held[1] <= 2, held


def test_pregrasp_in_collision_is_invalid_not_simulated(hand, box):
    r = dynamic_grasp(hand, box, palm_above(0.03), np.zeros(4))  # palm 2 cm inside the box
    assert not r.valid and not r.held and r.reason == "pregrasp in collision"
    assert r.steps == 0 and r.n_contacts == 0 and r.epsilon == -1.0
    assert disturbance_test(hand, box, r).directions_held == 0


def test_breakaway_distal_keeps_closing_after_the_proximal_link_stops(hand):
    # A box as wide as the gap between the standing proximal links: they stall on its sides, their
    # clutches let go and the distal joints close on alone, past their coupled angles.
    box = make_object(trimesh.creation.box((0.09, 0.08, 0.06)), "wide box")
    r = dynamic_grasp(hand, box, palm_above(0.031), np.zeros(4), config=EVERY_STEP)
    assert r.valid and r.held and r.breakaway.all()
    q = r.joint_angles
    coupled = barrett.distal_angle(q[[1, 4, 6]] - barrett.PROXIMAL_OFFSET)
    assert np.all(q[[2, 5, 7]] > coupled + 20 * DEG)
    # A broken-away finger's DOF is its distal joint's (distal = DOF/3 + 42.46 deg), up to its limit.
    np.testing.assert_allclose(np.minimum(r.dofs[1:], barrett.DOF_UPPER[1:]),
                               np.minimum(3 * (q[[2, 5, 7]] - barrett.DISTAL_OFFSET), barrett.DOF_UPPER[1:]), atol=1e-9)
    assert {"f1_proximal", "f2_proximal", "f3_proximal"} <= {barrett.LINK_NAMES[i] for i in r.contact_links}
    # The clutches are armed after arm_time only: armed after the closing has ended, none lets go.
    late = dynamic_grasp(hand, box, palm_above(0.031), np.zeros(4), config=DynamicsConfig(arm_time=2.9))
    assert not late.breakaway.any()
    # Without breakaway (a narrower box the distal links reach first) the coupling holds.
    narrow = make_object(trimesh.creation.box((0.09, 0.07, 0.06)), "narrow box")
    r = dynamic_grasp(hand, narrow, palm_above(0.031), np.zeros(4))
    assert r.held and not r.breakaway.any()
    q = r.joint_angles
    np.testing.assert_allclose(q[[2, 5, 7]], barrett.distal_angle(q[[1, 4, 6]] - barrett.PROXIMAL_OFFSET), atol=0.5 * DEG)


def test_a_broken_away_fingers_dofs_stay_within_the_hands_limits(hand):
    # The distal joints of the wide box's broken-away fingers press into their upper limit (a soft
    # constraint in MuJoCo, passed by about a degree); the result's DOFs are still the hand's DOFs,
    # within [dof_lower, dof_upper] (`Hand`), so that they can be posed and closed from again.
    wide = make_object(trimesh.creation.box((0.09, 0.08, 0.06)), "wide box")
    r = dynamic_grasp(hand, wide, palm_above(0.031), np.zeros(4))
    assert r.breakaway.all()
    assert np.all(r.dofs >= barrett.DOF_LOWER) and np.all(r.dofs <= barrett.DOF_UPPER), r.dofs
    hand.check_dofs(r.dofs)


def test_a_link_touching_at_the_pregrasp_does_not_break_away_at_once(hand, cylinder):
    # The squeeze protocol starts with the links touching; the paper's from a pre-grasp touching
    # the palm. Neither breaks a clutch before the fingers have pressed.
    for protocol in ("paper", "squeeze"):
        r = dynamic_grasp(hand, cylinder, WRAP, np.zeros(4), protocol=protocol)
        assert not r.breakaway.any()


@pytest.mark.parametrize("kwargs, match", [
    ({"mu": 0.0}, "friction"), ({"mu": -0.2}, "friction"), ({"mu": float("nan")}, "friction"),
    ({"protocol": "shake"}, "protocol"),
])
def test_bad_arguments_are_one_clear_error(hand, box, kwargs, match):
    with pytest.raises(CgdbInputError, match=match):
        dynamic_grasp(hand, box, palm_above(0.06), np.zeros(4), **kwargs)


def test_non_rigid_pose_and_bad_time_limit_are_errors(hand, box):
    T = palm_above(0.06)
    T[:3, :3] *= 1.1
    with pytest.raises(CgdbInputError, match="rigid"):
        dynamic_grasp(hand, box, T, np.zeros(4))
    for bad in (0.0, -1.0, float("nan")):
        with pytest.raises(CgdbInputError, match="time_limit"):
            dynamic_grasp(hand, box, palm_above(0.06), np.zeros(4), time_limit=bad)
    with pytest.raises(CgdbInputError, match="DOF"):
        dynamic_grasp(hand, box, palm_above(0.06), np.array([0, 3.0, 0, 0]))


def test_dynamic_scene_uses_one_friction_and_collides_the_fingers(hand, box):
    sc = dynamic_scene(hand, box, replace(PhysicsOptions(), mu=0.3))
    m = sc.model
    assert np.all(m.geom_friction[:, 0] == 0.3)  # hand and object geoms alike
    assert np.all(m.geom_margin == 0)
    # Finger links collide with each other (bit 4) and with the object; the object with no other.
    hand_geoms = ~sc.is_object_geom
    assert np.all(m.geom_contype[hand_geoms] & m.geom_conaffinity[hand_geoms] & 4)
    # Two fingers crossed into each other meet: F1 and F2 at spread pi/2 closed fully overlap.
    sc.set_palm_pose(palm_above(0.5))
    sc.set_joint_angles(barrett.joint_angles(np.array([np.pi / 2, 2.4, 2.4, 2.4])))
    import mujoco

    mujoco.mj_kinematics(m, sc.data)
    mujoco.mj_collision(m, sc.data)
    pairs = {tuple(sorted(sc.geom_link[g])) for g in sc.data.contact.geom[: sc.data.ncon]}
    assert any(a >= 0 and b >= 0 and a != b for a, b in pairs)
    assert len(sc.current_contacts()[0]) == 0  # hand-object contacts only: the box is 45 cm away
    # ... while the palm-proximal pairs, which overlap by design at the joint housings, are excluded.
    sc.set_joint_angles(barrett.joint_angles(np.zeros(4)))
    mujoco.mj_kinematics(m, sc.data)
    mujoco.mj_collision(m, sc.data)
    assert sc.data.ncon == 0


def test_published_ycb_masses_replace_the_density_mass(box):
    assert YCB_MASSES["002_master_chef_can"] == pytest.approx(0.414)
    assert dynamic_mass("002_master_chef_can", 1.5, 9.9) == (pytest.approx(0.414 * 1.5**3), "ycb_published")
    assert dynamic_mass("unknown", 1.0, 0.7) == (0.7, "density")
    light = with_mass(box, 0.1)
    assert light.mass == pytest.approx(0.1)
    np.testing.assert_allclose(light.center_of_mass, box.center_of_mass, atol=1e-12)
    np.testing.assert_allclose(light.inertia, box.inertia * 0.1 / box.mass, rtol=1e-9)
    # Given again, a mass replaces the last one (the density on record follows the mass).
    assert with_mass(light, 0.25).mass == pytest.approx(0.25)


def test_each_direction_holds_within_2_cm_and_15_degrees_and_records_its_load(hand, box):
    # 5 g on the box gripped across y: it slips out along +x and -x (turning) and -z, holds along
    # +-y and +z. Each direction is the one named (+x -x +y -y +z -z), judged by the default bounds.
    r = dynamic_grasp(hand, box, palm_above(0.051), np.zeros(4))
    d = disturbance_test(hand, box, r, config=DynamicsConfig(disturbance_accel=50.0))
    assert d.disturbance_held.tolist() == [False, False, True, True, True, False]
    within = (d.disturbance_displacement < 0.02) & (d.disturbance_rotation < np.radians(15.0))
    assert np.array_equal(d.disturbance_held, within)
    # The fingers press on the loaded box in every direction: the deepest contact is on record.
    assert np.all(d.disturbance_penetration > 0) and np.all(d.disturbance_penetration <= 1e-3)


def test_a_direction_fails_when_the_object_turns_past_the_bound_however_little_it_moves(hand, cylinder):
    w = dynamic_grasp(hand, cylinder, WRAP, np.zeros(4))
    d = disturbance_test(hand, cylinder, w, config=DynamicsConfig(hold_angle=1e-6))
    assert d.directions_held == 0 and not d.held_against_all
    assert np.all(d.disturbance_rotation >= 1e-6) and np.all(d.disturbance_displacement < 1e-3)


def _settled(hand, obj, r):
    """The dynamic scene of ``r`` restored to its settled state (what the disturbance test starts from)."""
    from cgdb_mj.dynamics import _restore

    sc = dynamic_scene(hand, obj, replace(PhysicsOptions(), mu=r.mu))
    _restore(sc, r)
    return sc


def test_the_settled_objects_turn_shift_and_contacts_are_reported_in_its_own_frame(hand, box):
    # The box turns 1.5 degrees and shifts 1 cm while the fingers close on it.
    r = dynamic_grasp(hand, box, palm_above(0.051), np.zeros(4))
    sc = _settled(hand, box, r)
    R = sc.data.xmat[sc.object_body].reshape(3, 3)
    assert r.rotation == pytest.approx(np.arccos((np.trace(R) - 1) / 2), rel=1e-6) and r.rotation > 1 * DEG
    assert r.displacement == pytest.approx(np.linalg.norm(sc.data.xipos[sc.object_body] - box.center_of_mass), rel=1e-9)
    # Its final contacts in its own frame lie on its faces (the box spans +-3, +-3, +-5 cm).
    q = np.abs(r.contact_points) - [0.03, 0.03, 0.05]
    gap = np.where((q > 0).any(axis=1), np.linalg.norm(np.maximum(q, 0), axis=1), q.max(axis=1))
    assert r.n_contacts > 0 and np.all(np.abs(gap) < 1e-3), gap


def test_the_final_contacts_are_every_hand_object_pair_within_the_touch_band(hand, cylinder):
    from cgdb_mj.scene import TOUCH_DISTANCE

    r = dynamic_grasp(hand, cylinder, WRAP, np.zeros(4))
    _, dist, _, _ = _settled(hand, cylinder, r).touching_contacts()
    # Some pairs press, some rest a fraction of a millimetre apart: both count for ε.
    assert (dist < 0).any() and ((dist > 0) & (dist < TOUCH_DISTANCE)).any()
    assert r.n_contacts == int((dist < TOUCH_DISTANCE).sum())


def test_the_disturbance_test_runs_at_its_grasps_friction_and_hand_locks(hand, cylinder):
    # A grasp simulated at μ 0.3 is disturbed at μ 0.3, whatever the config's physics says.
    slippery = dynamic_grasp(hand, cylinder, WRAP, np.zeros(4), mu=0.3)
    assert slippery.held
    default = disturbance_test(hand, cylinder, slippery)
    own = disturbance_test(hand, cylinder, slippery, config=DynamicsConfig(physics=replace(PhysicsOptions(), mu=0.3)))
    assert np.array_equal(default.disturbance_displacement, own.disturbance_displacement)
    # Another closing on the same scene in between (spread 0.5, every clutch broken away) leaves
    # a grasp's disturbance as it was: its spread and clutch locks are restored with its state.
    w = dynamic_grasp(hand, cylinder, WRAP, np.zeros(4))
    first = disturbance_test(hand, cylinder, w)
    other = dynamic_grasp(hand, cylinder, WRAP, np.array([0.5, 0, 0, 0]))
    assert other.held and other.breakaway.all() and not w.breakaway.any()
    again = disturbance_test(hand, cylinder, w)
    for key in ("disturbance_displacement", "disturbance_rotation", "disturbance_penetration"):
        assert np.array_equal(getattr(first, key), getattr(again, key)), key


def test_a_squeeze_starts_with_the_clutches_its_static_closing_broke(hand):
    # Statically the wide box stops every proximal link: each distal joint closed on alone. The
    # squeeze frees the box from that closing with those clutches already disengaged.
    wide = make_object(trimesh.creation.box((0.09, 0.08, 0.06)), "wide box")
    closing = static_grasp(hand, wide, palm_above(0.031), np.zeros(4))
    assert hand.broken_clutches(closing.joint_angles).all()
    r = dynamic_grasp(hand, wide, palm_above(0.031), np.zeros(4), protocol="squeeze", closed=closing)
    assert r.held and r.breakaway.all()
    assert r.settle_time < 0.5  # it settles from the closing at once; it does not close again
    # ... its couplings off from the start: each distal joint stays past its proximal's coupled angle.
    q = r.joint_angles
    assert np.all(q[[2, 5, 7]] > barrett.distal_angle(q[[1, 4, 6]] - barrett.PROXIMAL_OFFSET) + 20 * DEG)


def test_held_against_all_needs_every_direction_and_the_penetration_bound_is_inclusive(hand, cylinder):
    w = disturbance_test(hand, cylinder, dynamic_grasp(hand, cylinder, WRAP, np.zeros(4)))
    assert w.directions_held == 6 and w.held_against_all
    assert not replace(w, directions_held=5).held_against_all
    assert not replace(w, held=False).held_against_all
    # A link pressed exactly to the bound is within it; deeper is not.
    assert verdict(True, 4, 1.5e-3, 0.2, 1.5e-3) == "" and verdict(True, 4, 1.5001e-3, 0.2, 1.5e-3) == "penetration"
