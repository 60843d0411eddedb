"""Static grasp analysis: autoGrasp closing with breakaway, closure on primitives, bad pre-grasps."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from cgdb_mj import static_grasp
from cgdb_mj.hands import barrett
from tests.conftest import make_object, palm_above

DEG = np.pi / 180


def test_closing_on_empty_space_gives_no_contacts(hand, box):
    r = static_grasp(hand, box, palm_above(0.5), np.zeros(4))
    assert r.valid and r.n_contacts == 0 and not r.form_closure and r.epsilon == -1.0
    # Free fingers close to their limits, the distal joint at DOF/3 all the way.
    np.testing.assert_allclose(r.dofs[1:], barrett.DOF_UPPER[1:])
    np.testing.assert_allclose(r.joint_angles, barrett.joint_angles(r.dofs))


def test_spread_turns_f1_and_f2_mirrored_and_leaves_f3(hand, box):
    # Palm on the box's top face, F3 opposite F1/F2 across y. Spread turns F1 and F2 about the palm
    # axis in opposite senses: from the y = -3 cm face at spread 0 onto the x = +-3 cm faces.
    ys = []
    for spread in (0.0, 0.7, 1.4):
        r = static_grasp(hand, box, palm_above(0.051), np.array([spread, 0, 0, 0]))
        assert r.form_closure and r.dofs[0] == spread
        names = np.array(r.contact_link_names)
        f1 = r.contact_points[np.char.startswith(names, "f1")]
        f2 = r.contact_points[np.char.startswith(names, "f2")]
        assert len(f1) and len(f1) == len(f2)
        np.testing.assert_allclose(np.sort(f1 * [-1, 1, 1], axis=0), np.sort(f2, axis=0), atol=1e-3)  # mirror images
        assert (f1[:, 0] > 0).all()  # F1 on the +x side
        ys.append(np.abs(f1[:, 1]).mean())
        if spread == 0.0:
            np.testing.assert_allclose(f1[:, 1], -0.03, atol=1.5e-3)
        if spread == 1.4:
            np.testing.assert_allclose(f1[:, 0], 0.03, atol=1.5e-3)
        assert r.dofs[3] == pytest.approx(1.234, abs=0.01)  # F3 meets the +y face wherever F1/F2 go
    assert ys[0] > ys[1] > ys[2]


def test_sample_pregrasps_touch_the_object_aiming_at_its_centre_of_mass(hand, box):
    from cgdb_mj.grasping import sample_pregrasps, static_scene

    pregrasps = sample_pregrasps(hand, box, 10, seed=3)
    assert len(pregrasps) == 10
    scene = static_scene(hand, box)
    for T, dofs in pregrasps:
        scene.set_palm_pose(T)
        scene.set_joint_angles(barrett.joint_angles(dofs))
        assert 0.0 <= scene.link_distances().min() <= 1e-4  # touching (approach_to_contact's tolerance)
        to_com = box.center_of_mass - T[:3, 3]
        approach = T[:3, 2]
        assert to_com @ approach > 0.04  # the object lies ahead of the palm
        np.testing.assert_allclose(to_com - (to_com @ approach) * approach, 0.0, atol=1e-9)
        np.testing.assert_array_equal(dofs[1:], 0.0)  # fingers open
    again = sample_pregrasps(hand, box, 10, seed=3)
    assert all(np.array_equal(a[0], b[0]) and np.array_equal(a[1], b[1]) for a, b in zip(pregrasps, again))
    other = sample_pregrasps(hand, box, 10, seed=4)
    assert not np.allclose(other[0][0], pregrasps[0][0])


def test_sample_pregrasps_aim_at_the_centre_of_mass_of_an_object_off_its_origin(hand):
    from cgdb_mj.grasping import sample_pregrasps

    off = make_object(trimesh.creation.box((0.06, 0.06, 0.10), trimesh.transformations.translation_matrix([0.04, -0.03, 0.02])), "off-centre box")
    np.testing.assert_allclose(off.center_of_mass, [0.04, -0.03, 0.02], atol=1e-9)
    for T, _ in sample_pregrasps(hand, off, 5, seed=3):
        to_com = off.center_of_mass - T[:3, 3]
        approach = T[:3, 2]
        assert to_com @ approach > 0.03
        np.testing.assert_allclose(to_com - (to_com @ approach) * approach, 0.0, atol=1e-9)


def test_sample_pregrasps_retry_approaches_that_start_inside_until_n_are_found(hand):
    # A wide disc with no standoff: from directions near its rim the open fingers start inside it
    # and approach_to_contact gives up; the sampler draws again until it has n pre-grasps.
    from cgdb_mj.grasping import sample_pregrasps, static_scene

    disc = make_object(trimesh.creation.cylinder(radius=0.15, height=0.06, sections=48), "disc")
    pregrasps = sample_pregrasps(hand, disc, 4, seed=0, standoff=0.0)
    assert len(pregrasps) == 4
    scene = static_scene(hand, disc)
    for T, dofs in pregrasps:
        scene.set_palm_pose(T)
        scene.set_joint_angles(barrett.joint_angles(dofs))
        assert 0.0 <= scene.link_distances().min() <= 1e-4


def test_approach_to_contact_stops_at_the_surface_or_says_none(hand, box):
    from cgdb_mj.grasping import approach_to_contact

    T = approach_to_contact(hand, box, palm_above(0.3), np.zeros(4))
    np.testing.assert_allclose(T[:3, 3], [0, 0, 0.05], atol=1e-4)  # the palm on the top face, 25 cm down
    np.testing.assert_array_equal(T[:3, :3], palm_above(0.3)[:3, :3])
    away = palm_above(0.3)
    away[:3, :3] = away[:3, :3] @ np.diag([1.0, -1.0, -1.0])  # approach +z of the object: away from it
    assert approach_to_contact(hand, box, away, np.zeros(4)) is None
    assert approach_to_contact(hand, box, palm_above(0.03), np.zeros(4)) is None  # starts inside


def test_approach_to_contact_gives_up_beyond_max_travel(hand, box):
    from cgdb_mj.grasping import approach_to_contact

    # The top face is 25 cm ahead of the palm.
    assert approach_to_contact(hand, box, palm_above(0.3), np.zeros(4), max_travel=0.2) is None
    T = approach_to_contact(hand, box, palm_above(0.3), np.zeros(4), max_travel=0.3)
    np.testing.assert_allclose(T[:3, 3], [0, 0, 0.05], atol=1e-4)


def test_a_pregrasp_touching_the_object_is_valid_and_closes(hand, box):
    # approach_to_contact leaves the palm within 0.1 mm of the surface: that pre-grasp touches,
    # it does not penetrate, and closing from it grasps the box.
    from cgdb_mj.grasping import approach_to_contact

    T = approach_to_contact(hand, box, palm_above(0.3), np.zeros(4))
    r = static_grasp(hand, box, T, np.zeros(4))
    assert r.valid and r.form_closure and "palm" in r.contact_link_names


def test_static_grasp_evaluates_with_the_given_friction(hand, box):
    results = [static_grasp(hand, box, palm_above(0.051), np.zeros(4), mu=mu) for mu in (0.2, 0.5, 1.0)]
    assert [r.mu for r in results] == [0.2, 0.5, 1.0]
    # The same closing (friction does not move the fingers), and ε grows with friction.
    np.testing.assert_array_equal(results[0].dofs, results[2].dofs)
    assert 0 < results[0].epsilon < results[1].epsilon < results[2].epsilon


def test_contacts_are_those_of_the_final_joint_angles(hand, box):
    # A result's contacts are what the hand touches posed at its T_object_palm and joint_angles
    # (so a stored grasp can be replayed), not those of the closing's last probe.
    from cgdb_mj.grasping import static_scene
    from cgdb_mj.scene import TOUCH_DISTANCE

    scene = static_scene(hand, box)
    for T, dofs in [(palm_above(0.051), np.zeros(4)), (palm_above(0.06, 0.3), np.array([0.4, 0.1, 0.2, 0.3]))]:
        r = static_grasp(hand, box, T, dofs)
        assert r.n_contacts > 0
        scene.set_palm_pose(r.T_object_palm)
        scene.set_joint_angles(r.joint_angles)
        link, dist, points, normals = scene.contacts(patches=True)
        touching = dist < TOUCH_DISTANCE
        np.testing.assert_array_equal(r.contact_links, link[touching])
        np.testing.assert_allclose(r.contact_points, points[touching], atol=1e-9)
        np.testing.assert_allclose(r.contact_normals, normals[touching], atol=1e-9)


def test_pregrasp_in_collision_is_invalid(hand, box):
    r = static_grasp(hand, box, palm_above(0.03), np.zeros(4))  # palm 2 cm inside the box
    assert not r.valid and not r.form_closure and r.n_contacts == 0


def test_breakaway_distal_keeps_closing(hand):
    # A post that only F3's proximal link can reach (F1/F2 pass beside it at x = +-25 mm).
    post = make_object(trimesh.creation.box((0.02, 0.03, 0.035), trimesh.transformations.translation_matrix([0, -0.02, 0.0275])), "post")
    r = static_grasp(hand, post, np.eye(4), np.zeros(4))
    assert r.valid
    q_prox = r.joint_angles[6] - barrett.PROXIMAL_OFFSET  # F3's proximal joint, as a DOF value
    assert q_prox < 100 * DEG  # stopped by the post
    assert "f3_proximal" in r.contact_link_names
    # The distal joint went on past the coupled angle of the stopped proximal joint.
    assert r.joint_angles[7] > barrett.distal_angle(q_prox) + 5 * DEG
    assert r.dofs[3] > q_prox + 10 * DEG
    # F1 and F2 met nothing and closed fully with their distal joints coupled.
    np.testing.assert_allclose(r.dofs[1:3], barrett.DOF_UPPER[1:3])


def test_a_stopped_finger_is_within_the_closing_tolerance_of_touching(hand, box):
    # A finger that the object stopped touches it: none of its links sinks in at the result's joint
    # angles, and one more closing tolerance of its DOF makes one of them penetrate (the step was
    # bisected down to the tolerance). So too for a finger whose clutch broke away (the mug's best
    # stored grasp breaks F1's and F2's): its proximal joint stays, its distal joint curls on at
    # DOF/3 until the distal link touches.
    from cgdb_mj.database import Database
    from cgdb_mj.demo import DEFAULT_DATABASE
    from cgdb_mj.grasping import static_scene

    db = Database(DEFAULT_DATABASE)
    mug, g = db.object_model("025_mug", 1.0), db.grasps("025_mug", 1.0)
    cases = [(box, palm_above(0.051), np.zeros(4)), (box, palm_above(0.06, 0.3), np.array([0.4, 0.1, 0.2, 0.3])),
             (mug, g["T_object_palm"][0], g["pregrasp_dofs"][0])]
    tol, seen_broken = hand.closing_tolerance, 0
    for obj, T, pre in cases:
        r = static_grasp(hand, obj, T, pre)
        scene = static_scene(hand, obj)
        scene.set_palm_pose(r.T_object_palm)
        scene.set_joint_angles(r.joint_angles)
        assert scene.link_distances().min() >= -1e-6
        proximal = r.joint_angles[[1, 4, 6]] - barrett.PROXIMAL_OFFSET  # where each proximal joint stopped
        broken = hand.broken_clutches(r.joint_angles)
        seen_broken += broken.sum()
        for i, f in enumerate(barrett.FINGERS):
            assert r.dofs[1 + i] < barrett.DOF_UPPER[1 + i] - 5 * DEG  # every finger here met the object
            dofs, prox = r.dofs.copy(), proximal.copy()
            dofs[1 + i] += tol
            if not broken[i]:
                prox[i] += tol
            scene.set_joint_angles(barrett.joint_angles(dofs, prox))
            assert {hand.link_names[k] for k in scene.penetrating_links()} & {f"{f}_proximal", f"{f}_distal"}, (f, r.dofs)
    assert seen_broken >= 2


def test_links_stop_touching_not_penetrating(hand, box):
    r = static_grasp(hand, box, palm_above(0.051), np.zeros(4))
    assert r.n_contacts >= 3
    # Contact points lie on the box surface, normals point into it.
    p = r.contact_points
    on_surface = np.isclose(np.abs(p), [0.03, 0.03, 0.05], atol=1.5e-3).any(axis=1)
    assert on_surface.all()
    assert np.all(np.einsum("ij,ij->i", r.contact_normals, -p) > 0)
    # The hand posed as the grasp ended: every link touches or clears the box, none sinks in.
    # (Closing bisects towards contact keeping the clear end: no link ends inside, even by a hair.)
    from cgdb_mj.grasping import static_scene

    scene = static_scene(hand, box)
    scene.set_palm_pose(r.T_object_palm)
    scene.set_joint_angles(r.joint_angles)
    assert scene.link_distances().min() >= -1e-6


@pytest.mark.parametrize(
    "mesh, height",
    [
        (trimesh.creation.box((0.06, 0.06, 0.10)), 0.05),
        (trimesh.creation.icosphere(subdivisions=3, radius=0.04), 0.04),
        (trimesh.creation.cylinder(radius=0.03, height=0.12, sections=48), 0.06),
    ],
    ids=["box", "sphere", "cylinder"],
)
def test_primitives_along_their_axis_reach_form_closure(hand, mesh, height):
    obj = make_object(mesh, "primitive")
    closed = [static_grasp(hand, obj, palm_above(height + 0.0005, roll), np.array([spread, 0, 0, 0]))
              for roll in (0.0, 0.5) for spread in (0.0, np.pi / 3)]
    # Every one of these symmetric grasps holds (measured ε 0.03-0.27, 7-10 contacts).
    assert all(r.valid and r.form_closure and r.n_contacts >= 5 for r in closed), [(r.epsilon, r.n_contacts) for r in closed]
    best = max(closed, key=lambda r: r.epsilon)
    assert best.epsilon > 0.1 and best.volume > 0


def test_static_grasp_is_deterministic(hand, box):
    T = palm_above(0.06, 0.3)
    a = static_grasp(hand, box, T, np.array([0.4, 0.1, 0.2, 0.3]))
    b = static_grasp(hand, box, T, np.array([0.4, 0.1, 0.2, 0.3]))
    assert a.epsilon == b.epsilon
    np.testing.assert_array_equal(a.dofs, b.dofs)
    np.testing.assert_array_equal(a.contact_points, b.contact_points)


def test_final_dofs_within_limits(hand, box):
    rng = np.random.default_rng(1)
    for _ in range(20):
        d = rng.uniform(barrett.DOF_LOWER, barrett.DOF_UPPER * [1, 0.3, 0.3, 0.3])
        r = static_grasp(hand, box, palm_above(rng.uniform(0.051, 0.09), rng.uniform(-3, 3)), d)
        assert np.all(r.dofs >= d - 1e-12) and np.all(r.dofs <= barrett.DOF_UPPER + 1e-12)


def test_a_grasped_objects_scene_is_freed_with_it(hand):
    import gc
    import weakref

    obj = make_object(trimesh.creation.box((0.05, 0.05, 0.05)), "dropped")
    static_grasp(hand, obj, palm_above(0.1), np.zeros(4))
    dropped = weakref.ref(obj)
    del obj
    gc.collect()
    assert dropped() is None  # a build's workers grasp thousands of objects, one after the other


def test_a_free_object_scene_carries_the_objects_mass_properties(hand):
    from cgdb_mj.scene import GraspScene

    obj = make_object(trimesh.creation.box((0.04, 0.06, 0.10)), "free box")
    with GraspScene(hand, obj, free_object=True) as scene:  # the scene the dynamic analysis steps
        m, b = scene.model, scene.object_body
        assert m.body_mass[b] == pytest.approx(obj.mass, rel=1e-9)
        np.testing.assert_allclose(m.body_ipos[b], obj.center_of_mass, atol=1e-12)
        np.testing.assert_allclose(np.sort(m.body_inertia[b]), np.linalg.eigvalsh(obj.inertia), rtol=1e-6)
        assert m.nv == 8 + 6  # the hand's joints and the object's free joint
    import mujoco

    # A turned box off the origin: its centre of mass where it was moved, and its inertia, which has
    # products, turned back by the body's principal axes (iquat).
    turn = trimesh.transformations.rotation_matrix(0.5, [1, 2, 3])
    turn[:3, 3] = [0.01, -0.02, 0.03]
    turned = make_object(trimesh.creation.box((0.04, 0.06, 0.10), turn), "turned box")
    with GraspScene(hand, turned, free_object=True) as scene:
        m, b = scene.model, scene.object_body
        np.testing.assert_allclose(m.body_ipos[b], [0.01, -0.02, 0.03], atol=1e-9)
        R = np.empty(9)
        mujoco.mju_quat2Mat(R, m.body_iquat[b])
        R = R.reshape(3, 3)
        box_axes = turned.mass / 12 * np.diag([0.06**2 + 0.10**2, 0.04**2 + 0.10**2, 0.04**2 + 0.06**2])
        np.testing.assert_allclose(R @ np.diag(m.body_inertia[b]) @ R.T, turn[:3, :3] @ box_axes @ turn[:3, :3].T,
                                   atol=1e-3 * np.abs(box_axes).max())


def test_a_closing_narrows_its_collision_queries_and_restores_them(hand, box):
    from cgdb_mj.grasping import static_scene

    scene = static_scene(hand, box)
    palm, f1_distal = hand.link_names.index("palm"), hand.link_names.index("f1_distal")
    scene.set_palm_pose(palm_above(0.04))  # the palm 10 mm inside the box's top
    scene.set_joint_angles(hand.joint_angles(np.zeros(4)))
    assert palm in scene.penetrating_links()
    with scene.only_links():
        scene.colliding_links([f1_distal])
        assert palm not in scene.penetrating_links() and scene.link_distances()[palm] == np.inf
    # Closings narrow their queries to the moving fingers; whatever comes after sees every link.
    r = static_grasp(hand, box, palm_above(0.051), np.zeros(4))
    assert palm in r.contact_links
    scene.set_palm_pose(palm_above(0.04))
    scene.set_joint_angles(hand.joint_angles(np.zeros(4)))
    assert palm in scene.penetrating_links() and scene.link_distances()[palm] < 0
    # Nested, the inner context gives back the outer one's narrowing; outside any, narrowing is refused.
    with scene.only_links():
        scene.colliding_links([f1_distal])
        with scene.only_links():
            scene.colliding_links([palm])
        assert palm not in scene.penetrating_links()
    assert palm in scene.penetrating_links()
    with pytest.raises(RuntimeError, match="only within"):
        scene.colliding_links([f1_distal])
    # A context after one that ended narrowed to the same links narrows again.
    for _ in range(2):
        with scene.only_links():
            scene.colliding_links([f1_distal])
            assert palm not in scene.penetrating_links()
        assert palm in scene.penetrating_links()
