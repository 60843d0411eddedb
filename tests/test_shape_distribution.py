"""The D2 shape distribution on shapes whose distance distributions are known."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh
from scipy.spatial.distance import cdist

from cgdb_mj.errors import CgdbInputError
from cgdb_mj.shape_distribution import d2_histogram


def test_a_sphere_has_the_analytic_distance_distribution():
    # Chords between uniform points of a unit sphere have density d/2 on [0, 2] and mean 4/3.
    h = d2_histogram(trimesh.creation.icosphere(subdivisions=5), points=2048, bins=30, max_ratio=3.0)
    edges = np.linspace(0.0, 3.0, 31) * 4.0 / 3.0  # bins in chord lengths
    lo, hi = np.minimum(edges[:-1], 2.0), np.minimum(edges[1:], 2.0)
    expected = (hi**2 - lo**2) / 4.0
    np.testing.assert_allclose(h, expected, atol=0.01)
    assert h.sum() == pytest.approx(1.0)


def test_d2_ignores_pose_and_scale_and_tells_shapes_apart():
    box = trimesh.creation.box((1.0, 0.2, 0.1))
    moved = box.copy()
    moved.apply_transform(trimesh.transformations.random_rotation_matrix(np.random.default_rng(1).random(3)))
    moved.apply_scale(40.0)
    sphere = trimesh.creation.icosphere(subdivisions=3)
    h = np.stack([d2_histogram(m) for m in (box, moved, sphere)])
    d = cdist(h, h, "cityblock")
    assert d[0, 1] < 0.1 < d[0, 2]
    np.testing.assert_array_equal(np.diag(d), 0.0)


def test_the_same_seed_gives_the_same_histogram():
    mesh = trimesh.creation.capsule(height=1.0, radius=0.3)
    np.testing.assert_array_equal(d2_histogram(mesh, seed=4), d2_histogram(mesh, seed=4))
    assert not np.array_equal(d2_histogram(mesh, seed=4), d2_histogram(mesh, seed=5))


def test_a_far_tail_lands_in_the_last_bin():
    # Two boxes far apart: most pairs' distances are near twice the mean, beyond max_ratio = 1.
    pair = trimesh.util.concatenate([trimesh.creation.box((1, 1, 1)),
                                     trimesh.creation.box((0.3, 0.3, 0.3)).apply_translation((10, 0, 0))])
    for bins, max_ratio in [(17, 3.0), (9, 3.7), (5, 0.1), (64, 1.0)]:
        h = d2_histogram(pair, bins=bins, max_ratio=max_ratio)
        assert h.shape == (bins,) and h.sum() == pytest.approx(1.0)
    assert d2_histogram(pair, bins=5, max_ratio=0.1)[-1] > 0.9


@pytest.mark.parametrize("bad", [dict(points=1), dict(bins=0), dict(max_ratio=0.0), dict(max_ratio=-1.0),
                                 dict(max_ratio=float("inf"))])
def test_out_of_range_parameters_are_refused(bad):
    # The message names the parameters, not something that went wrong later with them.
    with pytest.raises(CgdbInputError, match="D2 needs points >= 2, bins >= 1 and a finite max_ratio > 0"):
        d2_histogram(trimesh.creation.box((1, 1, 1)), **bad)


def test_a_mesh_without_area_is_refused():
    flat = trimesh.Trimesh(vertices=[[0, 0, 0], [1, 0, 0], [2, 0, 0]], faces=[[0, 1, 2]], process=False)
    with pytest.raises(CgdbInputError, match="surface area"):
        d2_histogram(flat)
    for bad in (np.nan, np.inf):  # an infinite vertex makes an infinite area, not a missing one
        with pytest.raises(CgdbInputError, match="finite vertices"):
            d2_histogram(trimesh.Trimesh(vertices=[[0, 0, bad], [1, 0, 0], [0, 1, 0]], faces=[[0, 1, 2]],
                                         process=False))
