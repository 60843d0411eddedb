"""The CGDB's four scales: bring a model to a graspable size, then store it at 0.75, 1.0, 1.25, 1.5.

The CGDB's size measure is the *approximate radius*: the mean distance of the surface from its
centroid plus two standard deviations (robust to a few far-flung vertices, unlike the max radius).
A unit-less model (PSB) is scaled so that at scale 1.0 its approximate radius is
``REFERENCE_RADIUS`` = 6 cm: a mug-sized object (the YCB mug's is 6.4 cm) that the Barrett hand
(fingers 5 cm off its axis, 12.5 cm long) wraps comfortably; the four scales then span 4.5-9 cm.
A metric model (YCB) keeps its real size as scale 1.0.
"""

from __future__ import annotations

import numpy as np
import trimesh

SCALES = (0.75, 1.0, 1.25, 1.5)
REFERENCE_RADIUS = 0.06


def approximate_radius(mesh: trimesh.Trimesh) -> float:
    """The CGDB's approximate radius (m, in the mesh's units): mean + 2 std of the distance from
    the area-weighted surface centroid to the surface, area-weighted over the triangles
    (triangle centroids stand for their triangles, so no sampling and no seed is needed)."""
    tri = mesh.triangles
    area = mesh.area_faces
    total = area.sum()
    if not total > 0:
        return 0.0
    centres = tri.mean(axis=1)
    centroid = (centres * area[:, None]).sum(axis=0) / total
    d = np.linalg.norm(centres - centroid, axis=1)
    mean = (d * area).sum() / total
    std = np.sqrt(((d - mean) ** 2 * area).sum() / total)
    return float(mean + 2.0 * std)


def unit_scale(mesh: trimesh.Trimesh, metric: bool, reference_radius: float = REFERENCE_RADIUS) -> float:
    """Factor from the mesh's units to metres at scale 1.0: 1 for a metric mesh, else the factor
    that makes its approximate radius ``reference_radius`` metres."""
    if metric:
        return 1.0
    r = approximate_radius(mesh)
    return reference_radius / r if r > 0 else 1.0
