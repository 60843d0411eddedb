"""Alignment of partial scans: a model's own scan recovers its pose, the roll search's sign, scales."""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest
from scipy.spatial import cKDTree
from scipy.spatial.transform import Rotation

from cgdb_mj.align import ModelSurface, align, bracketing_scales, polar_silhouette, roll_iou
from cgdb_mj.database import Database
from cgdb_mj.demo import DEFAULT_DATABASE
from cgdb_mj.descriptors import best_view
from cgdb_mj.errors import CgdbInputError
from cgdb_mj.neighbours import matching_omega, sensed_cap, sensed_omega
from cgdb_mj.sensor import nearby_directions, simulated_scan, transform_scan


@pytest.fixture(scope="module")
def db():
    return Database(DEFAULT_DATABASE)


def scan_in_random_frame(db: Database, name: str, seed: int):
    obj = db.object_model(name, 1.0)
    scan = simulated_scan(obj, nearby_directions(3, 0.4, seed), seed=seed, params=db.config.views)
    T = np.eye(4)
    T[:3, :3] = Rotation.random(random_state=seed).as_matrix()
    T[:3, 3] = np.random.default_rng(seed).normal(size=3)
    return obj, transform_scan(scan, T), T


@pytest.mark.parametrize("name, seed", [("035_power_drill", 3), ("011_banana", 1), ("025_mug", 0), ("048_hammer", 2)])
def test_a_models_own_scan_recovers_its_pose(db, name, seed):
    obj, scan, T_true = scan_in_random_frame(db, name, seed)
    cap = sensed_cap(scan, db.codebook(), db.config.sift)
    view = int(best_view(cap, db.capsets(matching_omega(db.cap_omegas, sensed_omega(scan)))[db.index(name)]))
    surface = ModelSurface.of(obj, db.root["views/directions"][:])
    a = align(scan, surface, view)
    assert a.ok and a.fitness > 0.7
    E = a.T_sensor_model
    # The model's surface under the estimated pose lies on the surface under the true one.
    pe = surface.samples @ E[:3, :3].T + E[:3, 3]
    pt = surface.samples @ T_true[:3, :3].T + T_true[:3, 3]
    assert cKDTree(pt).query(pe)[0].mean() < 0.03 * obj.max_radius
    angle = math.degrees(Rotation.from_matrix(E[:3, :3] @ T_true[:3, :3].T).magnitude())
    assert angle < 10 and np.linalg.norm(E[:3, 3] - T_true[:3, 3]) < 0.005


def test_roll_search_finds_a_known_image_rotation():
    mask = np.zeros((96, 96), np.uint8)
    cv2.fillPoly(mask, [np.array([[48, 20], [70, 60], [40, 75], [30, 50]], np.int32)], 1)
    step = math.radians(2.0)
    for degrees in (30.0, 100.0, 250.0):
        # cv2's angle turns counter-clockwise on screen, i.e. from +x towards -y (y down).
        M = cv2.getRotationMatrix2D((47.5, 47.5), -degrees, 1.0)
        turned = cv2.warpAffine(mask, M, (96, 96), flags=cv2.INTER_NEAREST)
        iou = roll_iou(polar_silhouette(turned.astype(bool), step), polar_silhouette(mask.astype(bool), step)[None])[0]
        assert math.degrees(np.argmax(iou) * step) == pytest.approx(degrees, abs=2.5)
        assert iou.max() > 0.9


def test_roll_iou_is_the_overlap_over_the_union_of_the_turned_silhouettes():
    # The FFT's correlation and the areas against the direct sum over the polar cells, roll by roll.
    a, b = np.zeros((96, 96), np.uint8), np.zeros((96, 96), np.uint8)
    cv2.fillPoly(a, [np.array([[48, 20], [70, 60], [40, 75], [30, 50]], np.int32)], 1)
    cv2.circle(b, (55, 40), 18, 1, -1)
    step = math.radians(2.0)
    pa, pb = polar_silhouette(a.astype(bool), step), polar_silhouette(b.astype(bool), step)
    iou = roll_iou(pa, pb[None])[0]
    weight = np.arange(pa.shape[1], dtype=np.float32) + 0.5  # the radius weight, once in the overlap
    for k in (0, 13, 90, 170):
        inter = float(((pa / weight) * np.roll(pb, k, axis=0)).sum())
        assert iou[k] == pytest.approx(inter / (pa.sum() + pb.sum() - inter), rel=1e-4)
    assert 0 < iou.min() < iou.max() < 1


def test_bracketing_scales_are_the_stored_ones_either_side():
    s = (0.75, 1.0, 1.25, 1.5)
    assert bracketing_scales(1.1, s) == (1.0, 1.25)
    assert bracketing_scales(0.5, s) == (0.75,)
    assert bracketing_scales(2.0, s) == (1.5,)
    assert bracketing_scales(1.25, s) == (1.25,)
    with pytest.raises(CgdbInputError):
        bracketing_scales(float("nan"), s)


def test_alignment_refuses_a_scan_with_too_few_points_and_a_bad_view(db):
    obj, scan, _ = scan_in_random_frame(db, "025_mug", 0)
    surface = ModelSurface.of(obj, db.root["views/directions"][:])
    from dataclasses import replace

    with pytest.raises(CgdbInputError, match="points"):
        align(replace(scan, points=scan.points[:10]), surface, 0)
    with pytest.raises(CgdbInputError, match="viewpoints"):
        align(scan, surface, 60)


def test_an_alignment_below_the_fitness_bound_fails_and_says_so(db):
    from dataclasses import replace

    from cgdb_mj.align import AlignParams

    obj, scan, _ = scan_in_random_frame(db, "025_mug", 0)
    surface = ModelSurface.of(obj, db.root["views/directions"][:])
    a = align(scan, surface, 0)
    assert a.ok and a.reason == ""
    # The same fit judged against a bound just above it: the same pose, failed, the bound named.
    strict = align(scan, surface, 0, params=replace(AlignParams(), min_fitness=a.fitness + 0.01))
    assert not strict.ok and np.array_equal(strict.T_sensor_model, a.T_sensor_model)
    assert strict.reason.startswith(f"fitness {a.fitness:.2f} below")
    assert align(scan, surface, 0, params=replace(AlignParams(), min_fitness=a.fitness - 0.01)).ok
    # A model of another shape fits the mug's scan worse than the mug itself does.
    other = ModelSurface.of(db.object_model("011_banana", 1.0), db.root["views/directions"][:])
    assert align(scan, other, 0).fitness < a.fitness - 0.1


def test_a_model_surface_keeps_the_spectra_of_its_own_silhouettes(db):
    from cgdb_mj.align import AlignParams, points_silhouette, spectrum_iou
    from cgdb_mj.views import look_at, view_distance

    params = AlignParams()
    surface = ModelSurface.of(db.object_model("048_hammer", 1.0), db.root["views/directions"][:], params)
    geo = params.silhouette
    for v in (0, 17, 42):
        c = surface.centers[v]
        T = look_at(c + view_distance(float(surface.radii[v]), geo) * surface.directions[v], c)
        own = polar_silhouette(points_silhouette(surface.samples, T, geo), params.roll_step)
        iou = spectrum_iou(own, surface.spectrum, surface.area)
        # Its own view scores as the image against itself: best unturned.
        assert int(np.argmax(iou[v])) == 0 and iou[v, 0] > 0.9
        assert np.allclose(iou[v], roll_iou(own, own[None])[0], atol=1e-5)
    assert surface.spectrum.shape[:2] == (60, round(2 * math.pi / params.roll_step) // 2 + 1)


def test_scales_bracket_the_relative_size_whatever_order_they_are_stored_in():
    # A store's config may list its scales in any order: the bracket is by value.
    s = (1.5, 0.75, 1.25, 1.0)
    assert bracketing_scales(1.1, s) == (1.0, 1.25)
    assert bracketing_scales(0.5, s) == (0.75,)
    assert bracketing_scales(2.0, s) == (1.5,)
    assert bracketing_scales(1.3, s) == (1.25, 1.5)


def test_a_scan_of_a_larger_model_measures_its_size_against_each_stored_scale(db):
    # A model's surface at a stored scale is the scale-1 surface scaled, views included; a scan of
    # the model at 1.25 measures 1.25 times the scale-1 model and 1 times the 1.25 one.
    from cgdb_mj.align import estimate_scale
    from cgdb_mj.neighbours import smallest_cap

    directions = db.root["views/directions"][:]
    for name, seed in (("025_mug", 0), ("035_power_drill", 3)):
        surface = ModelSurface.of(db.object_model(name, 1.0), directions)
        big = db.object_model(name, 1.25)
        scaled, direct = surface.scaled(1.25), ModelSurface.of(big, directions)
        np.testing.assert_allclose(scaled.radii, direct.radii, rtol=1e-9)
        np.testing.assert_allclose(scaled.centers, direct.centers, atol=1e-9)
        np.testing.assert_allclose(scaled.samples, direct.samples, atol=1e-9)
        scan = simulated_scan(big, nearby_directions(3, 0.4, seed), seed=seed, params=db.config.views)
        u, _ = smallest_cap(scan.T_frame_camera[:, :3, 3] - scan.center)
        view = int(np.argmax(directions @ u))  # the viewpoint nearest the scan's central direction
        assert estimate_scale(scan, surface, view) == pytest.approx(1.25, rel=0.06)
        assert estimate_scale(scan, scaled, view) == pytest.approx(1.0, rel=0.06)


def test_the_inlier_rms_is_the_rms_distance_in_metres_of_the_sensed_points_near_the_model(db):
    from cgdb_mj.align import AlignParams

    obj, scan, _ = scan_in_random_frame(db, "025_mug", 0)
    surface = ModelSurface.of(obj, db.root["views/directions"][:])
    a = align(scan, surface, 0)
    E = a.T_sensor_model
    model = surface.samples @ E[:3, :3].T + E[:3, 3]
    inlier = AlignParams().inlier * scan.radius
    d = cKDTree(model).query(scan.points)[0]
    near = d[d < inlier]
    # Recomputed on every sensed point against the whole model (align uses 500 of them against the
    # part the cameras see, some 15% farther): the same RMS within 30%, in metres, not squared.
    assert a.inlier_rms == pytest.approx(float(np.sqrt(np.mean(near**2))), rel=0.3)
    assert 0.1 * inlier < a.inlier_rms < inlier


def test_a_models_rasterised_silhouette_is_what_mujoco_renders(db):
    # Alignment draws a model's silhouettes from its surface samples (no GL context per model); they
    # must be the silhouettes a depth camera at that pose sees, not mirrored, turned or shifted.
    from cgdb_mj.align import AlignParams, points_silhouette
    from cgdb_mj.views import DepthRenderer, look_at, view_distance

    geo = AlignParams().silhouette
    directions = db.root["views/directions"][:]
    for name in ("025_mug", "011_banana", "035_power_drill"):
        obj = db.object_model(name, 1.0)
        surface = ModelSurface.of(obj, directions)
        with DepthRenderer(obj, params=geo) as renderer:
            for v in range(0, 60, 12):
                c = surface.centers[v]
                T = look_at(c + view_distance(float(surface.radii[v]), geo) * directions[v], c)
                drawn, rendered = points_silhouette(surface.samples, T, geo), renderer.render(T) > 0
                assert (drawn & rendered).sum() / (drawn | rendered).sum() > 0.9, (name, v)


def test_visible_points_are_the_nearest_surface_along_each_camera_ray():
    # Two parallel 10 cm plates 4 cm apart on the z axis: a camera above sees the top plate only,
    # one below the bottom plate only, and two cameras see both; a plate half out of the way shows
    # its uncovered half.
    from cgdb_mj.align import _visibility_scales, visible_points

    g = np.linspace(-0.05, 0.05, 41)
    plate = np.stack(np.meshgrid(g, g), -1).reshape(-1, 2)
    top = np.c_[plate, np.full(len(plate), 0.02)]
    bottom = np.c_[plate, np.full(len(plate), -0.02)]
    points = np.vstack([top, bottom])
    n = len(plate)
    cell, tol = 0.005, 0.002
    above, below = np.array([[0.0, 0.0, 0.5]]), np.array([[0.0, 0.0, -0.5]])
    assert visible_points(points, above, np.zeros(3), cell, tol).tolist() == list(range(n))
    assert visible_points(points, below, np.zeros(3), cell, tol).tolist() == list(range(n, 2 * n))
    assert len(visible_points(points, np.vstack([above, below]), np.zeros(3), cell, tol)) == 2 * n
    shifted = np.vstack([top + [0.06, 0.0, 0.0], bottom])  # the top plate moved off the bottom's right half
    seen = visible_points(shifted, above, np.zeros(3), cell, tol)
    seen_bottom = shifted[seen[seen >= n]]
    assert np.isin(np.arange(n), seen).all()
    assert 0.3 * n < len(seen_bottom) < 0.7 * n and (seen_bottom[:, 0] < 0.015).all()
    # Two rods side by side, one nearer the camera: neither hides the other.
    x = np.linspace(-0.05, 0.05, 41)
    rods = np.vstack([np.c_[x, np.full(41, 0.05), np.full(41, 0.03)], np.c_[x, np.full(41, -0.05), np.full(41, -0.03)]])
    assert len(visible_points(rods, above, np.zeros(3), cell, tol)) == len(rods)
    # A sphere seen from off its axis: the side facing the camera, clear of the horizon, and none
    # of the far side.
    rng = np.random.default_rng(0)
    sphere = rng.normal(size=(4000, 3))
    sphere = 0.05 * sphere / np.linalg.norm(sphere, axis=1, keepdims=True)
    eye = np.array([0.3, -0.2, 0.25])
    facing = np.einsum("ij,ij->i", sphere / 0.05, (eye - sphere) / np.linalg.norm(eye - sphere, axis=1, keepdims=True))
    seen = np.zeros(len(sphere), bool)
    seen[visible_points(sphere, eye[None], np.zeros(3), *_visibility_scales(len(sphere), 0.05))] = True
    # (a z-buffer of samples: towards the horizon a cell's nearest sample hides some of its others)
    assert seen[facing > 0.9].all() and seen[facing > 0.5].mean() > 0.6 and seen[facing < -0.3].mean() < 0.02
