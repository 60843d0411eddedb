"""Properties of the Ferrari–Canny ε and the L1 wrench-space volume (shared/reference/grasp_quality.md)."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest

from cgdb_mj.errors import CgdbInputError
from cgdb_mj.quality import NO_CLOSURE, ferrari_canny, friction_cone_wrenches

CUBE_FACE_CENTRES = np.vstack([np.eye(3), -np.eye(3)]) * 0.5
CUBE_INWARD_NORMALS = -np.vstack([np.eye(3), -np.eye(3)])
CUBE_RADIUS = math.sqrt(3) / 2
ORIGIN = np.zeros(3)

# The 24 proper signed permutation matrices: the rotations mapping the axes onto themselves.
CUBE_ROTATIONS = [
    m
    for perm in itertools.permutations(range(3))
    for signs in itertools.product((1.0, -1.0), repeat=3)
    if np.linalg.det(m := np.eye(3)[list(perm)] * signs) > 0
]


def random_grasp(rng: np.random.Generator, n: int, radius: float = 0.05):
    """Contacts on a sphere about a random centre, inward normals tilted at random."""
    center = rng.normal(scale=0.1, size=3)
    outward = rng.normal(size=(n, 3))
    outward /= np.linalg.norm(outward, axis=1, keepdims=True)
    normals = -outward + 0.3 * rng.normal(size=(n, 3))
    return center + radius * outward, normals, center, radius


def closure_grasp(rng: np.random.Generator, n: int, mu: float = 0.5):
    while True:
        grasp = random_grasp(rng, n)
        if ferrari_canny(*grasp, mu)[0] > 0:
            return grasp


def transformed(points, normals, center, rotation, shift):
    """The grasp rotated and then shifted as one rigid body."""
    return points @ rotation.T + shift, normals @ rotation.T, rotation @ center + shift


def random_rotation(rng: np.random.Generator) -> np.ndarray:
    q, r = np.linalg.qr(rng.normal(size=(3, 3)))
    q *= np.sign(np.diag(r))
    return q if np.linalg.det(q) > 0 else -q


# --- wrenches -------------------------------------------------------------------------------------


def test_wrench_rows_are_cone_edges_with_unit_normal_force():
    rng = np.random.default_rng(1)
    points, normals, center, radius = random_grasp(rng, 5)
    normals *= rng.uniform(0.1, 10.0, size=(5, 1))  # normalised inside
    mu = 0.4
    w = friction_cone_wrenches(points, normals, center, radius, mu)
    assert w.shape == (5 * 8, 6)

    unit = normals / np.linalg.norm(normals, axis=1, keepdims=True)
    contact = np.repeat(np.arange(5), 8)
    force, torque = w[:, :3], w[:, 3:]
    np.testing.assert_allclose(np.einsum("ij,ij->i", force, unit[contact]), 1.0, atol=1e-12)
    tangential = force - unit[contact]
    np.testing.assert_allclose(np.linalg.norm(tangential, axis=1), mu, atol=1e-12)
    np.testing.assert_allclose(torque, np.cross(points[contact] - center, force) / radius, atol=1e-12)
    # Consecutive edges of one cone are 2π/8 apart about its normal.
    per_cone = tangential.reshape(5, 8, 3)
    turns = np.einsum("ijk,ijk->ij", per_cone, np.roll(per_cone, -1, axis=1)) / mu**2
    np.testing.assert_allclose(turns, math.cos(2 * math.pi / 8), atol=1e-12)


def test_wrench_count_follows_edges():
    rng = np.random.default_rng(2)
    assert friction_cone_wrenches(*random_grasp(rng, 3), 0.5, edges=20).shape == (60, 6)


def test_unusable_normals_are_dropped():
    rng = np.random.default_rng(3)
    points, normals, center, radius = random_grasp(rng, 6)
    spoiled = normals.copy()
    spoiled[1] = 0.0
    spoiled[4] = np.nan
    keep = [0, 2, 3, 5]
    w = friction_cone_wrenches(points, spoiled, center, radius, 0.5)
    np.testing.assert_array_equal(w, friction_cone_wrenches(points[keep], normals[keep], center, radius, 0.5))
    assert ferrari_canny(points, spoiled, center, radius, 0.5) == ferrari_canny(
        points[keep], normals[keep], center, radius, 0.5
    )


# --- closure properties ---------------------------------------------------------------------------


def test_single_contact_is_not_closure():
    assert ferrari_canny([[0.0, 0.0, 0.5]], [[0.0, 0.0, -1.0]], ORIGIN, CUBE_RADIUS, 1.0) == (NO_CLOSURE, 0.0)


def test_identical_normals_are_not_closure_and_span_no_volume():
    # Every wrench then has normal-force component 1 along the shared normal: a flat hull.
    rng = np.random.default_rng(4)
    points = np.column_stack([rng.uniform(-0.5, 0.5, size=(8, 2)), np.full(8, -0.5)])
    normals = np.tile([0.0, 0.0, 1.0], (8, 1))
    assert ferrari_canny(points, normals, ORIGIN, CUBE_RADIUS, 0.5) == (NO_CLOSURE, 0.0)


def test_normals_all_one_side_are_not_closure_yet_span_a_volume():
    rng = np.random.default_rng(5)
    points = np.column_stack([rng.uniform(-0.5, 0.5, size=(8, 2)), np.full(8, -0.5)])
    normals = np.column_stack([0.2 * rng.normal(size=(8, 2)), np.ones(8)])
    eps, volume = ferrari_canny(points, normals, ORIGIN, CUBE_RADIUS, 0.5)
    assert eps == NO_CLOSURE
    assert volume > 0


def test_frictionless_cube_face_centres_are_not_closure():
    grasp = (CUBE_FACE_CENTRES, CUBE_INWARD_NORMALS, ORIGIN, CUBE_RADIUS)
    assert ferrari_canny(*grasp, 0.0) == (NO_CLOSURE, 0.0)


def test_cube_face_centres_with_friction_are_closure():
    eps, volume = ferrari_canny(CUBE_FACE_CENTRES, CUBE_INWARD_NORMALS, ORIGIN, CUBE_RADIUS, 0.5)
    assert eps > 0
    assert volume > 0


def test_small_friction_is_not_treated_as_frictionless():
    # Without friction the six face centres are no closure; any μ > 0 gives tangential forces
    # whose torques close it, with ε growing in proportion to μ.
    eps_small = ferrari_canny(CUBE_FACE_CENTRES, CUBE_INWARD_NORMALS, ORIGIN, CUBE_RADIUS, 0.05)[0]
    eps_tiny = ferrari_canny(CUBE_FACE_CENTRES, CUBE_INWARD_NORMALS, ORIGIN, CUBE_RADIUS, 0.01)[0]
    assert eps_small > 0 and eps_tiny > 0
    assert eps_small == pytest.approx(5 * eps_tiny, rel=1e-6)


def _origin_on_the_boundary():
    # A frictionless antipodal pair through the centre (wrenches ±e_z, the origin their midpoint)
    # and six contacts pushing +x: every wrench has f_x >= 0, the hull is full-dimensional and the
    # origin lies on its facet f_x = 0, not strictly inside.
    rng = np.random.default_rng(18)
    points = np.vstack([rng.uniform(-0.4, 0.4, size=(6, 3)), [[0.0, 0.0, 0.5], [0.0, 0.0, -0.5]]])
    normals = rng.normal(size=(6, 3))
    normals[:, 0] = np.abs(normals[:, 0]) + 0.1
    normals = np.vstack([normals, [[0.0, 0.0, -1.0], [0.0, 0.0, 1.0]]])
    return points, normals, ORIGIN, CUBE_RADIUS, 0.0


def test_origin_on_the_boundary_is_not_closure():
    eps, volume = ferrari_canny(*_origin_on_the_boundary())
    assert eps == NO_CLOSURE
    assert volume > 0


def test_exactly_symmetric_grasp_matches_a_perturbed_copy():
    # Four contacts per cube face: exactly coplanar wrenches, the case where qhull needs merging.
    # ε is 1-Lipschitz in the wrenches, which move by at most ~2δ/ρ when the points move by δ.
    corners = np.array(list(itertools.product((-0.25, 0.25), repeat=2)))
    points, normals = [], []
    for axis, sign in itertools.product(range(3), (1.0, -1.0)):
        others = [a for a in range(3) if a != axis]
        face = np.zeros((4, 3))
        face[:, axis] = 0.5 * sign
        face[:, others] = corners
        points.append(face)
        normals.append(np.tile(-sign * np.eye(3)[axis], (4, 1)))
    points, normals = np.vstack(points), np.vstack(normals)
    delta = 1e-7
    jitter = np.random.default_rng(5).uniform(-delta, delta, size=points.shape)

    eps, volume = ferrari_canny(points, normals, ORIGIN, CUBE_RADIUS, 0.5)
    eps_jittered, volume_jittered = ferrari_canny(points + jitter, normals, ORIGIN, CUBE_RADIUS, 0.5)
    assert eps > 0
    assert abs(eps - eps_jittered) <= 4 * delta / CUBE_RADIUS
    assert volume == pytest.approx(volume_jittered, rel=1e-4)


def test_invariant_under_translation_and_cube_rotations():
    rng = np.random.default_rng(6)
    for _ in range(4):
        points, normals, center, radius = closure_grasp(rng, 6)
        rotation = CUBE_ROTATIONS[rng.integers(len(CUBE_ROTATIONS))]
        shift = rng.normal(scale=0.3, size=3)
        eps, volume = ferrari_canny(points, normals, center, radius, 0.5)
        moved = ferrari_canny(*transformed(points, normals, center, rotation, shift), radius, 0.5)
        assert moved[0] == pytest.approx(eps, rel=1e-9)
        assert moved[1] == pytest.approx(volume, rel=1e-9)


def test_invariant_under_translation_alone():
    rng = np.random.default_rng(7)
    points, normals, center, radius = closure_grasp(rng, 6)
    shift = rng.normal(size=3)
    eps, volume = ferrari_canny(points, normals, center, radius, 0.5)
    moved = ferrari_canny(points + shift, normals, center + shift, radius, 0.5)
    assert moved == pytest.approx((eps, volume), rel=1e-9)


def test_general_rotation_moves_eps_only_within_the_cone_discretisation():
    # A rotation turns each 8-gon about its normal; every such 8-gon of radius μ contains the disk of
    # radius μ·cos(π/8), hence ε(μ·cos(π/8)) <= ε_rotated(μ) <= ε(μ / cos(π/8)).
    rng = np.random.default_rng(8)
    shrink = math.cos(math.pi / 8)
    mu = 0.5
    for _ in range(3):
        points, normals, center, radius = closure_grasp(rng, 6, mu * shrink)
        rotation = random_rotation(rng)
        shift = rng.normal(scale=0.3, size=3)
        rotated = ferrari_canny(*transformed(points, normals, center, rotation, shift), radius, mu)[0]
        lower = ferrari_canny(points, normals, center, radius, mu * shrink)[0]
        upper = ferrari_canny(points, normals, center, radius, mu / shrink)[0]
        assert 0 < lower <= rotated + 1e-12
        assert rotated <= upper + 1e-12


def test_eps_never_decreases_with_friction():
    rng = np.random.default_rng(9)
    for _ in range(4):
        grasp = closure_grasp(rng, 5)
        eps = [ferrari_canny(*grasp, mu)[0] for mu in (0.0, 0.1, 0.25, 0.5, 0.8, 1.2)]
        assert eps[3] > 0
        assert all(b >= a - 1e-12 for a, b in zip(eps, eps[1:])), eps


def test_adding_a_contact_never_decreases_eps():
    rng = np.random.default_rng(10)
    for _ in range(4):
        points, normals, center, radius = closure_grasp(rng, 5)
        eps = ferrari_canny(points, normals, center, radius, 0.5)[0]
        extra_points, extra_normals, _, _ = random_grasp(rng, 3)
        extra_points += center - extra_points.mean(axis=0)
        for k in range(1, 4):
            more_points = np.vstack([points, extra_points[:k]])
            more_normals = np.vstack([normals, extra_normals[:k]])
            more = ferrari_canny(more_points, more_normals, center, radius, 0.5)[0]
            assert more >= eps - 1e-12
            eps = more


def test_volume_scales_with_the_torque_normalisation():
    # Doubling ρ halves the three torque coordinates: the hull's volume shrinks by 2³.
    rng = np.random.default_rng(11)
    points, normals, center, radius = closure_grasp(rng, 6)
    volume = ferrari_canny(points, normals, center, radius, 0.5)[1]
    assert volume > 0
    assert ferrari_canny(points, normals, center, 2 * radius, 0.5)[1] == pytest.approx(volume / 8, rel=1e-9)


# --- degenerate and malformed input ---------------------------------------------------------------


def _coplanar_frictionless():
    angles = np.linspace(0, 2 * np.pi, 10, endpoint=False)
    points = 0.5 * np.column_stack([np.cos(angles), np.sin(angles), np.zeros(10)])
    return points, -points, ORIGIN, 0.5, 0.0


def _antipodal_pair():
    return [[0.0, 0.0, 0.5], [0.0, 0.0, -0.5]], [[0.0, 0.0, -1.0], [0.0, 0.0, 1.0]], ORIGIN, 0.5, 1.0


def _two_contacts():
    # No pair of point contacts resists torque about the line through them: rank <= 5.
    points, normals, center, radius = random_grasp(np.random.default_rng(12), 2)
    return points, normals, center, radius, 1.0


def _spoiled(name: str, value: float = math.nan):
    grasp = random_grasp(np.random.default_rng(13), 6)
    args = dict(zip(("points", "normals", "center", "max_radius"), grasp), mu=0.5)
    if isinstance(args[name], np.ndarray):
        args[name] = args[name].copy()
        args[name].flat[0] = value
    else:
        args[name] = value
    return tuple(args.values())


DEGENERATE = {
    "no contacts": (np.empty((0, 3)), np.empty((0, 3)), ORIGIN, 0.5, 0.5),
    "empty lists": ([], [], ORIGIN, 0.5, 0.5),
    "no usable normal": (np.ones((6, 3)), np.full((6, 3), np.nan), ORIGIN, 0.5, 0.5),
    "coplanar frictionless": _coplanar_frictionless(),
    "frictionless, normals one way": (
        np.random.default_rng(14).normal(size=(9, 3)), np.tile([0.0, 0.0, 1.0], (9, 1)), ORIGIN, 1.0, 0.0
    ),
    "six frictionless contacts": (*random_grasp(np.random.default_rng(15), 6), 0.0),
    "antipodal pair": _antipodal_pair(),
    "two contacts": _two_contacts(),
    "nan point": _spoiled("points"),
    "infinite point": _spoiled("points", math.inf),
}


@pytest.mark.parametrize("args", DEGENERATE.values(), ids=DEGENERATE.keys())
def test_degenerate_input_is_no_closure_without_raising(args):
    assert ferrari_canny(*args) == (NO_CLOSURE, 0.0)


MALFORMED = {
    "mismatched counts": (np.zeros((3, 3)), np.ones((2, 3)), ORIGIN, 0.5, 0.5, 8),
    "centre not 3-d": (np.zeros((3, 3)), np.ones((3, 3)), np.zeros(2), 0.5, 0.5, 8),
    "negative mu": (np.zeros((3, 3)), np.ones((3, 3)), ORIGIN, 0.5, -0.1, 8),
    "zero radius": (np.zeros((3, 3)), np.ones((3, 3)), ORIGIN, 0.0, 0.5, 8),
    "two edges": (np.zeros((3, 3)), np.ones((3, 3)), ORIGIN, 0.5, 0.5, 2),
    # Parameters of the measure, not contacts: refused rather than answered "no closure".
    "nan centre": _spoiled("center") + (8,),
    "nan radius": _spoiled("max_radius") + (8,),
    "nan mu": _spoiled("mu") + (8,),
    "infinite mu": _spoiled("mu", math.inf) + (8,),
}


@pytest.mark.parametrize("args", MALFORMED.values(), ids=MALFORMED.keys())
def test_malformed_arguments_raise(args):
    with pytest.raises(CgdbInputError):
        ferrari_canny(*args)
    with pytest.raises(CgdbInputError):
        friction_cone_wrenches(*args)


# --- values against independent computations ------------------------------------------------------


def test_seven_frictionless_contacts_match_the_simplex_formulas():
    # Seven wrenches form a 6-simplex: ε is the least distance from the origin to the hyperplane
    # through six of them, the volume |det| / 6!. A wrench [f; τ] with τ ⊥ f comes from a contact
    # at c + ρ f × τ with normal f.
    rng = np.random.default_rng(16)
    center, radius = rng.normal(size=3), 0.2
    while True:
        forces = rng.normal(size=(7, 3))
        forces /= np.linalg.norm(forces, axis=1, keepdims=True)
        torques = rng.normal(size=(7, 3))
        torques -= np.einsum("ij,ij->i", torques, forces)[:, None] * forces
        w = np.hstack([forces, torques])
        barycentric = np.linalg.solve(np.vstack([w.T, np.ones(7)]), np.r_[np.zeros(6), 1.0])
        if (barycentric > 0.01).all():
            break
    points = center + radius * np.cross(forces, torques)

    distances = [1 / np.linalg.norm(np.linalg.solve(np.delete(w, k, axis=0), np.ones(6))) for k in range(7)]
    volume = abs(np.linalg.det(w[1:] - w[0])) / math.factorial(6)
    expected = (min(distances), volume)
    assert ferrari_canny(points, forces, center, radius, 0.0) == pytest.approx(expected, rel=1e-9)


def test_friction_grasp_matches_brute_force_facets_and_support_function():
    # The facets of the hull are the hyperplanes a·x = 1 through six wrenches that have every
    # wrench on the origin's side; ε is the least 1/|a| over them.
    rng = np.random.default_rng(17)
    edges, mu = 6, 0.6
    points, normals, center, radius = closure_grasp(rng, 3, mu)
    eps = ferrari_canny(points, normals, center, radius, mu, edges=edges)[0]
    w = friction_cone_wrenches(points, normals, center, radius, mu, edges=edges)

    subsets = w[np.array(list(itertools.combinations(range(len(w)), 6)))]
    regular = np.abs(np.linalg.det(subsets)) > 1e-9
    planes = np.linalg.solve(subsets[regular], np.ones((int(regular.sum()), 6, 1)))[..., 0]
    supporting = planes[(w @ planes.T <= 1 + 1e-9).all(axis=0)]
    lengths = np.linalg.norm(supporting, axis=1)
    assert eps == pytest.approx(1 / lengths.max(), rel=1e-9)

    # The ball of radius ε lies inside: the support function is at least ε in every direction,
    # and exactly ε along the nearest facet's normal.
    directions = rng.normal(size=(2000, 6))
    directions /= np.linalg.norm(directions, axis=1, keepdims=True)
    assert (np.max(w @ directions.T, axis=0) >= eps * (1 - 1e-9)).all()
    nearest = supporting[lengths.argmax()] / lengths.max()
    assert np.max(w @ nearest) == pytest.approx(eps, rel=1e-9)


# --- the fast ε against the whole hull -------------------------------------------------------------


def _eps_from_whole_hull(points, normals, center, radius, mu):
    from scipy.spatial import ConvexHull

    w = friction_cone_wrenches(points, normals, center, radius, mu)
    offsets = ConvexHull(w, qhull_options="Qx").equations[:, -1]
    # An origin within roundoff of the boundary is on it.
    return -offsets.max() if -offsets.max() > 1e-12 * np.abs(w).max() else NO_CLOSURE


@pytest.mark.parametrize("n", [3, 4, 6, 12])
def test_fast_epsilon_equals_the_whole_hull(n):
    from cgdb_mj.quality import epsilon

    rng = np.random.default_rng(100 + n)
    closures = 0
    for _ in range(15):
        grasp = random_grasp(rng, n)
        mu = rng.uniform(0.2, 1.0)
        expect = _eps_from_whole_hull(*grasp, mu)
        got = epsilon(*grasp, mu)
        closures += expect > 0
        assert got == pytest.approx(expect, rel=1e-9, abs=1e-12)
        assert ferrari_canny(*grasp, mu)[0] == got
    assert closures > 0


def test_fast_epsilon_on_clustered_contacts():
    # Patches of nearly coincident contacts, as MuJoCo's multi-point contacts give.
    from cgdb_mj.quality import epsilon

    rng = np.random.default_rng(7)
    for _ in range(20):
        points, normals, center, radius = random_grasp(rng, 5)
        points = np.repeat(points, 3, axis=0) + rng.normal(scale=1e-3, size=(15, 3))
        normals = np.repeat(normals, 3, axis=0)
        assert epsilon(points, normals, center, radius, 0.5) == pytest.approx(
            _eps_from_whole_hull(points, normals, center, radius, 0.5), rel=1e-9, abs=1e-12)


def test_whole_hull_fallback_equals_the_fast_epsilon():
    # When rounding leaves the fast ε no support point to add, the whole hull decides: it must give
    # the same answer, closure or not, and no closure for an origin on the boundary.
    from cgdb_mj.quality import _BOUNDARY_TOL, _epsilon_of_hull, _hull, epsilon_of_wrenches, grasp_wrenches

    rng = np.random.default_rng(19)
    grasps = [(*random_grasp(rng, 5), 0.5) for _ in range(6)] + [_origin_on_the_boundary()]
    answers = []
    for grasp in grasps:
        w = grasp_wrenches(*grasp)
        expect = epsilon_of_wrenches(w)
        assert _epsilon_of_hull(_hull(w), _BOUNDARY_TOL * np.abs(w).max()) == pytest.approx(expect, rel=1e-9)
        answers.append(expect > 0)
    assert any(answers) and not all(answers)
