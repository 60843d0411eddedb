"""Sensor input: what a robot's depth camera saw of an object, brought to the database's view geometry.

A scan is k metric depth images (OpenCV camera convention, background 0: the object must be
segmented, every non-object pixel 0 or non-finite), the camera's intrinsics ``K`` (3, 3) and each
image's camera pose ``T_frame_camera`` (4, 4) in one frame, the *sensor frame* (a robot's world or
base frame). `normalize_sensor_views` re-projects them into virtual database cameras
(`views.ViewParams`: the views a store's Caps are made of) and keeps every sensed point, in the
sensor frame, for alignment (`cgdb_mj.align`). `simulated_scan` makes such a scan of a model with
MuJoCo's renderer and a Kinect-like noise model (`add_depth_noise`), `load_depth` reads a depth
image from disk (``.npy`` metres or 16-bit PNG millimetres), and `transform_scan` re-expresses a
scan in another frame (a simulated scan is taken in its model's frame).

Conventions are those of `cgdb_mj.views` (camera frame x right, y down, z forward; depth in metres
along z; SI units).
"""

from __future__ import annotations

import math
import operator
import warnings
from collections.abc import Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from cgdb_mj.descriptors import unit_directions
from cgdb_mj.errors import CgdbInputError
from cgdb_mj.views import (
    DepthRenderer,
    ViewParams,
    _camera_to_pixels,
    _check_sphere,
    _pixels_to_camera,
    backproject,
    depth_range,
    depth_to_gray,
    look_at,
    points_to_depth,
    view_distance,
)

if TYPE_CHECKING:
    from cgdb_mj.objects import ObjectModel

__all__ = [
    "SENSOR",
    "SensorViews",
    "add_depth_noise",
    "check_intrinsics",
    "check_rigid",
    "load_depth",
    "nearby_directions",
    "normalize_sensor_views",
    "sensed_bounding_sphere",
    "simulated_scan",
    "splat_footprints",
    "transform_scan",
]


MIN_POINTS = 50
"""Fewest valid depth pixels a scan may have: below this no silhouette or alignment is meaningful."""


def check_intrinsics(K: np.ndarray) -> np.ndarray:
    """Pinhole intrinsics (3, 3) float64, or CgdbInputError naming what is wrong (shape, non-finite
    values, focal lengths <= 0, a last row other than (0, 0, 1))."""
    k = np.asarray(K, dtype=float)
    if k.shape != (3, 3):
        raise CgdbInputError(f"intrinsics K must be a (3, 3) matrix [[fx, 0, cx], [0, fy, cy], [0, 0, 1]], got shape {k.shape}")
    if not np.isfinite(k).all():
        raise CgdbInputError(f"intrinsics K has non-finite entries: {k.tolist()}")
    if not (k[0, 0] > 0 and k[1, 1] > 0):
        raise CgdbInputError(f"intrinsics K needs focal lengths fx, fy > 0 (pixels), got fx={k[0, 0]}, fy={k[1, 1]}")
    if not np.allclose(k[2], [0.0, 0.0, 1.0]) or abs(k[1, 0]) > 1e-9:
        raise CgdbInputError(f"intrinsics K must have last row (0, 0, 1) and K[1, 0] = 0, got {k.tolist()}")
    return k


def check_rigid(T: np.ndarray, what: str = "pose") -> np.ndarray:
    """Rigid transforms (..., 4, 4) float64 (a rotation, no scale or shear, last row 0 0 0 1,
    finite), or CgdbInputError naming the first bad one."""
    t = np.asarray(T, dtype=float)
    if t.ndim < 2 or t.shape[-2:] != (4, 4):
        raise CgdbInputError(f"{what} must be 4 x 4 rigid transforms (..., 4, 4), got shape {t.shape}")
    flat = t.reshape(-1, 4, 4)
    R = flat[:, :3, :3]
    ok = np.isfinite(flat).all(axis=(1, 2))
    ok &= np.abs(flat[:, 3] - [0.0, 0.0, 0.0, 1.0]).max(axis=1) < 1e-9
    with np.errstate(invalid="ignore"):
        ok &= np.abs(R.transpose(0, 2, 1) @ R - np.eye(3)).max(axis=(1, 2)) < 1e-5
        ok &= np.linalg.det(np.where(np.isfinite(R), R, 0.0)) > 0
    if not ok.all():
        i = int(np.flatnonzero(~ok)[0])
        raise CgdbInputError(f"{what} {i} is not a rigid transform (a rotation with no scale, last row 0 0 0 1, "
                             f"finite): {flat[i].round(6).tolist()}")
    return t


def splat_footprints(
    depth: np.ndarray, K: np.ndarray, T_frame_camera: np.ndarray, T_frame_target: np.ndarray, K_target: np.ndarray,
    *, max_jump: float = 0.05, max_footprint: int = 7,
) -> np.ndarray:
    """Per valid pixel of ``depth`` (H, W) (row-major, as :func:`backproject` orders them), the
    square footprint (pixels, int) that closes the gaps between it and its neighbours once
    reprojected into the camera ``T_frame_target`` (4, 4) with ``K_target`` (3, 3): the largest
    distance, in target pixels, to a 4-neighbour on the same surface (depths within ``max_jump``
    relative of each other; a larger jump is an occlusion edge and is left open), rounded up, in
    [1, ``max_footprint``]."""
    z = np.asarray(depth, dtype=np.float64)
    valid = np.isfinite(z) & (z > 0)
    zz = np.where(valid, z, np.nan)
    h, w = z.shape
    v, u = np.mgrid[0:h, 0:w]
    cam = _pixels_to_camera(u, v, zz, K)
    T, Tt = np.asarray(T_frame_camera, dtype=float), np.asarray(T_frame_target, dtype=float)
    tgt = (cam @ T[:3, :3].T + T[:3, 3] - Tt[:3, 3]) @ Tt[:3, :3]
    with np.errstate(invalid="ignore", divide="ignore"):
        uv = np.stack([K_target[0, 0] * tgt[..., 0] / tgt[..., 2], K_target[1, 1] * tgt[..., 1] / tgt[..., 2]], -1)
    spacing = np.zeros((h, w))
    for axis in (0, 1):
        a = [slice(None), slice(None)]
        b = [slice(None), slice(None)]
        a[axis], b[axis] = slice(1, None), slice(None, -1)
        a, b = tuple(a), tuple(b)
        with np.errstate(invalid="ignore"):
            same = valid[a] & valid[b] & (np.abs(zz[a] - zz[b]) < max_jump * np.fmin(zz[a], zz[b]))
            gap = np.where(same, np.abs(uv[a] - uv[b]).max(axis=-1), 0.0)
        spacing[a] = np.maximum(spacing[a], gap)
        spacing[b] = np.maximum(spacing[b], gap)
    return np.clip(np.ceil(spacing), 1, max_footprint).astype(np.int64)[valid]


def add_depth_noise(
    depth: np.ndarray,
    *,
    sigma0: float = 0.0012,
    sigma1: float = 0.0019,
    quantization: float = 0.0,
    seed: int = 0,
) -> np.ndarray:
    """``depth`` (..., H, W) metres with axial Gaussian noise of standard deviation
    σ(z) = sigma0 + sigma1 z² (m, z in m), then rounded to multiples of ``quantization`` (m, 0:
    none). Background (0 / non-finite) stays background. The defaults are about a Kinect-class
    structured-light sensor's axial noise (Nguyen et al., 3DIMPVT 2012: 1.2 mm + 1.9 mm/m² z²,
    dropping their small offset)."""
    if sigma0 < 0 or sigma1 < 0 or quantization < 0:
        raise CgdbInputError("add_depth_noise: sigma0, sigma1 and quantization must be >= 0")
    z = np.asarray(depth, dtype=np.float32)
    valid = np.isfinite(z) & (z > 0)
    rng = np.random.default_rng(seed)
    noisy = z + (sigma0 + sigma1 * z * z) * rng.standard_normal(z.shape, dtype=np.float32)
    if quantization > 0:
        noisy = np.rint(noisy / quantization) * quantization
    # Noise cannot push a surface behind the camera into "no return".
    return np.where(valid, np.maximum(noisy, np.float32(1e-6)), np.float32(0.0)).astype(np.float32)


@dataclass(frozen=True)
class SensorViews:
    """Sensed depth images normalised to the database's view geometry.

    ``depth`` (k, H, W) float32 m and ``gray`` (k, H, W) uint8 in virtual database cameras
    ``T_frame_camera`` (k, 4, 4) with intrinsics ``K`` (3, 3); ``center`` (3,) and ``radius`` (m)
    the estimated bounding sphere the cameras look at; ``near``, ``far`` (m) the grey mapping's depth
    range; ``points`` (n, 3) all sensed points, frame of the input poses (for alignment).
    """

    depth: np.ndarray
    gray: np.ndarray
    T_frame_camera: np.ndarray
    K: np.ndarray
    center: np.ndarray
    radius: float
    near: float
    far: float
    points: np.ndarray


def sensed_bounding_sphere(points: np.ndarray, eyes: np.ndarray) -> tuple[np.ndarray, float]:
    """A bounding sphere (centre (3,), radius m) of an object seen only from ``eyes`` (k, 3) as
    ``points`` (n, 3), same frame.

    A database view's scale is set by the full model's bounding sphere, which a partial scan cannot
    measure; what it does measure is the silhouette. With the mean viewing direction a (from the
    eyes to the points' centroid), the radius is the largest distance of a point from the axis
    along a through the centroid (the silhouette's half-extent: exact for a sphere), and the centre
    lies on that axis, one radius behind the nearest point (where a round object's centre is).
    Elongated objects seen end-on come out smaller than their true bounding sphere.
    """
    p = np.asarray(points, dtype=float)
    if p.ndim != 2 or p.shape[1] != 3 or len(p) < 3:
        raise CgdbInputError(f"sensed_bounding_sphere: need at least 3 points (n, 3), got shape {p.shape}")
    eyes = np.atleast_2d(np.asarray(eyes, dtype=float))
    centroid = p.mean(axis=0)
    dirs = centroid - eyes
    a = (dirs / np.linalg.norm(dirs, axis=1, keepdims=True)).mean(axis=0)
    a /= np.linalg.norm(a)
    rel = p - centroid
    along = rel @ a
    radius = float(np.linalg.norm(rel - along[:, None] * a, axis=1).max())
    if not radius > 0:
        raise CgdbInputError("sensed_bounding_sphere: the points lie on a line along the view; they have no extent")
    return centroid + (along.min() + radius) * a, radius


def normalize_sensor_views(
    depths: np.ndarray | Sequence[np.ndarray],
    K: np.ndarray,
    T_frame_cameras: np.ndarray,
    *,
    params: ViewParams = ViewParams(),
    center: np.ndarray | None = None,
    radius: float | None = None,
) -> SensorViews:
    """Metric depth images from a real (or simulated) sensor, brought to the database's view geometry.

    ``depths``: k images (H, W) metres (0 / non-finite: no return) with intrinsics ``K`` (3, 3),
    OpenCV convention, taken from camera poses ``T_frame_cameras`` (k, 4, 4) in one frame (the
    sensor's world). The object's bounding sphere is estimated from all points
    (:func:`sensed_bounding_sphere`) unless ``center`` (3,) and ``radius`` are given; each image's
    points are then reprojected into a virtual database camera placed on the ray from the centre
    through that image's real camera, at :func:`view_distance`, looking at the centre with the
    database's up rule (each point splatted over :func:`splat_footprints` so that a sparser sensor
    leaves no holes), and mapped to grey over :func:`depth_range` like a database view. An image
    already taken by that virtual camera (same pose, intrinsics and size) is kept as it is.
    """
    Ts = check_rigid(T_frame_cameras, "normalize_sensor_views: camera pose").reshape(-1, 4, 4)
    depths = [np.asarray(d) for d in depths]
    if not depths:
        raise CgdbInputError("normalize_sensor_views: no depth images: give at least one")
    if any(d.ndim != 2 for d in depths):
        raise CgdbInputError("normalize_sensor_views: depths must be k images (H, W): pass a (k, H, W) array or a list")
    if len(depths) != len(Ts):
        raise CgdbInputError(f"normalize_sensor_views: {len(depths)} depth images but {len(Ts)} camera poses")
    K = check_intrinsics(K)
    if any(d.dtype.kind not in "fiu" for d in depths):
        raise CgdbInputError("normalize_sensor_views: depth images must be numeric (metres)")
    _check_image_geometry(depths, K)
    clouds = [backproject(d, K, T) for d, T in zip(depths, Ts)]
    pts = np.concatenate(clouds)
    if len(pts) < MIN_POINTS:
        raise CgdbInputError(f"normalize_sensor_views: the depth images have {len(pts)} valid pixels, fewer than "
                             f"{MIN_POINTS}: is the object in view, and is the background 0?")
    keep, distance = _without_outliers(pts)
    if not keep.all():
        far = distance[~keep]
        span = f"{far.min():.3g} m" if len(far) == 1 else f"{far.min():.3g} to {far.max():.3g} m"
        warnings.warn(f"normalize_sensor_views: {len(far)} of {len(pts)} points lie {span} from the rest of the object "
                      "(background pixels not set to 0?); left out", stacklevel=2)
        # As if the sensor had returned nothing there: the stray pixels set to 0 (backproject's
        # points are the valid pixels in row-major order).
        offsets = np.cumsum([0] + [len(c) for c in clouds])
        for i, (a, b) in enumerate(zip(offsets[:-1], offsets[1:])):
            d = np.array(depths[i], dtype=np.float64)
            valid = np.isfinite(d) & (d > 0)
            d[valid] = np.where(keep[a:b], d[valid], 0.0)
            depths[i] = d
            clouds[i] = clouds[i][keep[a:b]]
        pts = pts[keep]
    _check_object_size(pts)
    _check_views_agree(depths, clouds, K, Ts)
    if center is None or radius is None:
        c_est, r_est = sensed_bounding_sphere(pts, Ts[:, :3, 3])
        center = c_est if center is None else center
        radius = r_est if radius is None else radius
    radius = float(radius)
    center = _check_sphere(center, radius, "normalize_sensor_views")
    Kv = params.K
    dist = view_distance(radius, params)
    out_T, out_depth = [], []
    same_intrinsics = np.allclose(K, Kv, rtol=1e-12, atol=0)
    for depth, cloud, T in zip(depths, clouds, Ts):
        ray = T[:3, 3] - center
        Tv = look_at(center + dist * ray / np.linalg.norm(ray), center)
        if (same_intrinsics and depth.shape == (params.height, params.width)
                and np.allclose(T, Tv, rtol=0, atol=1e-9 * dist)):
            # Already a database view of this sphere (the database's own views, as the evaluation
            # queries them): reprojecting it onto itself could only blur it.
            out_depth.append(np.where(np.isfinite(depth) & (depth > 0), depth, 0).astype(np.float32))
        else:
            cam = (cloud - Tv[:3, 3]) @ Tv[:3, :3]
            footprint = splat_footprints(depth, K, T, Tv, Kv)
            out_depth.append(points_to_depth(cam, Kv, params.width, params.height, footprint=footprint))
        out_T.append(Tv)
    depth = np.stack(out_depth)
    near, far = depth_range(radius, params)
    return SensorViews(
        depth=depth, gray=depth_to_gray(depth, near, far), T_frame_camera=np.stack(out_T), K=Kv,
        center=center, radius=float(radius), near=near, far=far, points=pts,
    )


# What a hand can grasp: an object seen larger or smaller than this is a unit error, not an object.
LARGEST_OBJECT = 3.0  # m across
SMALLEST_OBJECT = 0.005


# A point of the object seen in one image projects inside the object's silhouette in every other
# image. Measured on noisy simulated scans of five YCB objects, 3 images 25 degrees apart: a
# median 1.00 of them do (0.995 at the least); with the focal length 10x too large 0.06-0.41; 2x
# too large 0.62-0.92 (not caught).
MIN_AGREEMENT = 0.5


def views_agreement(depths: list[np.ndarray], clouds: list[np.ndarray], K: np.ndarray, Ts: np.ndarray,
                    samples: int = 400) -> np.ndarray:
    """(k, k) share of image i's points (``clouds[i]``, frame, up to ``samples`` of them) that
    project inside image j's silhouette (its valid pixels, 2 px of slack) through ``K`` and pose
    ``Ts[j]``; 1 on the diagonal. Wrong intrinsics or poses put the views' clouds apart."""
    import cv2

    k = len(depths)
    out = np.ones((k, k))
    masks = [cv2.dilate((np.isfinite(d) & (d > 0)).astype(np.uint8), np.ones((5, 5), np.uint8)) > 0 for d in depths]
    for i in range(k):
        pts = clouds[i][:: max(1, len(clouds[i]) // samples)]
        for j in range(k):
            if i == j or not len(pts):
                continue
            cam = (pts - Ts[j][:3, 3]) @ Ts[j][:3, :3]
            ahead = cam[:, 2] > 1e-9
            u, v = _camera_to_pixels(cam[ahead], K)
            h, w = masks[j].shape
            inside = (u >= 0) & (u < w) & (v >= 0) & (v < h)
            # Points behind the camera, or outside the image, miss its silhouette.
            out[i, j] = masks[j][v[inside], u[inside]].sum() / len(pts)
    return out


def _check_views_agree(depths: list[np.ndarray], clouds: list[np.ndarray], K: np.ndarray, Ts: np.ndarray) -> None:
    """A CgdbInputError when the images disagree on where the object is (`views_agreement`)."""
    if len(depths) < 2:
        return
    a = views_agreement(depths, clouds, K, Ts)
    median = float(np.median(a[~np.eye(len(a), dtype=bool)]))
    if median < MIN_AGREEMENT:
        raise CgdbInputError(f"normalize_sensor_views: the images disagree on where the object is: a median "
                             f"{median:.0%} of one image's points fall inside another's silhouette: wrong intrinsics "
                             "(a focal length in other units?), or poses that are not camera-to-frame in OpenCV axes")


def _check_image_geometry(depths: list[np.ndarray], K: np.ndarray) -> None:
    """One K fits images of one size, whose principal point lies inside them."""
    sizes = sorted({d.shape for d in depths})
    if len(sizes) > 1:
        raise CgdbInputError(f"normalize_sensor_views: images of {len(sizes)} sizes ({', '.join(f'{w}x{h}' for h, w in sizes)}) "
                             "share one K: give images of one camera, one size")
    h, w = sizes[0]
    cx, cy = K[0, 2], K[1, 2]
    if not (0 <= cx <= w and 0 <= cy <= h):
        raise CgdbInputError(f"normalize_sensor_views: the principal point ({cx:g}, {cy:g}) px lies outside the {w}x{h} "
                             "images: K is for another image size (or its rows are swapped)")


def _without_outliers(points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(n,) bool, the points that belong with the rest, and (n,) each point's distance (m) from the
    median point. A few far from the rest (a background pixel left at 1000 m) are out: over 10
    times the median distance and 0.2 m beyond it, at most 1% of the points (more is a scene, not
    stray pixels)."""
    d = np.linalg.norm(points - np.median(points, axis=0), axis=1)
    far = d > 10 * np.median(d) + 0.2
    return (~far if far.sum() <= 0.01 * len(points) else np.ones(len(points), bool)), d


def _check_object_size(points: np.ndarray) -> None:
    size = float(np.ptp(points, axis=0).max())
    if size > LARGEST_OBJECT:
        raise CgdbInputError(f"normalize_sensor_views: the object seen is {size:.3g} m across, no object a hand grasps: "
                             "depth in millimetres (a .npy must hold metres; a 16-bit .png millimetres), or poses in "
                             "millimetres?")
    if size < SMALLEST_OBJECT:
        raise CgdbInputError(f"normalize_sensor_views: the object seen is {size * 1000:.3g} mm across, too small to grasp: "
                             "depth or poses in kilometres, or intrinsics in another unit?")


SENSOR = ViewParams(width=320, height=240, fovy=math.radians(45.0))
"""A depth camera's geometry for simulated scans: 320 x 240 pixels, 45 degrees vertical field."""


def nearby_directions(k: int, spread: float = 0.4, seed: int = 0) -> np.ndarray:
    """(k, 3) unit directions for a simulated scan: a uniformly random first one, the others it
    perturbed by isotropic Gaussian noise of standard deviation ``spread`` and renormalised
    (0.4: a median 26 degrees from the first)."""
    k = operator.index(k)
    if k < 1 or not spread >= 0:
        raise CgdbInputError(f"nearby_directions: need k >= 1 and spread >= 0, got k={k}, spread={spread}")
    rng = np.random.default_rng(seed)
    first = rng.normal(size=3)
    first /= np.linalg.norm(first)
    d = first + spread * rng.normal(size=(k, 3))
    d[0] = first
    return d / np.linalg.norm(d, axis=1, keepdims=True)


def simulated_scan(
    obj: ObjectModel,
    directions: np.ndarray,
    *,
    sensor: ViewParams = SENSOR,
    distance: float = 4.0,
    noise: bool = True,
    seed: int = 0,
    params: ViewParams = ViewParams(),
) -> SensorViews:
    """What a robot's depth camera would see of ``obj``: one depth image per direction (k, 3)
    (object frame, from the centre of mass towards the camera), taken ``distance`` bounding-sphere
    radii from the centre with the ``sensor`` camera, with `add_depth_noise` (seeded, image i with
    seed + i) when ``noise``, then brought to the geometry ``params`` by `normalize_sensor_views`
    (whose frame is the object frame here)."""
    d = unit_directions(np.atleast_2d(directions))
    if not distance > 1.0:
        raise CgdbInputError(f"simulated_scan: distance={distance} radii puts the camera inside the bounding sphere")
    centre = np.asarray(obj.center_of_mass, dtype=float)
    poses = np.stack([look_at(centre + distance * obj.max_radius * u, centre) for u in d])
    with DepthRenderer(obj, params=sensor) as r:
        depths = np.stack([r.render(T) for T in poses])
    if noise:
        depths = np.stack([add_depth_noise(z, seed=seed + i) for i, z in enumerate(depths)])
    return normalize_sensor_views(depths, sensor.K, poses, params=params)


def transform_scan(sensor: SensorViews, T_new_frame: np.ndarray) -> SensorViews:
    """The same scan expressed in another frame: ``T_new_frame`` (4, 4) maps the scan's frame into
    the new one (cameras, centre and points move; images, intrinsics and radius stay)."""
    T = check_rigid(T_new_frame, "transform_scan: T_new_frame")
    return replace(
        sensor, T_frame_camera=T @ sensor.T_frame_camera, center=T[:3, :3] @ sensor.center + T[:3, 3],
        points=sensor.points @ T[:3, :3].T + T[:3, 3],
    )


def random_frame(seed: int, spread: float = 0.5) -> np.ndarray:
    """A seeded random rigid transform (4, 4): a uniformly random rotation and a translation of
    standard deviation ``spread`` m per axis. Where a scan expressed in the object's own frame
    would tell the planner which way the object stands (`transform_scan` moves it out)."""
    from scipy.spatial.transform import Rotation

    rng = np.random.default_rng((seed, 1))  # not the stream a scan's noise or directions draw from the same seed
    T = np.eye(4)
    T[:3, :3] = Rotation.random(random_state=rng).as_matrix()
    T[:3, 3] = rng.normal(scale=spread, size=3)
    return T


def load_depth(path: str | Path) -> np.ndarray:
    """A depth image (H, W) float32 metres from ``path``: ``.npy`` in metres (float) or a 16-bit
    ``.png`` in millimetres (the common depth-camera format). 0 (and non-finite) is no return: the
    object must be segmented, every other pixel 0."""
    p = Path(path)
    if not p.is_file():
        raise CgdbInputError(f"no depth image at {p}")
    if p.suffix.lower() == ".npy":
        try:
            z = np.load(p, allow_pickle=False)
        except (ValueError, OSError) as exc:
            raise CgdbInputError(f"{p}: not a readable .npy array ({exc})") from exc
        if z.dtype.kind != "f":
            raise CgdbInputError(f"{p}: a .npy depth image must be float metres, got dtype {z.dtype}")
    elif p.suffix.lower() == ".png":
        import cv2

        raw = cv2.imread(str(p), cv2.IMREAD_UNCHANGED)
        if raw is None:
            raise CgdbInputError(f"{p}: OpenCV cannot read this PNG")
        if raw.dtype != np.uint16:
            raise CgdbInputError(f"{p}: a PNG depth image must be 16-bit millimetres, got {raw.dtype}")
        z = raw.astype(np.float32) / 1000.0
    else:
        raise CgdbInputError(f"{p}: depth images are .npy (metres) or 16-bit .png (millimetres)")
    if z.ndim != 2:
        raise CgdbInputError(f"{p}: a depth image must be (H, W), got shape {z.shape}")
    return z.astype(np.float32)
