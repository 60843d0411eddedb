"""coacd's convex decomposition with nothing else imported: what `objects.decompose` runs in its
own process, or in a subprocess under a time limit (``python -c``, numpy and coacd only)."""

from __future__ import annotations

import json

import numpy as np


def coacd_hulls(vertices: np.ndarray, faces: np.ndarray, **params) -> list[tuple[np.ndarray, np.ndarray]]:
    """coacd's raw convex hulls of the mesh (``vertices`` (n, 3) float, ``faces`` (m, 3) int), as
    (vertices, faces) arrays; ``params``: `run_coacd`'s keyword arguments (`objects.CoacdParams`)."""
    import coacd

    coacd.set_log_level("error")
    result = coacd.run_coacd(coacd.Mesh(vertices, faces), **params)
    return [(np.asarray(a, dtype=float), np.asarray(b)) for a, b in result]


def decompose_files(given: str, got: str, params: str) -> None:
    """A subprocess's body: the mesh in the ``.npz`` ``given`` (``v``, ``f``) decomposed with the
    JSON ``params``, its hulls written to the ``.npz`` ``got`` (``n``, ``v0``, ``f0``, ...)."""
    with np.load(given) as z:
        hulls = coacd_hulls(z["v"], z["f"], **json.loads(params))
    np.savez(got, n=len(hulls), **{f"v{i}": a for i, (a, _) in enumerate(hulls)},
             **{f"f{i}": b for i, (_, b) in enumerate(hulls)})
