"""The database models nearest to a partial scan (paper §III-A): the sensed Cap, its solid angle, and matching.

A robot's depth images of an unknown object, brought to the database's view geometry by
`views.normalize_sensor_views`, make one Cap: SIFT on each normalised grey image, each feature
quantised by the store's codebook, and the OR of the images' binary bags. The paper forms
Cap_Ω(v) with v "the most central viewpoint for which we have data" and Ω "an estimate of the
solid angle that we have collected data for": here v is the mean of the sensor directions (unit
vectors from the estimated centre to the cameras) and Ω that of the smallest cap around v holding
every one of them, 2π(1 − cos θ) for θ the largest angle from v (0 for a single image). The Cap is
matched by eq. (1) against the store's CapSets at the smallest stored Ω at least that estimate
(a database cap that sees as much as the sensor did), and eq. (4) gives each neighbour's best
view, the start of the alignment that comes next. On the default database, three noisy views of
a model (``benchmarks/bench_neighbours.py``: 3 views about 25 degrees apart, sensed Ω 0.58 sr
median) find it first in 36% of 138 scans and among its 3 nearest in 61%; matching at the stored
Ω nearest the estimate instead gives 31% and 57%, and at 4π 15% and 33%.

Frames: the sensor views' poses and centre are in the sensor's frame (``SensorViews``); view
indices refer to the store's 60 viewpoints (``views/directions``, object frame of each model).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from cgdb_mj.codebook import Codebook
from cgdb_mj.database import Database
from cgdb_mj.descriptors import check_omega, match, pack_bags
from cgdb_mj.errors import CgdbInputError
from cgdb_mj.features import SiftParams, views_features
from cgdb_mj.views import SensorViews, depth_range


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


def sensed_omega(sensor: SensorViews) -> float:
    """Solid angle (sr) of the smallest cap around the mean sensor direction that holds every sensor
    direction (directions from ``sensor.center`` to its cameras); 0 for one image, 4π when the
    directions cancel out (cameras all round)."""
    u = np.asarray(sensor.T_frame_camera, dtype=float).reshape(-1, 4, 4)[:, :3, 3] - np.asarray(sensor.center, dtype=float)
    norms = np.linalg.norm(u, axis=1, keepdims=True)
    if len(u) == 0 or not (norms > 1e-12).all():
        raise CgdbInputError("sensed_omega: need at least one camera, none at the object's centre")
    u /= norms
    v = u.sum(axis=0)
    norm = np.linalg.norm(v)
    if norm < 1e-9:
        return 4.0 * np.pi
    cos_max = float(np.clip(u @ (v / norm), -1.0, 1.0).min())
    return 2.0 * np.pi * (1.0 - cos_max)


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
) -> Neighbours:
    """The k models of ``db`` nearest to what ``sensor`` saw (eq. (1)), with their best views (eq. (4)).

    The sensor views must have the store's view geometry (`views.normalize_sensor_views` with the
    store's ``config.views``). omega (sr): the solid angle to match at, by default the scan's
    `sensed_omega`; the store's CapSets at `matching_omega` of it are used. prior: the Jaccard
    prior in words (`descriptors`; 0 is eq. (3)). exclude: model names left out (e.g. the scanned
    model itself, for a leave-one-out test). The store's codebook and CapSets are read once per
    `Database` and kept in memory.
    """
    views = db.config.views
    gray = np.asarray(sensor.gray)
    same_geometry = (
        gray.ndim == 3 and gray.shape[1:] == (views.height, views.width) and np.allclose(sensor.K, views.K)
        and np.allclose((sensor.near, sensor.far), depth_range(sensor.radius, views))
    )
    if not same_geometry:
        raise CgdbInputError(
            f"sensor views of shape {gray.shape} do not have the store's view geometry ({views}): "
            "normalise them with views.normalize_sensor_views(..., params=db.config.views)"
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
    cap = sensed_cap(sensor, db.codebook(), db.config.sift)
    # The excluded models are dropped from a longer list rather than from the store: no copy of it.
    found = match(cap, db.capsets(at), k + len(exclude), sizes=db.capset_sizes(at), prior=prior)
    keep = np.array([db.names[i] not in exclude for i in found.models])
    keep &= np.cumsum(keep) <= k
    models = found.models[keep]
    return Neighbours(
        names=tuple(db.names[i] for i in models), models=models, distances=found.distances[keep],
        views=found.views[keep], omega=at, sensed_omega=estimate, cap=cap,
    )
