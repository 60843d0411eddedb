"""3D Zernike descriptors (Novotni & Klein 2003), the retrieval baseline of the paper's Fig. 2.

A model is turned into a binary solid occupancy function f on a voxel grid, normalised into the
unit ball, and projected on the 3D Zernike functions

    Z_nl^m(r, θ, φ) = R_nl(r) Y_l^m(θ, φ),   0 ≤ l ≤ n ≤ order, n − l even, −l ≤ m ≤ l.

The rotation invariants are the norms over m of the moments, F_nl = ||Ω_nl||; order 20 gives 121
of them. Models are compared by the Euclidean distance between their invariant vectors, as
Novotni & Klein do.

Conventions:

- Z_nl^m is orthonormal on the unit ball (∫ Z conj(Z') dV = δ). The radial part is evaluated
  stably through a Jacobi polynomial, R_nl(r) = sqrt(2n + 3) r^l P_k^(0, l+1/2)(2r² − 1) with
  k = (n − l)/2, rather than from the monomial expansion, whose alternating coefficients reach
  2e7 at order 20 (seven digits lost to cancellation). Y_l^m is the orthonormal complex
  spherical harmonic with the Condon–Shortley phase (scipy's ``sph_harm_y``), computed here by
  the recurrence of the normalised associated Legendre functions, because scipy's functions
  take ~0.2 µs per value and a model needs up to ~30 million of them.
- Moments use N&K's scale, Ω_nl^m = (3/4π) ∫ f conj(Z'_nl^m) dV with Z' = sqrt(4π/3) Z
  normalised to the mean over the ball, so that the solid unit ball would have F_00 = 1. The
  integral is the midpoint rule over the voxels inside the ball.
- Negative orders follow from Ω_nl^{−m} = (−1)^m conj(Ω_nl^m) (f is real); arrays of moments or
  basis functions hold m = 0 … l only, ordered by (n, l, m) (see :func:`zernike_indices`).

Voxelisation (:func:`solid_voxels`, 64 voxels along the longest side of the bounding box by
default): every triangle is sampled in rows finer than half a voxel and the hit voxels form a
shell; the solid is the shell plus every voxel that a 6-connected flood from outside the grid
cannot reach (``scipy.ndimage.binary_fill_holes``). PSB meshes are often open: where the flood
leaks in and nothing is enclosed, the shell is first closed morphologically (gaps up to 2 voxels)
and filled again; where that still encloses nothing (a sheet, a surface with large holes) the
shell alone is the occupancy function.

Normalisation (:func:`normalize_to_unit_ball`): the origin moves to the solid's centre of mass and
the scale is twice the RMS voxel distance from it, voxels beyond the unit ball dropped, as in
Novotni's released implementation (the paper only says the object is mapped into the unit ball).
"""

from __future__ import annotations

import functools
import logging
import math
from collections.abc import Iterable
from typing import TYPE_CHECKING

import numpy as np

from cgdb_mj.errors import CgdbInputError

if TYPE_CHECKING:  # trimesh is imported lazily by callers; only its type is named here
    import trimesh

__all__ = [
    "DEFAULT_GRID",
    "DEFAULT_ORDER",
    "invariant_indices",
    "normalize_to_unit_ball",
    "solid_voxels",
    "zernike_basis",
    "zernike_descriptor",
    "zernike_descriptors",
    "zernike_distances",
    "zernike_indices",
    "zernike_invariants",
    "zernike_moments",
]

logger = logging.getLogger(__name__)

#: Novotni & Klein's order, which gives 121 invariants.
DEFAULT_ORDER = 20
#: Voxels along the longest side of the model's bounding box.
DEFAULT_GRID = 64

# Points per block when evaluating the basis: a block's arrays (~30 MB at order 20) stay below
# the size at which the allocator maps fresh pages for every block.
_CHUNK = 1 << 13


# ---------------------------------------------------------------------------------------------
# Indexing


def _check_order(order: int) -> int:
    if isinstance(order, bool) or not isinstance(order, (int, np.integer)) or order < 0:
        raise CgdbInputError(f"Zernike order must be a non-negative integer, got {order!r}")
    return int(order)


def invariant_indices(order: int = DEFAULT_ORDER) -> np.ndarray:
    """(k, 2) int (n, l) of the invariants F_nl, ordered by n then l; k = 121 for order 20."""
    return _layout(_check_order(order))[0].copy()


def zernike_indices(order: int = DEFAULT_ORDER) -> np.ndarray:
    """(j, 3) int (n, l, m), m = 0 … l, of the moments and basis columns, ordered by (n, l, m)."""
    return _layout(_check_order(order))[1].copy()


@functools.lru_cache(maxsize=8)
def _layout(order: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(n, l) of the invariants (k, 2), (n, l, m) of the moments (j, 3), and for each moment its
    invariant's row (j,) (read-only)."""
    nl = np.array(
        [(n, l) for n in range(order + 1) for l in range(n % 2, n + 1, 2)], dtype=np.int64
    )
    rows = [(i, m) for i, (_, l) in enumerate(nl) for m in range(l + 1)]
    group = np.array([i for i, _ in rows], dtype=np.int64)
    nlm = np.column_stack([nl[group], [m for _, m in rows]])
    for a in (nl, nlm, group):
        a.setflags(write=False)
    return nl, nlm, group


# ---------------------------------------------------------------------------------------------
# The basis


def _radial(r: np.ndarray, order: int) -> np.ndarray:
    """(k, p) R_nl(r) at radii r (p,), rows as :func:`invariant_indices`.

    The Jacobi three-term recurrence in the degree k (α = 0, β = l + 1/2) runs at
    t = 2r² − 1 ∈ [−1, 1], where it is stable.
    """
    nl = _layout(order)[0]
    row = {(int(n), int(l)): i for i, (n, l) in enumerate(nl)}
    t = 2.0 * r * r - 1.0
    out = np.empty((len(nl), len(r)))
    r_pow_l = np.ones_like(r)
    for l in range(order + 1):
        b = l + 0.5
        p_prev, p = np.zeros_like(t), np.ones_like(t)
        for k in range((order - l) // 2 + 1):
            if k == 1:
                p_prev, p = p, 1.0 + 0.5 * (b + 2.0) * (t - 1.0)
            elif k > 1:
                c = 2.0 * k + b
                numerator = (c - 1.0) * (c * (c - 2.0) * t - b * b) * p
                numerator -= 2.0 * (k - 1.0) * (k + b - 1.0) * c * p_prev
                p_prev, p = p, numerator / (2.0 * k * (k + b) * (c - 2.0))
            n = l + 2 * k
            out[row[(n, l)]] = math.sqrt(2.0 * n + 3.0) * r_pow_l * p
        r_pow_l = r_pow_l * r
    return out


def _harmonics(points: np.ndarray, order: int) -> tuple[np.ndarray, np.ndarray]:
    """Real and imaginary parts, each (L, p), of Y_l^m at unit-ball points (p, 3) for
    l = 0 … order, m = 0 … l, row l(l+1)/2 + m.

    Y_l^m = Q_l^m(cos θ) ((x + iy)/r)^m, with Q_l^m = P̄_l^m / sin^m θ a polynomial in cos θ
    (P̄ the normalised associated Legendre function), so no angle is computed and the origin and
    the poles need no special case. Q runs the three-term recurrence in l for all m < l − 1 at
    once.
    """
    x, y, z = points.T
    r = np.sqrt(x * x + y * y + z * z)
    inside = r > 0.0
    safe = np.where(inside, r, 1.0)
    c = np.where(inside, z / safe, 1.0)
    ur = np.where(inside, x / safe, 0.0)
    ui = np.where(inside, y / safe, 0.0)
    # ((x + iy)/r)^m for m = 0 … order, real and imaginary parts, by repeated multiplication.
    wr = np.empty((order + 1, len(r)))
    wi = np.empty_like(wr)
    wr[0], wi[0] = 1.0, 0.0
    for m in range(1, order + 1):
        wr[m] = wr[m - 1] * ur - wi[m - 1] * ui
        wi[m] = wr[m - 1] * ui + wi[m - 1] * ur
    # Q_m^m = (−1)^m (2m−1)!! sqrt((2m+1) / (4π (2m)!)) is a constant; the ratio of consecutive
    # ones avoids the factorials.
    q_diag = np.empty(order + 1)
    q_diag[0] = 1.0 / math.sqrt(4.0 * math.pi)
    for m in range(1, order + 1):
        q_diag[m] = -q_diag[m - 1] * math.sqrt((2.0 * m + 1.0) / (2.0 * m))
    rows = (order + 1) * (order + 2) // 2
    re = np.empty((rows, len(r)))
    im = np.empty((rows, len(r)))
    q_prev2 = q_prev = np.empty((0, len(r)))
    for l in range(order + 1):
        q = np.empty((l + 1, len(r)))
        q[l] = q_diag[l]
        if l >= 1:
            np.multiply(c, q_prev[l - 1], out=q[l - 1])
            q[l - 1] *= math.sqrt(2.0 * l + 1.0)
        if l >= 2:
            m = np.arange(l - 1)
            a = np.sqrt((4.0 * l * l - 1.0) / (l * l - m * m))
            a_prev = np.sqrt((4.0 * (l - 1) ** 2 - 1.0) / ((l - 1) ** 2 - m * m))
            np.multiply(q_prev[: l - 1], c, out=q[: l - 1])
            q[: l - 1] *= a[:, None]
            q[: l - 1] -= (a / a_prev)[:, None] * q_prev2[: l - 1]
        cols = slice(l * (l + 1) // 2, (l + 1) * (l + 2) // 2)
        np.multiply(q, wr[: l + 1], out=re[cols])
        np.multiply(q, wi[: l + 1], out=im[cols])
        q_prev2, q_prev = q_prev, q
    return re, im


def _check_points(points: np.ndarray) -> np.ndarray:
    p = np.asarray(points, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] != 3:
        raise CgdbInputError(f"points must be (p, 3), got shape {p.shape}")
    if not np.isfinite(p).all():
        raise CgdbInputError("points must be finite: some are NaN or infinite")
    if len(p) and np.einsum("ij,ij->i", p, p).max() > 1.0 + 1e-9:
        raise CgdbInputError(
            "points must lie in the unit ball: normalise them first (normalize_to_unit_ball)"
        )
    return p


def zernike_basis(points: np.ndarray, order: int = DEFAULT_ORDER) -> np.ndarray:
    """(p, j) complex128 Z_nl^m at unit-ball points (p, 3), columns as :func:`zernike_indices`.

    Orthonormal on the unit ball. Memory is p·j·16 bytes (j = 946 at order 20): for analysis
    and small point sets; :func:`zernike_moments` projects without forming it.
    """
    order = _check_order(order)
    p = _check_points(points)
    _, nlm, group = _layout(order)
    rad = _radial(np.linalg.norm(p, axis=1), order)
    re, im = _harmonics(p, order)
    y_row = nlm[:, 1] * (nlm[:, 1] + 1) // 2 + nlm[:, 2]
    return (rad[group] * (re[y_row] + 1j * im[y_row])).T


def zernike_moments(
    points: np.ndarray, weights: np.ndarray, order: int = DEFAULT_ORDER
) -> np.ndarray:
    """(j,) complex128 Σ_i weights_i conj(Z_nl^m(points_i)), ordered as :func:`zernike_indices`.

    ``points`` (p, 3) lie in the unit ball; ``weights`` (p,) real are f times the volume of each
    sample (and any normalisation constant). Vectorised per block of points: one radial row
    per (n, l), one harmonic row per (l, m), combined by one matrix product per l.
    """
    order = _check_order(order)
    p = _check_points(points)
    w = np.asarray(weights, dtype=np.float64)
    if w.shape != (len(p),):
        raise CgdbInputError(f"weights must be ({len(p)},), got shape {w.shape}")
    nl, nlm, group = _layout(order)
    rows_of_l = [np.flatnonzero(nl[:, 1] == l) for l in range(order + 1)]
    # Row (n, l), column m.
    table = np.zeros((len(nl), order + 1), dtype=complex)
    for start in range(0, len(p), _CHUNK):
        block = p[start : start + _CHUNK]
        rad = _radial(np.linalg.norm(block, axis=1), order) * w[start : start + _CHUNK]
        re, im = _harmonics(block, order)
        for l, rows in enumerate(rows_of_l):
            cols = slice(l * (l + 1) // 2, (l + 1) * (l + 2) // 2)
            table[rows, : l + 1] += rad[rows] @ re[cols].T - 1j * (rad[rows] @ im[cols].T)
    return table[group, nlm[:, 2]]


def zernike_invariants(moments: np.ndarray, order: int = DEFAULT_ORDER) -> np.ndarray:
    """(k,) float64 F_nl = sqrt(Σ_{m=−l..l} |Ω_nl^m|²) from the (j,) moments for m ≥ 0 of a real
    function, ordered as :func:`invariant_indices`."""
    nl, nlm, group = _layout(_check_order(order))
    om = np.asarray(moments)
    if om.shape != (len(nlm),):
        raise CgdbInputError(f"moments must be ({len(nlm)},) for order {order}, got {om.shape}")
    # |Ω^{-m}| = |Ω^m|: each m > 0 stands for two orders.
    energy = np.abs(om) ** 2 * np.where(nlm[:, 2] > 0, 2.0, 1.0)
    return np.sqrt(np.bincount(group, weights=energy, minlength=len(nl)))


# ---------------------------------------------------------------------------------------------
# Voxelisation and normalisation


def _surface_samples(vertices: np.ndarray, faces: np.ndarray, spacing: float) -> np.ndarray:
    """(s, 3) points covering every triangle at most ``spacing`` apart along and across rows.

    Rows run parallel to a triangle's longest edge, ``spacing`` apart in height, so a sliver
    gets a few rows of points rather than the k² of a lattice sized by its longest edge (a
    PSB model's slivers took millions of samples that way).
    """
    tri = vertices[faces]  # (f, 3, 3)
    # Put the longest edge first: corners (a, b) on it, c opposite.
    lengths = np.linalg.norm(tri[:, [1, 2, 0]] - tri, axis=2)  # edge i runs from corner i to i+1
    first = lengths.argmax(axis=1)
    corner = (first[:, None] + np.arange(3)) % 3
    tri = np.take_along_axis(tri, corner[:, :, None], axis=1)
    a, b, c = tri[:, 0], tri[:, 1], tri[:, 2]
    base = lengths.max(axis=1)
    area2 = np.linalg.norm(np.cross(b - a, c - a), axis=1)
    height = np.divide(area2, base, out=np.zeros_like(base), where=base > 0.0)
    along = np.ceil(base / spacing).astype(np.int64) + 1
    rows = np.ceil(height / spacing).astype(np.int64) + 1
    counts = along * rows
    owner = np.repeat(np.arange(len(tri)), counts)
    local = np.arange(counts.sum()) - np.repeat(np.cumsum(counts) - counts, counts)
    i = local % along[owner]
    j = local // along[owner]
    s = (i / np.maximum(along[owner] - 1, 1))[:, None]
    t = (j / np.maximum(rows[owner] - 1, 1))[:, None]
    # Row t runs from a + t (c − a) to b + t (c − b).
    return (1.0 - s) * (a[owner] + t * (c[owner] - a[owner])) + s * (
        b[owner] + t * (c[owner] - b[owner])
    )


def _fill(shell: np.ndarray) -> np.ndarray:
    """The solid of a boolean shell grid padded with empty voxels (see the module docstring)."""
    from scipy import ndimage

    solid = ndimage.binary_fill_holes(shell)
    if solid.sum() > shell.sum():
        return solid
    # The flood leaked in through gaps in an open mesh: bridge gaps of up to 2 voxels.
    closed = ndimage.binary_closing(shell, structure=np.ones((3, 3, 3), dtype=bool))
    solid = ndimage.binary_fill_holes(closed)
    if solid.sum() > closed.sum():
        logger.debug("voxel fill: closed gaps in an open surface before filling")
        return solid
    logger.debug("voxel fill: nothing enclosed, using the surface shell")
    return shell


def solid_voxels(mesh: trimesh.Trimesh, grid: int = DEFAULT_GRID) -> tuple[np.ndarray, float]:
    """The occupied voxels of the solid a mesh bounds, in the mesh's frame and units.

    Returns their centres (p, 3) float64 and the voxel pitch. ``grid`` voxels span the longest
    side of the bounding box, whose faces lie on voxel centres. See the module docstring for
    the fill and its fallbacks.

    Raises:
        CgdbInputError: no triangles, non-finite vertices, a zero-size mesh, or ``grid`` < 4.
    """
    if isinstance(grid, bool) or not isinstance(grid, (int, np.integer)) or grid < 4:
        raise CgdbInputError(f"voxel grid must be an integer >= 4, got {grid!r}")
    vertices = np.asarray(getattr(mesh, "vertices", ()), dtype=np.float64)
    faces = np.asarray(getattr(mesh, "faces", ()), dtype=np.int64)
    if faces.ndim != 2 or len(faces) == 0 or vertices.ndim != 2:
        raise CgdbInputError("the mesh has no triangles: give a surface mesh")
    used = vertices[np.unique(faces)]
    if not np.isfinite(used).all():
        raise CgdbInputError("the mesh has non-finite vertices: repair or drop them")
    lo = used.min(axis=0)
    extent = float((used.max(axis=0) - lo).max())
    if extent <= 0.0:
        raise CgdbInputError("the mesh has zero size: give a mesh with extent")
    pitch = extent / (grid - 1)
    # Bounding-box faces on voxel centres rather than on voxel boundaries, where rounding would
    # decide a whole layer (axis-aligned faces are common in models).
    origin = lo - 0.5 * pitch
    # Half-voxel spacing: consecutive samples fall in the same or 26-adjacent voxels, so a
    # closed surface leaves no 6-connected gap for the flood fill.
    samples = _surface_samples(vertices, faces, 0.5 * pitch)
    ijk = np.clip(np.floor((samples - origin) / pitch).astype(np.int64), 0, grid - 1) + 1
    shell = np.zeros((grid + 2,) * 3, dtype=bool)
    shell[ijk[:, 0], ijk[:, 1], ijk[:, 2]] = True
    occupied = np.argwhere(_fill(shell))
    return origin + (occupied - 0.5) * pitch, float(pitch)


def normalize_to_unit_ball(centres: np.ndarray) -> tuple[np.ndarray, float]:
    """Voxel centres (p, 3) moved to their centroid and scaled into the unit ball, N&K's way.

    The centroid is the solid's centre of mass (uniform density); the scale is twice the RMS
    distance of the voxels from it, and voxels beyond the unit ball are dropped, as in Novotni's
    released implementation: unlike the farthest voxel (the bounding sphere), it is not moved by
    a single outlying part, and it does not jitter with the grid's orientation.

    Returns the centres inside the ball (q, 3), q ≤ p, and the scale, in input units.

    Raises:
        CgdbInputError: no centres, or all at one point.
    """
    c = np.asarray(centres, dtype=np.float64)
    if c.ndim != 2 or c.shape[1] != 3 or len(c) == 0:
        raise CgdbInputError(f"centres must be a non-empty (p, 3) array, got shape {c.shape}")
    if not np.isfinite(c).all():
        raise CgdbInputError("centres must be finite: some are NaN or infinite")
    d = c - c.mean(axis=0)
    r2 = np.einsum("ij,ij->i", d, d)
    scale = 2.0 * math.sqrt(r2.mean())
    if scale <= 0.0:
        raise CgdbInputError("the solid is a single voxel: give a larger voxel grid")
    return d[r2 <= scale * scale] / scale, scale


# ---------------------------------------------------------------------------------------------
# Descriptors and distances


def zernike_descriptor(
    mesh: trimesh.Trimesh, *, order: int = DEFAULT_ORDER, grid: int = DEFAULT_GRID
) -> np.ndarray:
    """(k,) float64 3D Zernike invariants F_nl of a mesh (k = 121 for order 20), ordered as
    :func:`invariant_indices`; invariant to translation, uniform scale (any units) and rotation
    up to voxelisation noise.

    The mesh is voxelised as a solid (:func:`solid_voxels`, ``grid`` voxels along its longest
    side), moved to the solid's centroid and scaled into the unit ball
    (:func:`normalize_to_unit_ball`).
    """
    order = _check_order(order)
    centres, pitch = solid_voxels(mesh, grid)
    points, scale = normalize_to_unit_ball(centres)
    # N&K's 3/(4π) with Z' = sqrt(4π/3) Z, times the voxel volume in the unit-ball frame.
    weight = math.sqrt(3.0 / (4.0 * math.pi)) * (pitch / scale) ** 3
    moments = zernike_moments(points, np.full(len(points), weight), order)
    return zernike_invariants(moments, order)


def zernike_descriptors(
    meshes: Iterable[trimesh.Trimesh], *, order: int = DEFAULT_ORDER, grid: int = DEFAULT_GRID
) -> np.ndarray:
    """(n, k) float64 :func:`zernike_descriptor` of each mesh, in order."""
    rows = [zernike_descriptor(m, order=order, grid=grid) for m in meshes]
    return np.stack(rows) if rows else np.empty((0, len(invariant_indices(order))))


def zernike_distances(descriptors: np.ndarray) -> np.ndarray:
    """(n, n) float64 Euclidean distances between the rows of (n, k) descriptors (N&K's L2)."""
    from scipy.spatial.distance import cdist

    d = np.asarray(descriptors, dtype=np.float64)
    if d.ndim != 2:
        raise CgdbInputError(f"descriptors must be (n, k), got shape {d.shape}")
    return cdist(d, d)
