"""The database models nearest to a partial scan (paper §III-A): the sensed Cap, its solid angle, and matching.

A robot's depth images of an unknown object, brought to the database's view geometry by
`sensor.normalize_sensor_views`, make one Cap: SIFT on each normalised grey image, each feature
quantised by the store's codebook, and the OR of the images' binary bags. The paper forms
Cap_Ω(v) with v "the most central viewpoint for which we have data" and Ω "an estimate of the
solid angle that we have collected data for": here v is the centre of the smallest cap holding
every sensor direction (unit vectors from the estimated centre to the cameras) and Ω that cap's
solid angle, 2π(1 − cos θ) for θ its half-angle (0 for a single image, 2π for two opposite
cameras; it varies continuously as cameras move, up to 4π as they surround the object). The Cap is
matched by eq. (1) against the store's CapSets at the smallest stored Ω at least that estimate
(a database cap that sees as much as the sensor did), and eq. (4) gives each neighbour's best
view, the start of the alignment that comes next. Matching goes through the store's
`descriptors.CapIndex` (``Database.cap_index``): a sensed Cap holds few words. On the default
database, three noisy views of a model (``benchmarks/bench_neighbours.py``: 3 views about 25
degrees apart, sensed Ω 0.44 sr median; ``--seeds 5``) find it first in 47% of 345 scans and
among its 3 nearest in 73%; matching at the stored Ω nearest the estimate instead gives 41% and
65%, and at 4π 24% and 45%. On a store of the PSB train split, such a scan of a model left out
of the store has a neighbour of its class first in 43% of 644 scans and among its 3 nearest in
60% (``--leave-out``; 67 classes, chance 2%).

Frames: the sensor views' poses and centre are in the sensor's frame (``SensorViews``); view
indices refer to the store's 60 viewpoints (``views/directions``, object frame of each model).
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from itertools import combinations

import numpy as np
from scipy.spatial import ConvexHull, QhullError

from cgdb_mj.codebook import Codebook
from cgdb_mj.database import Database
from cgdb_mj.descriptors import check_k, check_omega, pack_bags, unit_directions
from cgdb_mj.errors import CgdbInputError
from cgdb_mj.features import SiftParams, views_features
from cgdb_mj.sensor import SensorViews
from cgdb_mj.views import depth_range


@dataclass(frozen=True)
class Neighbours:
    """The k database models nearest to a sensed Cap, nearest first.

    names: their model names; models (k,) int64 store indices; distances (k,) float64 eq. (1);
    views (k,) int64 each one's best view by eq. (4), an index into the store's viewpoints;
    omega (sr) the stored solid angle matched at, sensed_omega (sr) the scan's own estimate;
    cap (w,) uint64 the sensed Cap.
    """

    names: tuple[str, ...]
    models: np.ndarray
    distances: np.ndarray
    views: np.ndarray
    omega: float
    sensed_omega: float
    cap: np.ndarray

    def nearest(self, n: int) -> Neighbours:
        """The first ``n`` (>= 0) of these neighbours (the same match)."""
        if n < 0:
            raise CgdbInputError(f"nearest({n}): give a number of neighbours >= 0")
        return replace(self, names=self.names[:n], models=self.models[:n], distances=self.distances[:n],
                       views=self.views[:n])


def smallest_cap(directions: np.ndarray) -> tuple[np.ndarray, float]:
    """The smallest spherical cap holding every one of (n >= 1, 3) directions: its centre (3,) unit
    vector and the cosine of its half-angle (1 for one direction, 0 for two opposite ones, negative
    beyond a hemisphere).

    Exact. Directions all round the centre (the origin strictly inside their convex hull): the cap
    is the complement of the largest empty one, the circumcap of the hull facet nearest the
    origin. Otherwise the cap is at most a hemisphere, and the cap of a subset that already holds
    every direction is the answer (no cap holding them all is smaller): the subset starts with one
    direction and takes in the one farthest outside until none is, a few rounds on a handful of
    directions even for hundreds of images.
    """
    u = unit_directions(directions)
    if len(u) >= 4:
        try:
            hull = ConvexHull(u)
        except QhullError:  # all in one plane
            hull = None
        # Facets n·x + offset <= 0 with n outward: the origin is inside when every offset < 0.
        if hull is not None and (hull.equations[:, 3] < -1e-9).all():
            f = int(np.argmax(hull.equations[:, 3]))
            return -hull.equations[f, :3], float(hull.equations[f, 3])
    core = [0]
    while True:
        centre, cos_half = _smallest_cap_of_few(u[core])
        cos = u @ centre
        far = int(np.argmin(cos))
        if cos[far] >= cos_half - 1e-12 or far in core:
            return centre, cos_half
        core.append(far)


def _smallest_cap_of_few(u: np.ndarray) -> tuple[np.ndarray, float]:
    """`smallest_cap` of a few (n, 3) unit vectors in a closed hemisphere by trying every candidate
    centre: like the smallest enclosing circle, the cap is fixed by two directions on its rim
    (centre on their bisector) or three (centre on the normal of their plane), O(n⁴) work."""
    n = len(u)
    i, j = np.triu_indices(n, 1)
    candidates = [u, u[i] + u[j]]
    if n >= 3:
        a, b, c = np.array(list(combinations(range(n), 3))).T
        normals = np.cross(u[b] - u[a], u[c] - u[a])
        candidates += [normals, -normals]
    # A direction at right angles to the first: the centre for two opposite directions.
    candidates.append(np.cross(u[0], np.eye(3)[np.argmin(np.abs(u[0]))])[None])
    centres = np.concatenate(candidates)
    norms = np.linalg.norm(centres, axis=1)
    centres = centres[norms > 1e-9] / norms[norms > 1e-9, None]
    cos_half = (centres @ u.T).min(axis=1)
    best = int(np.argmax(cos_half))
    return centres[best], float(np.clip(cos_half[best], -1.0, 1.0))


def sensed_omega(sensor: SensorViews) -> float:
    """Solid angle (sr) of the smallest cap holding every sensor direction (unit vectors from
    ``sensor.center`` to its cameras, `smallest_cap`): 0 for one image, 2π for two opposite
    cameras, up to 4π for cameras all round the object."""
    u = np.asarray(sensor.T_frame_camera, dtype=float).reshape(-1, 4, 4)[:, :3, 3] - np.asarray(sensor.center, dtype=float)
    if len(u) == 0 or not (np.linalg.norm(u, axis=1) > 1e-12).all():
        raise CgdbInputError("sensed_omega: need at least one camera, none at the object's centre")
    return 2.0 * np.pi * (1.0 - smallest_cap(u)[1])


def matching_omega(stored: tuple[float, ...], sensed: float) -> float:
    """The stored solid angle (sr) to match a Cap of solid angle ``sensed`` at: the smallest one at
    least ``sensed`` (a database cap that sees as much as the sensor did), else the largest."""
    if not stored:
        raise CgdbInputError("no stored solid angles to match at")
    return min((o for o in stored if o >= sensed - 1e-9), default=max(stored))


def sensed_cap(sensor: SensorViews, codebook: Codebook, sift: SiftParams = SiftParams()) -> np.ndarray:
    """(w,) uint64 packed Cap of the sensed views: the OR of their binary bags of words (SIFT with
    ``sift``, quantised by ``codebook``); empty when the images yield no feature."""
    descriptors, offsets = views_features(np.asarray(sensor.gray), sift)
    return pack_bags(codebook.bags(descriptors, offsets).any(axis=0))


def nearest_models(
    db: Database, sensor: SensorViews, k: int = 5, *, omega: float | None = None, prior: float = 0.0,
    exclude: str | tuple[str, ...] = (),
    cap: np.ndarray | None = None,
) -> Neighbours:
    """The k models of ``db`` nearest to what ``sensor`` saw (eq. (1)), with their best views (eq. (4)).

    The sensor views must have the store's view geometry (`sensor.normalize_sensor_views` with the
    store's ``config.views``). omega (sr): the solid angle to match at, by default the scan's
    `sensed_omega`; the store's CapSets at `matching_omega` of it are used. prior: the Jaccard
    prior in words (`descriptors`; 0 is eq. (3)). exclude: model names left out (e.g. the scanned
    model itself, for a leave-one-out test). cap: the sensed Cap (w,) uint64 when already known (the
    paper's experiment queries with a model's own stored Caps), instead of SIFT on the images. The store's codebook and CapSets are read once per
    `Database` and kept in memory.
    """
    k = check_k(k)
    views = db.config.views
    gray = np.asarray(sensor.gray)
    same_geometry = (
        gray.ndim == 3 and gray.shape[1:] == (views.height, views.width) and np.allclose(sensor.K, views.K)
        and np.allclose((sensor.near, sensor.far), depth_range(sensor.radius, views))
    )
    if not same_geometry:
        raise CgdbInputError(
            f"sensor views of shape {gray.shape} do not have the store's view geometry ({views}): "
            "normalise them with cgdb_mj.sensor.normalize_sensor_views(..., params=db.config.views)"
        )
    if not db.cap_omegas:
        raise CgdbInputError(f"{db.path} keeps no CapSets: rebuild it with `python -m cgdb_mj.build --steps codebook`")
    estimate = sensed_omega(sensor)
    at = matching_omega(db.cap_omegas, estimate if omega is None else check_omega(omega))
    exclude = {exclude} if isinstance(exclude, str) else set(exclude)
    unknown = sorted(exclude - set(db.names))
    if unknown:
        raise CgdbInputError(f"cannot exclude {unknown}: no such models in {db.path}")
    if len(exclude) >= len(db):
        raise CgdbInputError("every model is excluded: nothing to match against")
    if cap is None:
        cap = sensed_cap(sensor, db.codebook(), db.config.sift)
    else:
        cap = np.asarray(cap)
        w = db.cap_index(at).shape[-1]
        if cap.dtype != np.uint64 or cap.shape != (w,):
            raise CgdbInputError(f"cap must be a packed (w,) = ({w},) uint64 Cap of the store's codebook, got {cap.dtype} {cap.shape}")
    if not cap.any():
        raise CgdbInputError(
            "the sensed Cap is empty: SIFT found no feature in the depth images (a flat or featureless surface, "
            "or an object too small in view), so nothing can be matched"
        )
    # The excluded models are dropped from a longer list rather than from the store: no copy of it.
    found = db.cap_index(at).match(cap, k + len(exclude), prior=prior)
    keep = np.array([db.names[i] not in exclude for i in found.models])
    keep &= np.cumsum(keep) <= k
    models = found.models[keep]
    return Neighbours(
        names=tuple(db.names[i] for i in models), models=models, distances=found.distances[keep],
        views=found.views[keep], omega=at, sensed_omega=estimate, cap=cap,
    )
