"""The D2 shape distribution (Osada et al. 2002), a calibration baseline of the retrieval benchmark.

A model is described by the distribution of distances between pairs of random points on its
surface. Here ``points`` points are drawn area-uniformly (seeded), every one of their pairs is
measured, distances are divided by their mean (scale invariance, as Osada et al. normalise), and
the histogram over [0, ``max_ratio``) mean distances, the last bin also holding the tail, is
normalised to sum to 1. Models are compared by the L1 distance between histograms
(``scipy.spatial.distance.cdist(..., "cityblock")``).

D2 is what the issue's reference table measured on the same PSB split; the retrieval benchmark
reports it beside the CapSets so that its statistics can be checked against that table.
"""

from __future__ import annotations

import numpy as np
import trimesh
from scipy.spatial.distance import pdist

from cgdb_mj.errors import CgdbInputError

DEFAULT_POINTS = 1024
DEFAULT_BINS = 64
DEFAULT_MAX_RATIO = 3.0


def d2_histogram(mesh: trimesh.Trimesh, *, points: int = DEFAULT_POINTS, bins: int = DEFAULT_BINS,
                 max_ratio: float = DEFAULT_MAX_RATIO, seed: int = 0) -> np.ndarray:
    """(bins,) float64 D2 histogram of a mesh (any units: distances are in mean distances);
    invariant to rigid motion and uniform scale up to sampling noise. ``points`` (>= 2) points
    make points·(points − 1)/2 distances (``pdist``), held in memory at once.

    Raises:
        CgdbInputError: the mesh has no area or non-finite vertices, or a parameter is out of range.
    """
    if points < 2 or bins < 1 or not (np.isfinite(max_ratio) and max_ratio > 0):
        raise CgdbInputError(f"D2 needs points >= 2, bins >= 1 and a finite max_ratio > 0; got points={points},"
                             f" bins={bins}, max_ratio={max_ratio}")
    vertices = np.asarray(mesh.vertices, dtype=float)
    if len(mesh.faces) == 0 or not np.isfinite(vertices).all() or not mesh.area > 0:
        raise CgdbInputError("D2 needs a mesh with finite vertices and a positive surface area")
    samples, _ = trimesh.sample.sample_surface(mesh, points, seed=seed)
    d = pdist(samples)
    mean = d.mean()
    if not mean > 0:
        raise CgdbInputError("D2 needs a mesh whose surface points are not all coincident")
    index = np.minimum((d / mean * (bins / max_ratio)).astype(np.intp), bins - 1)  # the tail in the last bin
    hist = np.bincount(index, minlength=bins)
    return hist / hist.sum()
