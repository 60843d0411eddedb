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
