"""Grasp quality as GraspIt computes it: the Ferrari–Canny ε and the L1 grasp wrench space volume.

Conventions (see ``shared/reference/grasp_quality.md``):

- Everything is in the object frame, lengths in metres. A contact is a point ``p_i`` on the object
  surface and its *inward* normal ``n_i`` (pointing into the object).
- Each friction cone is approximated by ``m`` edges (GraspIt's point contacts: ``m = 8``):
  ``f_ij = n_i + μ (cos(2πj/m) t1_i + sin(2πj/m) t2_i)``, a unit *normal* force (not renormalised).
- Wrench ``w_ij = [f_ij ; (p_i − c) × f_ij / ρ]``, with ``c`` the object's centre of mass and ``ρ``
  its max radius: the largest distance from ``c`` to a vertex of the object's mesh (GraspIt's
  choice; Dex-Net divides by the median half-extent of the bounding box instead).
- The L1 grasp wrench space is the convex hull of all ``w_ij``. ε is the radius of the largest ball
  about the origin inside it, when the origin is strictly inside; otherwise ``NO_CLOSURE`` (−1).
  ε > 0 is the paper's "form closure" test (force closure with friction).

The tangent pair of a contact is a function of its normal alone, so a general rotation of the
whole grasp turns each cone polygon about its normal and moves ε by up to the discretisation
error (the polygon lies between radii μ·cos(π/m) and μ). ε is exactly invariant under
translations, and for normals in general position under the 24 rotations of the cube too.
"""

from __future__ import annotations

import math
import operator
from functools import lru_cache

import numpy as np
from scipy.spatial import ConvexHull, QhullError

from cgdb_mj.errors import CgdbInputError
from cgdb_mj.vectors import cross

NO_CLOSURE: float = -1.0
"""GraspIt's ε for a grasp without force closure."""

# "Q0" (no facet merging) is about twice as fast as scipy's 6-D default "Qx" and qhull reports,
# rather than hides, the precision failures it meets on exactly coplanar wrenches (symmetric
# grasps); "Qx" merges through those, and joggling is the last resort.
_QHULL_OPTIONS = ("Q0", "Qx", "QJ")

# ε never exceeds the smallest singular value of the centred wrench set (it bounds the hull's
# half-width along that singular direction), so a set flatter than this, relative to the largest,
# has a negligible ε and volume, and would only make qhull fail slowly.
_FLAT_TOL = 1e-9

# An origin this close to the boundary (relative to the wrench magnitude) is on it: roundoff.
_BOUNDARY_TOL = 1e-12


# More edges than this change ε by less than 1e-4 (the cone's polygon is already round) and cost
# memory in proportion: a billion-edge cone is a mistake, not a finer answer.
MAX_EDGES = 256


@lru_cache(maxsize=8)
def _cone_coefficients(edges: int) -> np.ndarray:
    """(edges, 2) read-only [cos, sin] of the edge angles 2πj/edges."""
    angles = 2.0 * np.pi * np.arange(edges) / edges
    table = np.stack([np.cos(angles), np.sin(angles)], axis=1)
    table.flags.writeable = False
    return table


def _check_cone(mu: float, edges: int) -> int:
    try:
        edges = operator.index(edges)
    except TypeError as exc:
        raise CgdbInputError(f"edges={edges!r}: give a whole number of cone edges (GraspIt uses 8)") from exc
    if not 3 <= edges <= MAX_EDGES:
        raise CgdbInputError(f"edges={edges}: a friction cone of 3 to {MAX_EDGES} edges (GraspIt uses 8)")
    if not (isinstance(mu, (int, float, np.number)) and math.isfinite(mu) and mu >= 0):
        raise CgdbInputError(f"mu={mu!r}: the friction coefficient must be a finite number >= 0")
    return edges


def _contact_basis(points, normals, center, max_radius: float) -> np.ndarray:
    """(k, 3, 6) unit wrenches of n_i, t1_i, t2_i for the k contacts with a usable normal.

    Every cone edge's wrench is a fixed combination of these three, since the wrench is linear in f.
    """
    try:
        p = np.asarray(points, dtype=float).reshape(-1, 3)
        n = np.asarray(normals, dtype=float).reshape(-1, 3)
    except (TypeError, ValueError) as exc:
        raise CgdbInputError(f"contact points and normals must be (n, 3) numbers ({exc})") from exc
    if p.shape != n.shape:
        raise CgdbInputError(f"{len(p)} contact points but {len(n)} normals: give one normal per point")
    try:
        c = np.asarray(center, dtype=float)
    except (TypeError, ValueError):
        c = np.full(0, np.nan)
    if c.shape != (3,) or not np.isfinite(c).all():
        raise CgdbInputError(f"center={center!r}: give the centre of mass as 3 finite numbers")
    if not (isinstance(max_radius, (int, float, np.number)) and not isinstance(max_radius, bool)
            and math.isfinite(max_radius) and max_radius > 0):
        raise CgdbInputError(f"max_radius={max_radius!r}: it must be the object's (positive, finite) max radius")

    length = np.sqrt(np.einsum("ij,ij->i", n, n))
    usable = np.isfinite(length) & (length > 0)
    if not usable.all():
        p, n, length = p[usable], n[usable], length[usable]
    n = n / length[:, None]
    # t1 is the axis least aligned with n, minus its normal part: |t1| >= sqrt(2/3), never tiny.
    rows = np.arange(len(n))
    axis = np.abs(n).argmin(axis=1)
    t1 = -n[rows, axis, None] * n
    t1[rows, axis] += 1.0
    t1 /= np.sqrt(np.einsum("ij,ij->i", t1, t1))[:, None]
    basis = np.empty((len(n), 3, 6))
    frame = basis[:, :, :3]
    frame[:, 0], frame[:, 1], frame[:, 2] = n, t1, cross(n, t1)
    basis[:, :, 3:] = cross((p - c)[:, None, :], frame)
    basis[:, :, 3:] /= max_radius
    return basis


def _edge_wrenches(basis: np.ndarray, mu: float, edges: int) -> np.ndarray:
    weights = np.empty((edges, 3))
    weights[:, 0] = 1.0
    np.multiply(_cone_coefficients(edges), mu, out=weights[:, 1:])
    return (weights @ basis).reshape(-1, 6)


def friction_cone_wrenches(
    points: np.ndarray,
    normals: np.ndarray,
    center: np.ndarray,
    max_radius: float,
    mu: float,
    edges: int = 8,
) -> np.ndarray:
    """The cone-edge wrenches of a grasp, shape (k * edges, 6); row ``i * edges + j`` is w_ij.

    points: (n, 3) contact points, metres, object frame. normals: (n, 3) inward normals (into the
    object), normalised here; rows whose normal is zero or not finite are dropped, so k <= n.
    center: (3,) centre of mass. max_radius: ρ in metres, the largest centre-of-mass-to-vertex
    distance of the object mesh; torques are divided by it. mu: friction coefficient (>= 0).
    Raises CgdbInputError for malformed arguments (mismatched shapes, mu < 0, ρ <= 0, edges < 3).
    """
    edges = _check_cone(mu, edges)
    return _edge_wrenches(_contact_basis(points, normals, center, max_radius), mu, edges)


def ferrari_canny(
    points: np.ndarray,
    normals: np.ndarray,
    center: np.ndarray,
    max_radius: float,
    mu: float,
    edges: int = 8,
) -> tuple[float, float]:
    """(ε, volume) of the L1 grasp wrench space; ε is ``NO_CLOSURE`` without force closure.

    Arguments as for :func:`friction_cone_wrenches` (object frame, metres, torques divided by ρ).
    The volume is that of the hull in the 6-D wrench space whenever the hull is full-dimensional,
    with or without closure. Degenerate grasps (no contacts, fewer than 7 distinct wrenches, a
    wrench set of affine rank < 6, non-finite values, qhull failures) give ``(NO_CLOSURE, 0.0)``;
    only malformed arguments raise. The volume needs the whole hull, which costs 10-50 times
    more than ε: call :func:`epsilon` when only ε is needed.
    """
    wrenches = grasp_wrenches(points, normals, center, max_radius, mu, edges)
    return epsilon_of_wrenches(wrenches), volume_of_wrenches(wrenches)


def epsilon(
    points: np.ndarray,
    normals: np.ndarray,
    center: np.ndarray,
    max_radius: float,
    mu: float,
    edges: int = 8,
) -> float:
    """The Ferrari-Canny ε alone (arguments as for :func:`ferrari_canny`), exactly, without
    building the whole wrench-space hull."""
    return epsilon_of_wrenches(grasp_wrenches(points, normals, center, max_radius, mu, edges))


def grasp_wrenches(
    points: np.ndarray, normals: np.ndarray, center: np.ndarray, max_radius: float, mu: float, edges: int = 8
) -> np.ndarray | None:
    """The wrench set whose hull is the L1 GWS, (k, 6), or None when it cannot span a volume
    (fewer than 7 wrenches, non-finite values, affine rank < 6). Arguments as for
    :func:`friction_cone_wrenches` (object frame, metres, torques divided by ρ); without friction
    one wrench per contact."""
    edges = _check_cone(mu, edges)
    with np.errstate(invalid="ignore", over="ignore"):  # non-finite input is answered below
        basis = _contact_basis(points, normals, center, max_radius)
        # Without friction every edge of a cone is its normal: one wrench per contact, no duplicates.
        wrenches = _edge_wrenches(basis, mu, 1 if mu == 0 else edges)
    if len(wrenches) < 7 or not np.isfinite(wrenches).all():
        return None
    singular = np.linalg.svd(wrenches - wrenches.mean(axis=0), compute_uv=False)
    if singular[-1] <= _FLAT_TOL * singular[0]:
        return None
    return wrenches


def volume_of_wrenches(wrenches: np.ndarray | None) -> float:
    """Volume of the convex hull of ``wrenches`` (k, 6); 0 when it is degenerate."""
    hull = None if wrenches is None else _hull(wrenches)
    return 0.0 if hull is None else float(hull.volume)


def epsilon_of_wrenches(wrenches: np.ndarray | None) -> float:
    """ε of the hull of ``wrenches`` (k, 6): distance from the origin to the hull's boundary when
    the origin is strictly inside, else NO_CLOSURE.

    The hull is never built whole. As in the expanding-polytope method for penetration depth
    (and Zheng's algorithm for this very measure), an inner polytope Q = conv(S), S a subset of
    the wrenches, grows by the support points of its facets nearest the origin:
    - Q inside the GWS means ε(Q) <= ε; once the support value of Q's nearest facet normal
      equals that facet's offset, the GWS lies in that facet's half-space too, so ε = ε(Q).
    - A facet of Q that leaves the origin outside, and whose normal's support value over all the
      wrenches is no larger, separates the origin from the GWS: no closure.
    Each round is a small hull; rounds add at most ``_BATCH`` points, so Q stays a few dozen
    points where the whole GWS has hundreds, and thousands of facets.
    """
    if wrenches is None:
        return NO_CLOSURE
    tol = _BOUNDARY_TOL * float(np.abs(wrenches).max())
    chosen = np.zeros(len(wrenches), bool)
    chosen[(wrenches @ _START_DIRECTIONS).argmax(axis=0)] = True
    rng = np.random.default_rng(0)  # only to unflatten a flat start; fixed, so ε is deterministic
    while True:
        # A fresh hull each round: Qhull's incremental mode (add_points) was a third faster, but on
        # a precision failure it can exit the process (exit code 7, a topology error) where scipy
        # has no error handler to turn it into a QhullError.
        hull = _hull(wrenches[chosen]) if chosen.sum() >= 7 else None
        if hull is None:
            if chosen.all():
                return NO_CLOSURE
            chosen[(wrenches @ rng.normal(size=(6, 6))).argmax(axis=0)] = True
            continue
        normal, offset = hull.equations[:, :6], -hull.equations[:, 6]
        # Support values only where they decide (facets leaving the origin out, or the nearest
        # few): a contact patch gives hundreds of wrenches and Q thousands of facets.
        outside = np.flatnonzero(offset <= tol)
        if len(outside):
            if np.any((wrenches @ normal[outside].T).max(axis=0) <= offset[outside] + tol):
                return NO_CLOSURE
            facets = outside[:_BATCH]
        else:
            facets = np.argsort(offset)[:_BATCH]
        support = wrenches @ normal[facets].T
        reach = support.max(axis=0)
        if not len(outside) and reach[0] <= offset[facets[0]] + tol:
            return float(offset[facets[0]])
        grow = support.argmax(axis=0)[reach > offset[facets] + tol]
        if chosen[grow].all():
            # Rounding left no point to add: the whole hull decides.
            return _epsilon_of_hull(_hull(wrenches), tol)
        chosen[grow] = True


def _epsilon_of_hull(hull: ConvexHull | None, tol: float) -> float:
    if hull is None:
        return NO_CLOSURE
    margin = -float(hull.equations[:, -1].max())
    return margin if margin > tol else NO_CLOSURE


def _hull(points: np.ndarray) -> ConvexHull | None:
    for options in _QHULL_OPTIONS:
        try:
            return ConvexHull(points, qhull_options=options)
        except QhullError:
            continue
    return None



def _simplex_directions() -> np.ndarray:
    """(6, 7) unit vertex directions of a regular simplex about the origin in R^6."""
    centred = np.eye(7) - 1.0 / 7.0
    basis = np.linalg.svd(centred)[2][:6]
    d = (centred @ basis.T).T
    return d / np.linalg.norm(d, axis=0)


# The supports along a regular simplex's 7 directions start the inner polytope: the smallest
# start that can hold the origin (measured faster than the 12 signed axes or more directions).
_START_DIRECTIONS = _simplex_directions()
# Support points added per round: fewer rounds against smaller hulls (3 measured best on the mug).
_BATCH = 3
