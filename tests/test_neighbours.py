"""Neighbours of a partial scan: real renders of default-database models from sensor poses off the
database's viewpoints, through another camera, with depth noise, matched against the whole store."""

from __future__ import annotations

import math

import numpy as np
import pytest

from cgdb_mj import views
from cgdb_mj.database import Database
from cgdb_mj.demo import DEFAULT_DATABASE
from cgdb_mj.errors import CgdbInputError
from cgdb_mj.neighbours import matching_omega, nearest_models, sensed_cap, sensed_omega, smallest_cap
from cgdb_mj.sensor import SensorViews, nearby_directions, simulated_scan


@pytest.fixture(scope="module")
def db():
    return Database(DEFAULT_DATABASE)


def scan(db: Database, name: str, seed: int) -> SensorViews:
    """Three noisy depth images of a model from random nearby directions (about 25 degrees apart)."""
    dirs = nearby_directions(3, 0.4, seed)
    return simulated_scan(db.object_model(name, 1.0), dirs, seed=seed, params=db.config.views)


def fake_sensor(directions: np.ndarray) -> SensorViews:
    """Sensor views with only cameras (the solid angle needs nothing else)."""
    n = len(directions)
    poses = np.stack([views.look_at(3.0 * d, np.zeros(3)) for d in directions])
    blank = np.zeros((n, 8, 8))
    return SensorViews(blank, blank.astype(np.uint8), poses, np.eye(3), np.zeros(3), 1.0, 1.0, 2.0, np.zeros((0, 3)))


def test_sensed_omega_is_the_solid_angle_of_the_smallest_cap_holding_the_cameras():
    assert sensed_omega(fake_sensor(np.array([[0.0, 0.0, 1.0]]))) == pytest.approx(0.0, abs=1e-12)
    theta = math.radians(30)
    ring = np.array([[math.sin(theta) * math.cos(a), math.sin(theta) * math.sin(a), math.cos(theta)]
                     for a in np.linspace(0, 2 * math.pi, 5, endpoint=False)])
    assert sensed_omega(fake_sensor(ring)) == pytest.approx(2 * math.pi * (1 - math.cos(theta)))
    # Opposite cameras span a hemisphere, and nearly opposite ones nearly so (no jump to 4π).
    assert sensed_omega(fake_sensor(np.array([[0, 0, 1.0], [0, 0, -1.0]]))) == pytest.approx(2 * math.pi)
    assert sensed_omega(fake_sensor(np.array([[0, 0, 1.0], [0.01, 0, -1.0]]))) == pytest.approx(2 * math.pi, abs=0.05)
    # Cameras all round: the largest empty cap of an octahedron's vertices is a face's circumcap.
    octahedron = np.vstack([np.eye(3), -np.eye(3)])
    assert sensed_omega(fake_sensor(octahedron)) == pytest.approx(2 * math.pi * (1 + 1 / math.sqrt(3)))


def test_smallest_cap_holds_every_direction_and_no_trial_centre_does_better():
    rng = np.random.default_rng(0)
    trial = rng.normal(size=(100_000, 3))
    trial /= np.linalg.norm(trial, axis=1, keepdims=True)
    for spread in (0.1, 0.5, 1.0, 3.0):  # from a small cap to directions all round
        d = rng.normal(size=3) + spread * rng.normal(size=(8, 3))
        d /= np.linalg.norm(d, axis=1, keepdims=True)
        centre, cos_half = smallest_cap(d)
        assert np.linalg.norm(centre) == pytest.approx(1.0)
        assert (d @ centre >= cos_half - 1e-9).all()
        best_trial = (trial @ d.T).min(axis=1).max()
        assert best_trial <= cos_half + 1e-9
        assert best_trial == pytest.approx(cos_half, abs=0.02)


def test_the_matching_omega_is_the_smallest_stored_one_covering_the_scan():
    stored = (0.0, math.pi / 3, math.pi, 2 * math.pi, 4 * math.pi)
    assert matching_omega(stored, 0.0) == 0.0
    assert matching_omega(stored, 0.5) == math.pi / 3
    assert matching_omega(stored, math.pi) == math.pi
    assert matching_omega(stored, 3.5) == 2 * math.pi
    assert matching_omega((0.0, 1.0), 2.0) == 1.0
    with pytest.raises(CgdbInputError):
        matching_omega((), 1.0)


@pytest.mark.slow
def test_scanned_models_are_mostly_among_their_three_nearest(db):
    names = db.names[::2]
    hits = firsts = 0
    for name in names:
        sensor = scan(db, name, seed=db.index(name))
        found = nearest_models(db, sensor, k=3)
        hits += name in found.names
        firsts += found.names[0] == name
        assert found.omega == matching_omega(db.cap_omegas, found.sensed_omega)
        assert np.all(np.diff(found.distances) >= 0) and ((found.views >= 0) & (found.views < 60)).all()
    # These 35 scans (every other model, one seeded scan each) find their model among the 3 nearest
    # 19 times and first 16 times (benchmarks/bench_neighbours.py: 73% and 47% over 345 scans of all
    # 69 models); chance is 3 in 69. Two scans of margin for renderer differences between machines.
    assert hits >= 17, f"{hits} of {len(names)} among the 3 nearest"
    assert firsts >= 14, f"{firsts} of {len(names)} first"


def test_leaving_the_scanned_model_out_keeps_the_others_order(db):
    sensor = scan(db, "002_master_chef_can", seed=5)
    found = nearest_models(db, sensor, k=4)
    others = nearest_models(db, sensor, k=3, exclude=("002_master_chef_can",))
    assert "002_master_chef_can" not in others.names
    assert others.names == tuple(n for n in found.names if n != "002_master_chef_can")[:3]
    np.testing.assert_array_equal(others.cap, found.cap)


def test_a_cup_scan_finds_cups_when_the_cup_itself_is_left_out(db):
    sensor = scan(db, "065-a_cups", seed=3)
    found = nearest_models(db, sensor, k=3, exclude=("065-a_cups",))
    assert all(n.endswith("_cups") or n == "025_mug" for n in found.names), found.names


def test_sensed_cap_is_the_or_of_the_views_bags(db):
    sensor = scan(db, "025_mug", seed=1)
    cap = sensed_cap(sensor, db.codebook(), db.config.sift)
    singles = [sensed_cap(SensorViews(sensor.depth[i:i + 1], sensor.gray[i:i + 1], sensor.T_frame_camera[i:i + 1],
                                      sensor.K, sensor.center, sensor.radius, sensor.near, sensor.far, sensor.points),
                          db.codebook(), db.config.sift) for i in range(3)]
    np.testing.assert_array_equal(cap, np.bitwise_or.reduce(np.stack(singles)))
    assert cap.any()


def test_nearest_models_rejects_other_view_geometry_and_unknown_models(db):
    sensor = scan(db, "025_mug", seed=2)
    raw = SensorViews(sensor.depth[:, ::2, ::2], sensor.gray[:, ::2, ::2], sensor.T_frame_camera, sensor.K,
                      sensor.center, sensor.radius, sensor.near, sensor.far, sensor.points)
    with pytest.raises(CgdbInputError, match="view geometry"):
        nearest_models(db, raw)
    with pytest.raises(CgdbInputError, match="cannot exclude"):
        nearest_models(db, sensor, exclude=("no_such_model",))
    with pytest.raises(CgdbInputError, match="solid angle"):
        nearest_models(db, sensor, omega=20.0)
    assert "025_mug" not in nearest_models(db, sensor, k=3, exclude="025_mug").names
    with pytest.raises(CgdbInputError, match="k=0"):
        nearest_models(db, sensor, k=0, exclude="025_mug")
    obj = db.object_model("025_mug", 1.0)
    for bad in (np.zeros((1, 3)), np.zeros((0, 3))):
        with pytest.raises(CgdbInputError, match="non-zero"):
            simulated_scan(obj, bad)
    with pytest.raises(CgdbInputError, match="inside the bounding sphere"):
        simulated_scan(obj, np.eye(3), distance=0.5)


def test_a_cap_fixed_by_two_of_many_cameras_on_one_side_is_exact():
    # Five cameras within 30 degrees of +z, two of them opposite each other on that rim: the
    # smallest cap is the 30-degree one about +z, though no hull facet's circumcap is.
    theta = math.radians(30)
    d = np.array([[math.sin(theta), 0, math.cos(theta)], [-math.sin(theta), 0, math.cos(theta)],
                  [0, 0.1, 1.0], [0, -0.1, 1.0], [0.1, 0.05, 1.0]])
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    centre, cos_half = smallest_cap(d)
    np.testing.assert_allclose(centre, [0, 0, 1], atol=1e-9)
    assert cos_half == pytest.approx(math.cos(theta), abs=1e-9)
    assert sensed_omega(fake_sensor(d)) == pytest.approx(2 * math.pi * (1 - math.cos(theta)))


def test_each_neighbours_view_is_its_own_best_view_by_eq_4(db):
    # Eq. (4) for every neighbour kept, with the scanned model left out and after nearest(n): the
    # views stay with their models.
    from cgdb_mj.descriptors import best_view

    sensor = scan(db, "002_master_chef_can", seed=5)
    for found in (nearest_models(db, sensor, k=4), nearest_models(db, sensor, k=3, exclude="002_master_chef_can"),
                  nearest_models(db, sensor, k=4).nearest(2)):
        capsets = db.capsets(found.omega)
        assert len(found.views) == len(found.models) == len(found.names) == len(found.distances)
        expected = [int(best_view(found.cap, capsets[m])) for m in found.models]
        assert found.views.tolist() == expected


def test_nearest_models_refuses_views_normalised_to_another_camera_of_the_same_size(db):
    # The store's size of image but another margin (so other near and far), or another field of
    # view at the store's very view distance (so another K): both are refused.
    from dataclasses import replace as dc_replace

    store = db.config.views
    obj = db.object_model("025_mug", 1.0)
    wider = dc_replace(store, margin=1.3)
    fovy = math.radians(40)
    same_distance = dc_replace(store, fovy=fovy, margin=store.margin * math.sin(fovy / 2) / math.sin(store.fovy / 2))
    assert views.view_distance(1.0, same_distance) == pytest.approx(views.view_distance(1.0, store))
    for other in (wider, same_distance):
        sensor = simulated_scan(obj, nearby_directions(3, 0.4, 2), seed=2, params=other)
        with pytest.raises(CgdbInputError, match="view geometry"):
            nearest_models(db, sensor)
