"""Static grasp analysis: autoGrasp closing with breakaway, closure on primitives, bad pre-grasps."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from cgdb_mj import static_grasp
from cgdb_mj.hands import barrett
from tests.conftest import make_object, palm_above

DEG = np.pi / 180


@pytest.fixture(scope="module")
def box():
    return make_object(trimesh.creation.box((0.06, 0.06, 0.10)), "box")


def test_closing_on_empty_space_gives_no_contacts(hand, box):
    r = static_grasp(hand, box, palm_above(0.5), np.zeros(4))
    assert r.valid and r.n_contacts == 0 and not r.form_closure and r.epsilon == -1.0
    # Free fingers close to their limits, the distal joint at DOF/3 all the way.
    np.testing.assert_allclose(r.dofs[1:], barrett.DOF_UPPER[1:])
    np.testing.assert_allclose(r.joint_angles, barrett.joint_angles(r.dofs))


def test_spread_does_not_move(hand, box):
    r = static_grasp(hand, box, palm_above(0.051), np.array([0.7, 0, 0, 0]))
    assert r.dofs[0] == 0.7
    assert r.joint_angles[0] == r.joint_angles[3] == 0.7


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
    assert all(r.valid for r in closed)
    assert any(r.form_closure for r in closed)
    best = max(closed, key=lambda r: r.epsilon)
    assert best.volume > 0 and best.n_contacts >= 4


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
