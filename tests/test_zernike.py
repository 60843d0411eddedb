"""3D Zernike descriptors: the basis against scipy, orthonormality, the invariants' count and
invariances, and the solid voxelisation of closed and open meshes."""

from __future__ import annotations

import math

import numpy as np
import pytest
import trimesh
from numpy.polynomial import legendre
from scipy import special
from scipy.spatial.transform import Rotation

from cgdb_mj.errors import CgdbInputError
from cgdb_mj.zernike import (
    _CHUNK,
    invariant_indices,
    normalize_to_unit_ball,
    solid_voxels,
    zernike_basis,
    zernike_descriptor,
    zernike_descriptors,
    zernike_distances,
    zernike_indices,
    zernike_invariants,
    zernike_moments,
)


def _ball_points(n: int, seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    p = rng.normal(size=(n, 3))
    p *= (rng.uniform(size=n) ** (1.0 / 3.0) / np.linalg.norm(p, axis=1))[:, None]
    return p


def _rotated(mesh: trimesh.Trimesh, seed: int) -> trimesh.Trimesh:
    T = np.eye(4)
    T[:3, :3] = Rotation.random(random_state=seed).as_matrix()
    T[:3, 3] = (0.3, -0.2, 0.1)
    out = mesh.copy()
    out.apply_transform(T)
    return out


def _asymmetric() -> trimesh.Trimesh:
    """An L of two bars with a ball on one end: no symmetry axis, parts of different sizes."""
    bar = trimesh.creation.box((0.10, 0.03, 0.03))
    leg = trimesh.creation.box((0.03, 0.08, 0.03))
    leg.apply_translation((0.035, 0.05, 0.0))
    ball = trimesh.creation.icosphere(2, 0.025)
    ball.apply_translation((-0.05, 0.0, 0.02))
    return trimesh.util.concatenate([bar, leg, ball])


@pytest.fixture(scope="module")
def shapes() -> dict[str, trimesh.Trimesh]:
    return {
        "box": trimesh.creation.box((0.10, 0.06, 0.03)),
        "torus": trimesh.creation.torus(0.05, 0.015),
        "sphere": trimesh.creation.icosphere(4, 0.05),
        "asym": _asymmetric(),
    }


@pytest.fixture(scope="module")
def descriptors(shapes) -> dict[str, np.ndarray]:
    return {name: zernike_descriptor(mesh) for name, mesh in shapes.items()}


# ---------------------------------------------------------------------------------------------
# Indexing and basis


def test_order_20_has_121_invariants(descriptors):
    nl = invariant_indices(20)
    assert nl.shape == (121, 2)
    n, l = nl.T
    assert ((n - l) % 2 == 0).all() and (l <= n).all() and n.max() == 20
    assert len({tuple(x) for x in nl}) == 121
    # One moment per (n, l, m), m = 0 … l.
    assert len(zernike_indices(20)) == int((nl[:, 1] + 1).sum())
    d = descriptors["asym"]
    assert d.shape == (121,) and d.dtype == np.float64 and np.isfinite(d).all()


def test_basis_matches_scipy_closed_form():
    p = _ball_points(200, seed=0)
    p[:4] = [(0.0, 0.0, 0.0), (0.0, 0.0, 0.6), (0.0, 0.0, -1.0), (1.0, 0.0, 0.0)]  # origin, poles
    r = np.linalg.norm(p, axis=1)
    theta = np.arccos(np.divide(p[:, 2], r, out=np.ones_like(r), where=r > 0))
    phi = np.arctan2(p[:, 1], p[:, 0])
    idx = zernike_indices(20)
    expected = np.stack(
        [
            math.sqrt(2 * n + 3)
            * r**l
            * special.eval_jacobi((n - l) // 2, 0.0, l + 0.5, 2 * r * r - 1)
            * special.sph_harm_y(l, m, theta, phi)
            for n, l, m in idx
        ],
        axis=1,
    )
    np.testing.assert_allclose(zernike_basis(p, 20), expected, rtol=0, atol=1e-11)


def test_basis_is_orthonormal_on_the_ball():
    # A product rule exact for these polynomials: Gauss-Legendre in r (weight r²) and cos θ,
    # equal steps in φ.
    order = 10
    x, w = legendre.leggauss(order + 2)
    r, wr = (x + 1) / 2, w / 2 * ((x + 1) / 2) ** 2
    ct, wt = legendre.leggauss(order + 1)
    phi = np.arange(2 * order + 2) * (2 * np.pi / (2 * order + 2))
    R, C, P = np.meshgrid(r, ct, phi, indexing="ij")
    S = np.sqrt(1 - C**2)
    pts = np.stack([R * S * np.cos(P), R * S * np.sin(P), R * C], axis=-1).reshape(-1, 3)
    wts = (wr[:, None, None] * wt[None, :, None] * np.full(len(phi), 2 * np.pi / len(phi))).ravel()
    B = zernike_basis(pts, order)
    gram = B.conj().T @ (B * wts[:, None])
    np.testing.assert_allclose(gram, np.eye(len(gram)), atol=1e-12)


def test_basis_is_orthonormal_on_a_voxel_grid():
    # The midpoint rule the descriptors use: orthonormal up to the ball's staircase boundary.
    g = 64
    c = (np.arange(g) + 0.5) / g * 2 - 1
    pts = np.stack(np.meshgrid(c, c, c, indexing="ij"), axis=-1).reshape(-1, 3)
    pts = pts[np.einsum("ij,ij->i", pts, pts) <= 1.0]
    B = zernike_basis(pts, 4)
    gram = B.conj().T @ B * (2.0 / g) ** 3
    np.testing.assert_allclose(gram, np.eye(len(gram)), atol=0.03)


def test_moments_equal_the_projection_on_the_basis_across_blocks():
    p = _ball_points(_CHUNK + 257, seed=1)
    w = np.random.default_rng(2).uniform(0.0, 1.0, len(p))
    expected = zernike_basis(p, 10).conj().T @ w
    np.testing.assert_allclose(zernike_moments(p, w, 10), expected, rtol=0, atol=1e-10)


def test_invariants_are_norms_over_all_orders():
    # Ω^{-m} = (−1)^m conj(Ω^m) for a real function: F² = |Ω^0|² + 2 Σ_{m>0} |Ω^m|².
    p = _ball_points(500, seed=3)
    om = zernike_moments(p, np.ones(len(p)), 4)
    idx = zernike_indices(4)
    F = zernike_invariants(om, 4)
    for i, (n, l) in enumerate(invariant_indices(4)):
        sel = (idx[:, 0] == n) & (idx[:, 1] == l)
        m = idx[sel, 2]
        assert F[i] ** 2 == pytest.approx(np.sum(np.abs(om[sel]) ** 2 * np.where(m > 0, 2, 1)))


# ---------------------------------------------------------------------------------------------
# Descriptors


def test_sphere_has_only_l0_terms(descriptors):
    d = descriptors["sphere"]
    l = invariant_indices(20)[:, 1]
    assert np.sum(d[l > 0] ** 2) < 1e-3 * np.sum(d**2)
    # A solid ball scaled to twice its RMS radius fills the ball of radius 1/(2 sqrt(3/5)); in
    # N&K's normalisation F_00 is its volume fraction.
    assert d[0] == pytest.approx((1 / (2 * math.sqrt(0.6))) ** 3, rel=0.02)


@pytest.mark.parametrize("name", ["asym", "torus"])
def test_translation_and_uniform_scale_do_not_change_the_descriptor(shapes, descriptors, name):
    mesh = shapes[name].copy()
    mesh.apply_scale(7.3)
    mesh.apply_translation((5.0, -3.0, 2.0))
    d = descriptors[name]
    # The grid follows the bounding box, so only rounding differs: it can flip the voxels that a
    # face crosses exactly on their boundary (1e-4 here), far below rotation noise (1e-2).
    assert np.linalg.norm(zernike_descriptor(mesh) - d) < 1e-3 * np.linalg.norm(d)


def test_rotation_changes_the_descriptor_little_against_other_shapes(shapes, descriptors):
    d = descriptors["asym"]
    rotated = zernike_descriptor(_rotated(shapes["asym"], seed=0))
    change = np.linalg.norm(rotated - d)
    assert change < 0.06 * np.linalg.norm(d)
    others = [np.linalg.norm(descriptors[k] - d) for k in ("box", "torus", "sphere")]
    assert change < 0.15 * min(others)


def test_rotated_copies_retrieve_their_originals(shapes, descriptors):
    names = ["box", "torus", "sphere"]
    rotated = zernike_descriptors([_rotated(shapes[k], seed=i + 1) for i, k in enumerate(names)])
    D = zernike_distances(np.vstack([np.stack([descriptors[k] for k in names]), rotated]))
    n = len(names)
    cross = D[n:, :n]  # rotated copy (row) to original (column)
    assert (cross.argmin(axis=1) == np.arange(n)).all()
    # Every original is farther from the other originals than from its own rotated copy.
    own = np.diag(cross)
    between = D[:n, :n] + np.diag(np.full(n, np.inf))
    assert (own < 0.2 * between.min(axis=1)).all()


def test_distances_are_euclidean():
    X = np.random.default_rng(4).normal(size=(5, 121))
    D = zernike_distances(X)
    np.testing.assert_allclose(D, np.linalg.norm(X[:, None] - X[None], axis=2), atol=1e-12)
    assert zernike_descriptors([]).shape == (0, 121)


def test_descriptor_is_deterministic(shapes, descriptors):
    assert np.array_equal(zernike_descriptor(shapes["torus"]), descriptors["torus"])


# ---------------------------------------------------------------------------------------------
# Voxelisation and normalisation


def test_closed_box_fills_its_grid():
    centres, pitch = solid_voxels(trimesh.creation.box((0.63, 0.31, 0.21)), grid=64)
    # Faces on voxel centres: 64 × 32 × 22 voxels, all of them solid.
    assert pitch == pytest.approx(0.01)
    assert len(centres) == 64 * 32 * 22
    np.testing.assert_allclose(centres.min(axis=0), [-0.315, -0.155, -0.105], atol=1e-9)


def test_open_mesh_is_filled_after_closing_its_gaps():
    closed = trimesh.creation.icosphere(3, 1.0)
    holed = closed.copy()
    holed.update_faces(np.arange(len(holed.faces)) != 0)  # one triangle missing
    assert not holed.is_watertight
    n_closed = len(solid_voxels(closed, grid=48)[0])
    n_holed = len(solid_voxels(holed, grid=48)[0])
    assert n_holed == pytest.approx(n_closed, rel=0.02)
    # A solid ball, not a shell: about (4/3)π of the 48³-voxel cube's (2)³ volume.
    assert n_closed == pytest.approx(48**3 * math.pi / 6, rel=0.05)


def test_a_hole_of_two_triangles_is_closed_before_filling():
    closed = trimesh.creation.icosphere(3, 1.0)
    centres = closed.triangles_center
    holed = closed.copy()
    holed.update_faces(~np.isin(np.arange(len(centres)), np.argsort(np.linalg.norm(centres - centres[0], axis=1))[:2]))
    assert not holed.is_watertight
    # Closing with the full 3 × 3 × 3 structure bridges it; the 6-connected cross would leave it open.
    assert len(solid_voxels(holed, grid=48)[0]) == pytest.approx(len(solid_voxels(closed, grid=48)[0]), rel=0.02)

def test_surface_that_encloses_nothing_keeps_its_shell():
    disc = trimesh.creation.cylinder(radius=1.0, height=0.2, sections=32)
    top = disc.copy()
    top.update_faces(top.face_normals[:, 2] > 0.9)  # the top cap only: a flat sheet
    centres, pitch = solid_voxels(top, grid=32)
    assert len(centres) > 0 and np.ptp(centres[:, 2]) <= pitch + 1e-12
    assert np.isfinite(zernike_descriptor(top, grid=32)).all()


def test_normalisation_centres_and_scales_to_twice_the_rms_radius():
    rng = np.random.default_rng(5)
    c = rng.normal(size=(2000, 3)) * (1.0, 2.0, 0.5) + (10.0, -4.0, 3.0)
    pts, scale = normalize_to_unit_ball(c)
    d = c - c.mean(axis=0)
    assert scale == pytest.approx(2 * np.sqrt((d**2).sum(axis=1).mean()))
    assert (np.linalg.norm(pts, axis=1) <= 1.0).all()
    # Only the points beyond twice the RMS radius are dropped.
    assert len(pts) == int((np.linalg.norm(d, axis=1) <= scale).sum()) < len(c)


def test_bad_input_is_rejected():
    with pytest.raises(CgdbInputError, match="no triangles"):
        zernike_descriptor(trimesh.Trimesh())
    with pytest.raises(CgdbInputError, match="order"):
        invariant_indices(-1)
    with pytest.raises(CgdbInputError, match="grid"):
        solid_voxels(trimesh.creation.box(), grid=2)
    with pytest.raises(CgdbInputError, match="unit ball"):
        zernike_moments(np.array([[1.5, 0.0, 0.0]]), np.ones(1))
    with pytest.raises(CgdbInputError, match="finite"):
        zernike_moments(np.array([[np.nan, 0.0, 0.0]]), np.ones(1))
    with pytest.raises(CgdbInputError, match="finite"):
        normalize_to_unit_ball(np.array([[0.0, 0.0, 0.0], [np.nan, 1.0, 0.0]]))
    with pytest.raises(CgdbInputError, match="weights"):
        zernike_moments(np.zeros((3, 3)), np.ones(2))
