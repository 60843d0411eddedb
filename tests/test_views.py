"""Views: the 60 truncated-icosahedron viewpoints, linear depth renders, grey mapping, sensor views."""

from __future__ import annotations

import math

import numpy as np
import pytest
import trimesh
from scipy.ndimage import binary_closing
from scipy.spatial import ConvexHull
from scipy.spatial.transform import Rotation

from cgdb_mj import CgdbInputError, ObjectModel
from cgdb_mj import views
from cgdb_mj.sensor import add_depth_noise, normalize_sensor_views
from cgdb_mj.views import DepthRenderer, ViewParams

CENTER = np.array([0.3, -0.2, 0.5])


@pytest.fixture(scope="module")
def sphere():
    """A unit sphere off the object-frame origin (a convex mesh: coacd is quick)."""
    m = trimesh.creation.icosphere(subdivisions=4, radius=1.0)
    m.apply_translation(CENTER)
    return ObjectModel.from_mesh(m, "unit_sphere")


@pytest.fixture(scope="module")
def sphere_renderer(sphere):
    with DepthRenderer(sphere) as r:
        yield r


# The L-shaped block: two boxes (centre, half-extents), no symmetry that would hide a pose error.
L_BOXES = ((np.zeros(3), np.array([0.05, 0.02, 0.015])), (np.array([0.03, 0.0, 0.065]), np.array([0.02, 0.02, 0.05])))


def _l_block() -> ObjectModel:
    parts = []
    for c, h in L_BOXES:
        b = trimesh.creation.box(2 * h)
        b.apply_translation(c)
        parts.append(b)
    return ObjectModel.from_mesh(trimesh.util.concatenate(parts), "l_block")


def _l_block_distance(p: np.ndarray) -> np.ndarray:
    """|signed distance| (n,) of points (n, 3) to the L block's surface (union of box SDFs)."""
    sdf = []
    for c, h in L_BOXES:
        q = np.abs(p - c) - h
        sdf.append(np.linalg.norm(np.maximum(q, 0.0), axis=1) + np.minimum(q.max(axis=1), 0.0))
    return np.abs(np.minimum(*sdf))


# ---------------------------------------------------------------------------------------------
# Viewpoints


def test_viewpoints_are_the_truncated_icosahedron_vertices():
    v = views.viewpoints()
    assert v.shape == (60, 3)
    np.testing.assert_allclose(np.linalg.norm(v, axis=1), 1.0, atol=1e-12)
    assert len(np.unique(v.round(9), axis=0)) == 60
    # Each vertex has exactly 3 nearest neighbours, all at the same (edge) distance.
    d = np.linalg.norm(v[:, None] - v[None], axis=2)
    d_sorted = np.sort(d, axis=1)[:, 1:]
    edge = d_sorted[0, 0]
    np.testing.assert_allclose(d_sorted[:, :3], edge, rtol=1e-9)
    assert np.all(d_sorted[:, 3] > edge * 1.2)
    # The hull's faces, merged by plane, are 12 pentagons and 20 hexagons.
    hull = ConvexHull(v)
    planes = np.unique(hull.equations.round(9), axis=0)
    sizes = [int(np.sum(np.abs(v @ p[:3] + p[3]) < 1e-9)) for p in planes]
    assert sorted(sizes) == [5] * 12 + [6] * 20


def test_viewpoint_order_is_documented_and_angles_match():
    v = views.viewpoints()
    np.testing.assert_array_equal(v, views.viewpoints())
    assert np.all(np.diff(v[:, 2].round(9)) <= 0)  # from the +z pole down
    assert v[0, 2] == v[:, 2].max()
    # The nearest to a pole are the (0, ±1, ±3φ) vertices, 11.6° off it: the +z up rule of look_at
    # holds for every viewpoint (it switches within 8°).
    phi = (1 + math.sqrt(5)) / 2
    pole_z = np.abs(v[:, 2]).max()
    assert pole_z == pytest.approx(3 * phi / math.sqrt(1 + 9 * phi**2)) and pole_z < math.cos(math.radians(8))
    # Within each ring of equal z, by azimuth atan2(y, x) ascending: the stored views' order.
    z, azimuth = v[:, 2].round(9), np.arctan2(v[:, 1], v[:, 0])
    for ring in np.unique(z):
        assert np.all(np.diff(azimuth[z == ring]) > 0), f"ring z = {ring}"
    a = views.view_angles()
    assert a.shape == (60, 60)
    np.testing.assert_allclose(a, a.T)
    np.testing.assert_allclose(np.diag(a), 0.0, atol=1e-7)
    assert a.max() == pytest.approx(math.pi)  # every viewpoint has its antipode


def test_view_poses_look_at_the_centre_with_a_rigid_opencv_frame():
    poses = views.view_poses(CENTER, 2.0)
    d = views.view_distance(2.0)
    for T, v in zip(poses, views.viewpoints()):
        R = T[:3, :3]
        np.testing.assert_allclose(R.T @ R, np.eye(3), atol=1e-12)
        assert np.linalg.det(R) == pytest.approx(1.0)
        np.testing.assert_allclose(T[:3, 3], CENTER + d * v, atol=1e-12)
        np.testing.assert_allclose(R[:, 2], -v, atol=1e-12)  # optical axis through the centre
        assert R[2, 1] <= 1e-12  # +z points up in the image (image y is down)
    # At the poles the up rule switches instead of degenerating.
    T = views.look_at([0, 0, 5.0], [0, 0, 0])
    np.testing.assert_allclose(T[:3, :3].T @ T[:3, :3], np.eye(3), atol=1e-12)


def test_face_directions_are_the_outward_normals_of_the_bounding_box_faces_in_pairs():
    # A box turned and moved off the origin: its oriented bounding box is the box itself, whose
    # faces are perpendicular to the columns of the rotation.
    T = np.eye(4)
    T[:3, :3] = Rotation.from_euler("xyz", [0.4, -0.7, 1.2]).as_matrix()
    T[:3, 3] = [0.1, -0.2, 0.3]
    box = trimesh.creation.box((0.3, 0.2, 0.1), transform=T)
    d = views.face_directions(box)
    assert d.shape == (6, 3)
    np.testing.assert_allclose(d[1::2], -d[::2], atol=1e-12)  # +a, -a for each axis
    # Each is the outward normal of one of the box's faces, and the three axes are the box's.
    np.testing.assert_allclose((box.face_normals @ d.T).max(axis=0), 1.0, atol=1e-9)
    np.testing.assert_allclose(np.sort(np.abs(d[::2] @ T[:3, :3]), axis=1), [[0, 0, 1]] * 3, atol=1e-9)


# ---------------------------------------------------------------------------------------------
# Rendering


def test_unit_sphere_backprojects_to_radius_one_within_a_pixel(sphere, sphere_renderer):
    r = sphere_renderer
    assert r.backend in ("egl", "osmesa") and r.backend == views.gl_backend()
    poses = views.object_view_poses(sphere)
    f = r.K[0, 0]
    for i in (0, 17, 33, 59):
        depth = r.render(poses[i])
        pts = views.backproject(depth, r.K, poses[i])
        assert len(pts) > 0.6 * depth.size
        z = depth[depth > 0]
        err = np.abs(np.linalg.norm(pts - CENTER, axis=1) - 1.0)
        assert np.all(err < z / f), f"view {i}: radial error {err.max():.4g} m"
    # The silhouette fills the field of view up to the margin, as documented.
    d = views.view_distance(1.0)
    silhouette_px = f * math.tan(math.asin(1.0 / d))
    area = np.count_nonzero(r.render(poses[5]))
    assert area == pytest.approx(math.pi * silhouette_px**2, rel=0.02)
    # ViewParams: at margin 1.05 the sphere touches 95% of the half-height (tan(asin(sin 15° / 1.05))
    # / tan 15° = 0.949), whatever its size: the distance is margin * r / sin(fovy / 2).
    assert math.sqrt(area / math.pi) / (0.5 * r.params.height) == pytest.approx(0.949, abs=0.005)
    # A non-rigid pose is refused, not rendered as if it were one.
    with pytest.raises(CgdbInputError, match="rigid"):
        r.render(np.diag([2.0, 1.0, 1.0, 1.0]) @ poses[5])


def test_render_is_linear_depth_in_the_spheres_range(sphere, sphere_renderer):
    depth = sphere_renderer.render(views.viewpoints()[3])
    near, far = views.depth_range(1.0)
    obj = depth[depth > 0]
    assert obj.dtype == np.float32 and depth[0, 0] == 0.0  # background is 0
    assert obj.min() == pytest.approx(near, abs=2e-3)  # the sphere's front point
    assert obj.max() < views.view_distance(1.0)
    # The grey range is the sphere's depth range: its front point to its back point, d - r to d + r.
    assert far - near == pytest.approx(2.0) and (near + far) / 2 == pytest.approx(views.view_distance(1.0))


def test_same_render_twice_is_identical(sphere, sphere_renderer):
    a = sphere_renderer.render_views()
    b = sphere_renderer.render_views()
    assert a.shape == (60, 256, 256) and a.dtype == np.float32
    np.testing.assert_array_equal(a, b)
    np.testing.assert_array_equal(a, views.render_views(sphere))  # a fresh renderer too


def test_open_mesh_shows_its_inside():
    box = trimesh.creation.box((0.1, 0.1, 0.1))
    keep = box.face_normals[:, 2] < 0.5  # no lid: the camera above looks into the box
    open_box = trimesh.Trimesh(box.vertices, box.faces[keep], process=False)
    hull = trimesh.convex.convex_hull(box.vertices)
    obj = ObjectModel.from_parts(open_box, ((hull.vertices, hull.faces.astype(np.int32)),), "open_box")
    with DepthRenderer(obj) as r:
        T = views.look_at([0, 0, 0.5], [0, 0, 0], up=[0, 1, 0])
        depth = r.render(T)
        # A direction renders the database view from it: from above (+z), at the database distance
        # about the centre of mass (the box's centre), into the box again.
        from_above = r.render(np.array([0.0, 0.0, 1.0]))
        np.testing.assert_array_equal(from_above, r.render(views.view_poses(np.zeros(3), obj.max_radius,
                                                                            directions=[[0.0, 0.0, 1.0]])[0]))
    h, w = depth.shape
    # The inside of the bottom (a back face seen from above) is at 0.55 m.
    assert depth[h // 2, w // 2] == pytest.approx(0.55, abs=1e-3)
    assert obj.max_radius == pytest.approx(math.sqrt(3) * 0.05)
    assert from_above[h // 2, w // 2] == pytest.approx(views.view_distance(obj.max_radius) + 0.05, abs=1e-3)


def test_renderer_close_is_idempotent_and_a_closed_renderer_refuses(sphere):
    r = DepthRenderer(sphere)
    r.close()
    r.close()
    with pytest.raises(RuntimeError, match="closed"):
        r.render(views.viewpoints()[0])


def test_failed_init_leaves_a_renderer_safe_to_delete(sphere):
    from dataclasses import replace

    bad = replace(sphere, mesh=trimesh.Trimesh(np.zeros((3, 3)), [[0, 1, 2]], process=False))
    with pytest.raises(CgdbInputError, match="cannot compile"):
        DepthRenderer(bad)
    half = DepthRenderer.__new__(DepthRenderer)
    half.close()  # what __del__ does after an __init__ that raised before setting anything


# ---------------------------------------------------------------------------------------------
# Grey mapping


def test_gray_is_the_same_for_models_of_different_size():
    base = trimesh.creation.capsule(height=1.0, radius=0.3)
    big = ObjectModel.from_mesh(base, "capsule_big")
    small = big.scaled(0.05)
    grays = []
    for obj in (big, small):
        with DepthRenderer(obj) as r:
            depth = r.render_views()[[0, 20, 40]]
        grays.append(views.depth_to_gray(depth, *views.depth_range(obj.max_radius)))
    diff = np.abs(grays[0].astype(int) - grays[1].astype(int))
    assert grays[0].max() > 200 and np.count_nonzero(grays[0]) > 1000
    assert diff.max() <= 1 and np.mean(diff > 0) < 0.01


def test_depth_to_gray_maps_near_bright_far_dark_background_black():
    g = views.depth_to_gray(np.array([[1.0, 3.0, 2.0, 0.0, np.inf]], np.float32), 1.0, 3.0)
    np.testing.assert_array_equal(g, [[255, 1, 128, 0, 0]])
    # The nearest grey level: 2.9 m is 1 + 254 * 0.05 = 13.7, so 14.
    assert views.depth_to_gray(np.array([[2.9]], np.float32), 1.0, 3.0)[0, 0] == 14
    for near, far in ((2.0, 1.0), (1.0, 1.0)):  # an empty range too: no grey level is defined
        with pytest.raises(CgdbInputError):
            views.depth_to_gray(np.ones((2, 2)), near, far)


# ---------------------------------------------------------------------------------------------
# Sensor views


def test_sensor_depth_image_recovers_the_objects_surface():
    obj = _l_block()
    params = ViewParams(width=320, height=240, fovy=math.radians(45))  # a sensor unlike the database camera
    T_world_object = np.eye(4)
    T_world_object[:3, :3] = Rotation.from_euler("xyz", [0.3, -0.5, 1.1]).as_matrix()
    T_world_object[:3, 3] = [0.4, 0.1, 0.8]
    eye = T_world_object[:3, 3] + np.array([0.35, -0.25, 0.3])
    T_world_camera = views.look_at(eye, T_world_object[:3, 3] + [0.01, 0.02, 0.0], up=[0.2, 0.1, 1.0])
    with DepthRenderer(obj, params=params) as r:
        depth = r.render(np.linalg.inv(T_world_object) @ T_world_camera)
    K = views.camera_intrinsics(params.width, params.height, params.fovy)
    pts_world = views.backproject(depth, K, T_world_camera)
    pts_obj = (pts_world - T_world_object[:3, 3]) @ T_world_object[:3, :3]
    assert len(pts_obj) > 2000
    dist = _l_block_distance(pts_obj)
    pixel = np.linalg.norm(eye - T_world_object[:3, 3]) / K[0, 0]
    assert np.quantile(dist, 0.99) < 0.05 * pixel and dist.max() < 0.5 * pixel  # 0.05 rad off: 1.1 px

    # Normalised to the database geometry: points in the right place, scale near the true one.
    sv = normalize_sensor_views(depth[None], K, T_world_camera[None])
    assert sv.depth.shape == (1, 256, 256) and sv.gray.dtype == np.uint8
    # The sensed radius is the silhouette's half-extent about the view axis through the seen points'
    # centroid: the whole block's vertices, measured about that axis, give it (the silhouette's rim is
    # seen), to within a few pixels of the 320 x 240 sensor.
    centroid = pts_world.mean(axis=0)
    axis = (centroid - eye) / np.linalg.norm(centroid - eye)
    rel = np.asarray(obj.mesh.vertices) @ T_world_object[:3, :3].T + T_world_object[:3, 3] - centroid
    silhouette = np.linalg.norm(rel - (rel @ axis)[:, None] * axis, axis=1).max()
    assert sv.radius == pytest.approx(silhouette, rel=0.04)  # measured 2% under it
    assert sv.radius < obj.max_radius
    back = views.backproject(sv.depth[0], sv.K, sv.T_frame_camera[0])
    back_obj = (back - T_world_object[:3, 3]) @ T_world_object[:3, :3]
    d_back = _l_block_distance(back_obj)
    # Each sensor pixel is splatted over ~3 x 3 of the finer virtual pixels: errors up to 1.5 of them.
    virtual_pixel = views.view_distance(sv.radius) / sv.K[0, 0]
    assert np.quantile(d_back, 0.95) < 2 * virtual_pixel


def test_sensed_sphere_normalises_to_its_database_view(sphere, sphere_renderer):
    # A sensor close to the sphere, off its optical axis, with other intrinsics.
    params = ViewParams(width=320, height=240, fovy=math.radians(60))
    eye = CENTER + 3.0 * np.array([0.6, 0.0, 0.8])
    T = views.look_at(eye, CENTER + [0.3, 0.2, 0.0])
    with DepthRenderer(sphere, params=params) as r:
        depth = r.render(T)
    sv = normalize_sensor_views(depth[None], params.K, T[None])
    np.testing.assert_allclose(sv.center, CENTER, atol=0.05)
    assert sv.radius == pytest.approx(1.0, rel=0.06)
    db = sphere_renderer.render((eye - CENTER) / np.linalg.norm(eye - CENTER))
    db_gray = views.depth_to_gray(db, *views.depth_range(1.0))
    both = (db_gray > 0) & (sv.gray[0] > 0)
    assert np.count_nonzero(sv.gray[0]) == pytest.approx(np.count_nonzero(db_gray), rel=0.12)
    assert np.count_nonzero(both) > 0.85 * np.count_nonzero(db_gray)
    assert np.median(np.abs(sv.gray[0][both].astype(int) - db_gray[both])) < 12


def test_a_database_view_normalises_to_itself(sphere):
    # The evaluation queries the database's own views through the sensor path: they come back
    # as they were, pixel for pixel (a reprojection onto itself would dilate their rims).
    params = ViewParams()
    dirs = np.array([[0.0, -0.6, 0.8], [0.6, 0.0, 0.8]])
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    poses = views.view_poses(sphere.center_of_mass, sphere.max_radius, params, dirs)
    with DepthRenderer(sphere, params=params) as r:
        depths = np.stack([r.render(T) for T in poses])
    sv = normalize_sensor_views(depths, params.K, poses, params=params, center=sphere.center_of_mass,
                                radius=sphere.max_radius)
    np.testing.assert_array_equal(sv.depth, depths)
    np.testing.assert_allclose(sv.T_frame_camera, poses, atol=1e-12)


def test_nearby_sensed_views_share_one_bounding_sphere(sphere):
    params = ViewParams(width=160, height=120, fovy=math.radians(55))
    dirs = np.array([[0.0, -0.6, 0.8], [0.15, -0.6, 0.78], [-0.15, -0.65, 0.75]])
    poses = [views.look_at(CENTER + 2.5 * d / np.linalg.norm(d), CENTER) for d in dirs]
    with DepthRenderer(sphere, params=params) as r:
        depths = np.stack([add_depth_noise(r.render(T), seed=i) for i, T in enumerate(poses)])
    sv = normalize_sensor_views(depths, params.K, np.stack(poses))
    assert sv.depth.shape == (3, 256, 256) and sv.T_frame_camera.shape == (3, 4, 4)
    assert sv.radius == pytest.approx(1.0, rel=0.06)
    d = views.view_distance(sv.radius)
    np.testing.assert_allclose(np.linalg.norm(sv.T_frame_camera[:, :3, 3] - sv.center, axis=1), d)
    assert len(sv.points) == np.count_nonzero(depths)
    # Every virtual view is filled like a database view of the sphere: the sensor is 4x sparser than
    # the virtual camera, and splatting leaves no holes, not even at the grazing rim.
    full = np.pi * (sv.K[0, 0] * math.tan(math.asin(sv.radius / d))) ** 2
    for img in sv.depth > 0:
        assert np.count_nonzero(img) == pytest.approx(full, rel=0.04)
        closed = binary_closing(img, np.ones((5, 5), bool))
        assert np.count_nonzero(closed & ~img) < 0.01 * full  # 0.028 with one footprint for all points


def test_a_known_radius_is_kept_and_the_centre_still_estimated(sphere):
    # A caller who knows the object's size gives its radius alone: the views are made at that
    # radius's distance about the estimated centre.
    params = ViewParams(width=160, height=120, fovy=math.radians(55))
    eye = CENTER + 2.5 * np.array([0.0, -0.6, 0.8])
    T = views.look_at(eye, CENTER)
    with DepthRenderer(sphere, params=params) as r:
        depth = r.render(T)
    estimated = normalize_sensor_views(depth[None], params.K, T[None])
    sv = normalize_sensor_views(depth[None], params.K, T[None], radius=1.3)
    assert sv.radius == 1.3 and sv.radius != estimated.radius
    np.testing.assert_allclose(sv.center, estimated.center, atol=1e-12)
    assert np.linalg.norm(sv.T_frame_camera[0, :3, 3] - sv.center) == pytest.approx(views.view_distance(1.3))
    assert (sv.near, sv.far) == pytest.approx(views.depth_range(1.3))


def test_a_wide_depth_camera_is_taken_and_the_intrinsics_of_it_held_upright_are_not(sphere):
    # A 3:1 sensor (principal point at x = 240 px, beyond the 160 px height) is a camera like any.
    params = ViewParams(width=480, height=160, fovy=math.radians(40))
    T = views.look_at(CENTER + 3.5 * np.array([0.6, 0.0, 0.8]), CENTER)
    with DepthRenderer(sphere, params=params) as r:
        depth = r.render(T)
    sv = normalize_sensor_views(depth[None], params.K, T[None])
    assert sv.radius == pytest.approx(1.0, rel=0.06)
    # The same images with the K of that camera held upright (160 x 480): its principal point,
    # (80, 240) px, lies below the 160 px images.
    with pytest.raises(CgdbInputError, match="principal point"):
        normalize_sensor_views(depth[None], ViewParams(width=160, height=480, fovy=params.fovy).K, T[None])


def test_points_to_depth_keeps_the_nearest_point_per_pixel():
    K = views.camera_intrinsics(8, 8, math.radians(60))
    pts = np.array([[0.0, 0.0, 2.0], [0.0, 0.0, 1.0], [0.0, 0.0, 3.0], [0.0, 0.0, -1.0]])
    d = views.points_to_depth(pts, K, 8, 8)
    assert np.count_nonzero(d) == 1 and d.max() == 1.0
    d3 = views.points_to_depth(pts[:1], K, 8, 8, footprint=3)
    assert np.count_nonzero(d3) == 9
    # A point lands on the pixel whose centre is nearest its projection (u, v) = (4.6, 2.2): (5, 2);
    # a footprint of 3 covers the 3 x 3 pixels around that one.
    f, c = K[0, 0], K[0, 2]
    p = np.array([[(4.6 - c) / f * 2.0, (2.2 - c) / f * 2.0, 2.0]])
    assert list(zip(*np.nonzero(views.points_to_depth(p, K, 8, 8)))) == [(2, 5)]
    rows, cols = np.nonzero(views.points_to_depth(p, K, 8, 8, footprint=3))
    assert set(zip(rows, cols)) == {(r, c) for r in (1, 2, 3) for c in (4, 5, 6)}
    # At the image's right edge the square is cut off, not wrapped onto the next row's first pixel.
    edge = np.array([[(7.0 - c) / f * 2.0, 0.0, 2.0]])
    rows, cols = np.nonzero(views.points_to_depth(edge, K, 8, 8, footprint=3))
    assert len(rows) == 6 and set(cols) == {6, 7}


def test_depth_noise_follows_its_model_and_is_seeded():
    depth = np.full((200, 200), 2.0, np.float32)
    depth[:10] = 0.0
    a = add_depth_noise(depth, seed=3)
    np.testing.assert_array_equal(a, add_depth_noise(depth, seed=3))
    assert not np.array_equal(a, add_depth_noise(depth, seed=4))
    assert np.all(a[:10] == 0)
    assert np.std(a[10:]) == pytest.approx(0.0012 + 0.0019 * 4.0, rel=0.05)
    q = add_depth_noise(depth, sigma0=0.0, sigma1=0.0, quantization=0.003, seed=0)
    np.testing.assert_allclose(q[10:], round(2.0 / 0.003) * 0.003, rtol=1e-6)


def test_bad_view_params_are_refused():
    with pytest.raises(CgdbInputError, match="width"):
        ViewParams(width=0)
    with pytest.raises(CgdbInputError, match="margin"):
        ViewParams(margin=0.5)


def test_bad_view_directions_spheres_and_sensor_input_are_named():
    for bad in ([[0.0, 0.0, 0.0]], np.zeros((0, 3)), [[np.nan, 0.0, 1.0]]):
        with pytest.raises(CgdbInputError, match="directions"):
            views.view_poses(np.zeros(3), 0.1, directions=bad)
    for center, radius in ((np.zeros(3), 0.0), (np.zeros(3), -0.2), (np.zeros(3), np.nan), (np.full(3, np.inf), 0.1)):
        with pytest.raises(CgdbInputError, match="finite radius > 0"):
            views.view_poses(center, radius)
    K = views.camera_intrinsics(64, 48, 0.8)
    depth = np.full((48, 64), 0.5)
    with pytest.raises(CgdbInputError, match="no depth images"):
        normalize_sensor_views([], K, np.zeros((0, 4, 4)))
    with pytest.raises(CgdbInputError, match="finite radius > 0"):
        normalize_sensor_views([depth], K, np.eye(4)[None], center=np.array([0.0, 0.0, 0.5]), radius=-0.2)


# ---------------------------------------------------------------------------------------------
# Backend choice (in fresh processes: PyOpenGL binds one platform per process)

_RENDER_SCRIPT = """
import sys, numpy as np, trimesh
from cgdb_mj import ObjectModel, views
m = trimesh.creation.icosphere(subdivisions=3)
obj = ObjectModel.from_parts(m, ((m.vertices, m.faces.astype(np.int32)),), "sphere")
with views.DepthRenderer(obj) as r:
    np.save(sys.argv[1], r.render(views.viewpoints()[4]))
    print(r.backend)
"""


def _run(script: str, env: dict[str, str], *args: str):
    import os
    import subprocess
    import sys

    full = {k: v for k, v in os.environ.items() if k not in ("MUJOCO_GL", "PYOPENGL_PLATFORM")} | env
    return subprocess.run([sys.executable, "-c", script, *args], env=full, capture_output=True, text=True, timeout=120)


def test_backend_falls_back_to_osmesa_when_egl_is_broken(tmp_path):
    egl_less = {"__EGL_VENDOR_LIBRARY_FILENAMES": str(tmp_path / "no_vendor.json")}  # glvnd finds no EGL driver
    out = _run(_RENDER_SCRIPT, egl_less, str(tmp_path / "osmesa.npy"))
    assert out.returncode == 0, out.stderr
    assert out.stdout.split()[-1] == "osmesa"
    default = _run(_RENDER_SCRIPT, {}, str(tmp_path / "default.npy"))
    assert default.returncode == 0, default.stderr
    a, b = np.load(tmp_path / "osmesa.npy"), np.load(tmp_path / "default.npy")
    np.testing.assert_array_equal(a > 0, b > 0)
    np.testing.assert_allclose(a, b, atol=1e-4)


def test_no_backend_gives_a_clear_error_saying_what_to_install(tmp_path):
    forced_broken_egl = {"MUJOCO_GL": "egl", "__EGL_VENDOR_LIBRARY_FILENAMES": str(tmp_path / "none.json")}
    out = _run("from cgdb_mj import views; views.gl_backend()", forced_broken_egl)
    assert out.returncode != 0
    assert "RendererUnavailable" in out.stderr and "apt-get install" in out.stderr
