"""A partial scan aligned to a database model (paper §III-A): the model's pose in the sensor frame.

The rough stage follows the paper and compares like with like, since a partial scan cannot show
what the full model does:

1. **Centres.** A partial cloud's centroid lies on the seen surface, biased towards the camera by
   about half the object's depth, so it is not matched to the model's centre of mass. Both sides
   get the same estimate instead: `sensor.sensed_bounding_sphere` (on the mean view axis, one
   silhouette radius behind the nearest point) of the sensed points, and of the model's points
   visible from its best view. The model's centre of mass keeps its offset from its estimate.
2. **Rotation.** The sensed Cap's central direction (the centre of the smallest cap holding the
   cameras, `neighbours.smallest_cap`) and the model's best view (eq. 4) are put on one ray.
3. **Roll** about that ray: the model's silhouette from its best view (its mesh projected and
   rasterised) against the sensed one (the sensed points projected into a camera on the central
   direction), both in the database's normalised view geometry, are compared at every roll
   (``AlignParams.roll_step``, 1 degree) by intersection over union, through a polar warp and one
   circular correlation per radius (FFT). The best few peaks, ``AlignParams.hypotheses``, are kept.
4. **ICP** (kiss-icp's voxel-hash map and point-to-point registration with its robust kernel) of
   the sensed points against the part of the model that the sensor's cameras would see from the
   hypothesised pose (partial to partial: a z-buffer of surface samples from each camera), in
   ``AlignParams.icp_rounds`` rounds of shrinking correspondence distance, each round seeing the
   model anew from the refined pose. Voxel size, correspondence distance and kernel scale are
   fractions of the sensed radius, so the same settings serve a thimble and a kettle.

Each hypothesis is scored by its fitness (the share of sensed points within ``inlier`` × radius
of the visible model); the best one is kept. The silhouettes are rasterised with OpenCV rather
than rendered through a GL context, which takes 0.2 s to create per model against the 1 ms
this rasterisation takes; `tests/test_align.py` checks it against MuJoCo's render (IoU > 0.9).

Frames: the scan (``SensorViews``) is in the sensor frame; the model in its own (object) frame at
its stored scale; ``Alignment.T_sensor_model`` (4, 4) maps model points into the sensor frame.
"""

from __future__ import annotations

import itertools
import math
import time
from dataclasses import dataclass, field, replace

import cv2
import numpy as np
from scipy.spatial import cKDTree

from cgdb_mj.errors import CgdbInputError
from cgdb_mj.neighbours import smallest_cap
from cgdb_mj.objects import ObjectModel
from cgdb_mj.sensor import MIN_POINTS, SensorViews, sensed_bounding_sphere
from cgdb_mj.views import ViewParams, _camera_to_pixels, look_at, view_distance


@dataclass(frozen=True)
class AlignParams:
    """Alignment settings; lengths are fractions of the sensed bounding-sphere radius r.

    ``silhouette``: the view geometry of the silhouettes (the database's field of view and margin,
    96 pixels: the roll needs no more). ``roll_step`` (rad) <= 2 degrees; ``hypotheses`` rough poses
    refined by ICP, each at least ``separation`` (rad) of rotation from the others. ``samples``:
    surface points of the model (its silhouettes and visible part). ``icp_rounds``: (correspondence
    distance, kernel scale) per round, in r, each with at most ``icp_iterations`` iterations on a map
    of voxels of the correspondence distance holding ``points_per_voxel`` points; ``max_points``
    sensed points take part (``coarse_points`` in the first round, which every hypothesis gets). ``inlier``: a sensed point within this many r of the visible model
    counts for the fitness. ``min_fitness``: below it the alignment failed.
    """

    silhouette: ViewParams = field(default_factory=lambda: ViewParams(width=96, height=96))
    roll_step: float = math.radians(2.0)
    hypotheses: int = 3
    separation: float = math.radians(20.0)
    samples: int = 6000
    icp_rounds: tuple[tuple[float, float], ...] = ((0.25, 0.08), (0.08, 0.025), (0.04, 0.012))
    icp_iterations: int = 20
    points_per_voxel: int = 6
    max_points: int = 500
    coarse_points: int = 250
    inlier: float = 0.05
    min_fitness: float = 0.15
    seed: int = 0

    def __post_init__(self) -> None:
        if not 0 < self.roll_step <= math.radians(2.0) + 1e-12:
            raise CgdbInputError(f"AlignParams.roll_step={self.roll_step} rad: give a step in (0, 2 degrees]")
        if self.hypotheses < 1 or self.samples < 100 or min(self.max_points, self.coarse_points) < 50:
            raise CgdbInputError("AlignParams: need hypotheses >= 1, samples >= 100, max_points and coarse_points >= 50")
        if not self.icp_rounds or any(not (d > 0 and k > 0) for d, k in self.icp_rounds):
            raise CgdbInputError(f"AlignParams.icp_rounds={self.icp_rounds}: give (distance, kernel) pairs > 0")
        if not (self.inlier > 0 and 0 <= self.min_fitness <= 1 and self.icp_iterations >= 1 and self.points_per_voxel >= 1):
            raise CgdbInputError("AlignParams: inlier must be > 0, min_fitness in [0, 1], icp_iterations and "
                                 "points_per_voxel >= 1")


@dataclass(frozen=True)
class Alignment:
    """A model aligned to a scan. ``T_sensor_model`` (4, 4) maps model points into the sensor frame
    (``T_rough`` before ICP). ``fitness``: share of sensed points within the inlier distance of the
    model's visible part; ``inlier_rms`` (m) their RMS distance; ``overlap``: share of the visible
    model within the inlier distance of a sensed point; ``view`` (viewpoint index) and ``roll`` (rad)
    of the kept hypothesis and ``silhouette_iou`` its silhouette score; ``hypotheses`` (view, roll,
    IoU, fitness) of each one tried, the paper's (eq. 4's view) first;
    ``ok`` False with a ``reason`` when the alignment failed (fitness below the bound)."""

    T_sensor_model: np.ndarray
    T_rough: np.ndarray
    fitness: float
    inlier_rms: float
    overlap: float
    view: int
    roll: float
    silhouette_iou: float
    hypotheses: tuple[tuple[int, float, float, float], ...]
    seconds: float
    ok: bool = True
    reason: str = ""


@dataclass(frozen=True, eq=False)
class ModelSurface:
    """What alignment needs of a model, object frame, metres: seeded surface samples (n, 3) of its
    mesh and, per database viewpoint (``directions`` (60, 3)), the `partial_sphere` seen from it
    (``centers`` (60, 3), ``radii`` (60,)) and its silhouette in polar form (`polar_silhouette`:
    rows are image angles, columns radii, in the normalised view geometry), kept as what `align`
    compares a scan's against: its spectrum over the angles (``spectrum`` (60, a // 2 + 1, r)
    complex64) and its area (``area`` (60,)), `polar_spectra`. The views are
    scale-free, so a scaled model's surface (`scaled`) shares them."""

    samples: np.ndarray
    directions: np.ndarray
    centers: np.ndarray
    radii: np.ndarray
    spectrum: np.ndarray
    area: np.ndarray

    @classmethod
    def of(cls, obj: ObjectModel, directions: np.ndarray, params: AlignParams = AlignParams()) -> ModelSurface:
        """The surface of ``obj`` (its repaired mesh), ``params.samples`` points drawn area-uniformly
        (seeded), seen from each of ``directions`` (object frame, from the centre of mass)."""
        mesh = obj.mesh
        if len(mesh.faces) == 0 or not mesh.area > 0:
            raise CgdbInputError(f"{obj.name}: the mesh has no surface to align to")
        n = params.samples
        rng = np.random.default_rng(params.seed)
        tri = mesh.triangles
        area = mesh.area_faces
        face = rng.choice(len(area), size=n, p=area / area.sum())
        a, b = rng.random((2, n))
        flip = a + b > 1
        a, b = np.where(flip, 1 - a, a), np.where(flip, 1 - b, b)
        t = tri[face]
        pts = t[:, 0] + a[:, None] * (t[:, 1] - t[:, 0]) + b[:, None] * (t[:, 2] - t[:, 0])
        dirs = np.asarray(directions, dtype=float)
        com = np.asarray(obj.center_of_mass, dtype=float)
        centers, radii, polar = [], [], []
        for v in dirs:
            c, r = partial_sphere(pts, com, v, obj.max_radius)
            T = look_at(c + view_distance(r, params.silhouette) * v, c)
            centers.append(c)
            radii.append(r)
            polar.append(polar_silhouette(points_silhouette(pts, T, params.silhouette), params.roll_step))
        # The spectrum once per model, not once per alignment (each plan aligns a model at two
        # scales, and the store's models again and again): the same IoUs, a fifth of a roll's cost.
        return cls(pts, dirs, np.array(centers), np.array(radii), *polar_spectra(np.stack(polar)))

    def scaled(self, factor: float) -> ModelSurface:
        """The same surface scaled about the object frame's origin (as stored scales are)."""
        return replace(self, samples=self.samples * factor, centers=self.centers * factor, radii=self.radii * factor)


def visible_points(points: np.ndarray, eyes: np.ndarray, center: np.ndarray, cell: float, tolerance: float) -> np.ndarray:
    """Indices of ``points`` (n, 3) that some camera at ``eyes`` (k, 3), looking at ``center`` (3,),
    sees: per camera a z-buffer of the points over cells of ``cell`` m at the centre's distance,
    a point visible when within ``tolerance`` m of its cell's nearest point. Same frame for all."""
    seen = np.zeros(len(points), dtype=bool)
    for eye in np.atleast_2d(eyes):
        T = look_at(eye, center)
        cam = (points - T[:3, 3]) @ T[:3, :3]
        z = cam[:, 2]
        front = z > 1e-9
        d = float(np.linalg.norm(center - eye))
        # Points off a ±63° cone land in its border cells: no grid larger than the view needs.
        with np.errstate(divide="ignore", invalid="ignore"):
            u = np.floor(np.clip(cam[:, 0] / z, -2.0, 2.0) * d / cell)
            v = np.floor(np.clip(cam[:, 1] / z, -2.0, 2.0) * d / cell)
        idx = np.flatnonzero(front)
        if len(idx) == 0:
            continue
        u, v, zi = u[idx].astype(np.int64), v[idx].astype(np.int64), z[idx]
        u -= u.min()
        v -= v.min()
        key = u * (v.max() + 1) + v
        nearest = np.full(int(key.max()) + 1, np.inf)
        np.minimum.at(nearest, key, zi)
        seen[idx[zi <= nearest[key] + tolerance]] = True
    return np.flatnonzero(seen)


def partial_sphere(points: np.ndarray, center_of_mass: np.ndarray, direction: np.ndarray,
                   radius: float) -> tuple[np.ndarray, float]:
    """The `sensed_bounding_sphere` (centre (3,), radius m) of a model's surface samples ``points``
    (n, 3) as seen from ``direction`` (3,) (a unit vector from the centre of mass towards the
    camera), the camera at the database view distance of a sphere of ``radius`` m: the same
    estimate a scan from there gives."""
    eye = center_of_mass + view_distance(radius) * direction
    cell, tol = _visibility_scales(len(points), radius)
    seen = points[visible_points(points, eye[None], center_of_mass, cell, tol)]
    if len(seen) < 3:
        raise CgdbInputError("the model shows fewer than 3 surface points from a viewpoint")
    return sensed_bounding_sphere(seen, eye[None])


def estimate_scale(sensor: SensorViews, surface: ModelSurface, view: int) -> float:
    """The scan's size relative to the model as ``surface`` has it (its stored scale): the sensed
    silhouette radius over the model's seen from its viewpoint ``view`` (the best view) — the same
    measure on both, since a partial scan cannot measure the full model's radius."""
    _, r_sensed = _sensed_sphere(sensor)
    return r_sensed / float(surface.radii[view])


def bracketing_scales(relative_size: float, scales: tuple[float, ...]) -> tuple[float, ...]:
    """The stored scales standing for an object ``relative_size`` times a model's scale 1.0 (paper,
    footnote 2): the largest stored scale smaller than it and the smallest larger, or the nearest
    one where only one side exists (or where it equals a stored scale)."""
    if not (math.isfinite(relative_size) and relative_size > 0):
        raise CgdbInputError(f"bracketing_scales: the relative size {relative_size} must be finite and > 0")
    s = sorted(scales)
    below = [x for x in s if x <= relative_size]
    above = [x for x in s if x >= relative_size]
    if below and above:
        return tuple(sorted({below[-1], above[0]}))
    return (below[-1],) if below else (above[0],)


def points_silhouette(points: np.ndarray, T_frame_camera: np.ndarray, params: ViewParams) -> np.ndarray:
    """Mask (H, W) bool of points (n, 3) seen by the camera ``T_frame_camera`` with ``params``'
    intrinsics: each point's pixel, with the gaps between neighbouring points closed. Used alike
    for the sensed points and a model's surface samples, so both silhouettes are made the same way."""
    T = np.asarray(T_frame_camera, dtype=float)
    cam = (np.asarray(points, float) - T[:3, 3]) @ T[:3, :3]
    cam = cam[cam[:, 2] > 1e-9]
    u, v = _camera_to_pixels(cam, params.K)
    inside = (u >= 0) & (u < params.width) & (v >= 0) & (v < params.height)
    mask = np.zeros((params.height, params.width), dtype=np.uint8)
    mask[v[inside], u[inside]] = 1
    return cv2.morphologyEx(mask, cv2.MORPH_CLOSE, np.ones((5, 5), np.uint8)).astype(bool)


def polar_silhouette(mask: np.ndarray, step: float) -> np.ndarray:
    """A mask (H, W) about the image centre in polar form (a, r) float32, a = 2π / ``step`` angle
    rows (from +x, right, towards +y, down), r radius columns, each weighted by its radius (the
    area element), so that sums over it are areas."""
    n = int(round(2 * math.pi / step))
    h, w = mask.shape
    n_r = max(h, w) // 2
    flags = cv2.INTER_LINEAR | cv2.WARP_FILL_OUTLIERS | cv2.WARP_POLAR_LINEAR
    p = cv2.warpPolar(mask.astype(np.float32), (n_r, n), ((w - 1) / 2.0, (h - 1) / 2.0), 0.5 * math.hypot(w, h), flags)
    return p * (np.arange(n_r, dtype=np.float32) + 0.5)


def roll_iou(sensed: np.ndarray, models: np.ndarray) -> np.ndarray:
    """Intersection over union (m, a) of the ``sensed`` polar silhouette (a, r) with each of the
    ``models`` (m, a, r) turned by each of the a rolls: roll k turns a model's image by 2πk/a from
    +x towards +y, as a rotation about the camera's z axis does. One circular correlation per
    model (FFT), summed over radii before the inverse transform."""
    return spectrum_iou(sensed, *polar_spectra(models))


def polar_spectra(models: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """What `spectrum_iou` compares a scan against, of polar silhouettes (m, a, r): their spectra
    over the angles (m, a // 2 + 1, r) and their areas (m,)."""
    return np.fft.rfft(models, axis=1), models.sum(axis=(1, 2))


def spectrum_iou(sensed: np.ndarray, spectrum: np.ndarray, area: np.ndarray) -> np.ndarray:
    """`roll_iou` of the ``sensed`` polar silhouette (a, r) against models given by their
    spectra over the angles (m, a // 2 + 1, r) and areas (m,), as a `ModelSurface` keeps them."""
    n = sensed.shape[0]
    # Radius weights are in both polar images; the intersection needs them once.
    r = np.arange(sensed.shape[1], dtype=np.float32) + 0.5
    fs = np.fft.rfft(sensed / r, axis=0)
    inter = np.fft.irfft((fs[None] * np.conj(spectrum)).sum(axis=2), n=n, axis=1)
    return inter / np.maximum(sensed.sum() + area[:, None] - inter, 1e-12)


def _rot_z(phi: float) -> np.ndarray:
    c, s = math.cos(phi), math.sin(phi)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def _angle(Ra: np.ndarray, Rb: np.ndarray) -> float:
    return math.acos(max(-1.0, min(1.0, (np.trace(Ra.T @ Rb) - 1.0) / 2.0)))


def _memo(sensor: SensorViews) -> dict:
    """What alignment derives from a scan alone, kept with the scan (frozen: it holds while the
    scan lives), since a plan aligns every neighbour at every scale to the same scan."""
    return sensor.__dict__.setdefault("_align_memo", {})


def _sensed_sphere(sensor: SensorViews) -> tuple[np.ndarray, float]:
    memo = _memo(sensor)
    if "sphere" not in memo:
        pts = np.asarray(sensor.points, dtype=float)
        if pts.ndim != 2 or len(pts) < MIN_POINTS:
            raise CgdbInputError(f"the scan has {len(pts)} points, fewer than {MIN_POINTS}: too little to align")
        # Every 8th point: the same sphere to a fraction of a millimetre, for an eighth of the cost.
        memo["sphere"] = sensed_bounding_sphere(pts[::8] if len(pts) >= 8 * MIN_POINTS else pts,
                                                np.asarray(sensor.T_frame_camera)[:, :3, 3])
    return memo["sphere"]


def _scan(sensor: SensorViews, params: AlignParams) -> tuple:
    """The scan's side of an alignment: its sphere (centre, radius), the points ICP uses (all, and
    the coarse round's few), the camera centres, the silhouette camera on the Cap's central
    direction and the polar silhouette seen from it."""
    memo = _memo(sensor)
    if params not in memo:
        c_s, r_s = _sensed_sphere(sensor)
        points = _downsample(np.asarray(sensor.points, float), params.max_points, params.seed)
        few = points[:: max(1, len(points) // params.coarse_points)]
        eyes = np.asarray(sensor.T_frame_camera, float)[:, :3, 3]
        u, _ = smallest_cap(eyes - c_s)
        geo = params.silhouette
        Ts = look_at(c_s + view_distance(r_s, geo) * u, c_s)
        polar = polar_silhouette(points_silhouette(sensor.points, Ts, geo), params.roll_step)
        memo[params] = (c_s, r_s, points, few, eyes, Ts, polar)
    return memo[params]


def _visibility_scales(n_samples: int, radius: float) -> tuple[float, float]:
    """(cell, tolerance) m for `visible_points`: cells twice the samples' mean spacing on a sphere
    of ``radius``, so that every cell of a seen surface holds a sample, and 3% of the radius."""
    return 2.0 * math.sqrt(4 * math.pi * radius**2 / n_samples), 0.03 * radius


def _model_view(samples: np.ndarray, T_sensor_model: np.ndarray, eyes: np.ndarray, center: np.ndarray,
                radius: float) -> np.ndarray:
    """The model's surface ``samples`` the sensor's cameras at ``eyes`` would see with the model at
    ``T_sensor_model``, in the sensor frame (m, 3)."""
    pts = samples @ T_sensor_model[:3, :3].T + T_sensor_model[:3, 3]
    cell, tol = _visibility_scales(len(samples), radius)
    return pts[visible_points(pts, eyes, center, cell, tol)]


def _icp(points: np.ndarray, samples: np.ndarray, T: np.ndarray, eyes: np.ndarray, center: np.ndarray, radius: float,
         rounds: tuple[tuple[float, float], ...], params: AlignParams) -> np.ndarray:
    """``T`` (4, 4) refined by kiss-icp ``rounds`` of the sensed points against the model's visible part."""
    from kiss_icp.mapping import VoxelHashMap
    from kiss_icp.registration import Registration

    # Converged when a step moves less than 0.01% of the radius (and turns less than 1e-4 rad).
    reg = Registration(max_num_iterations=params.icp_iterations, convergence_criterion=1e-4 * radius, max_num_threads=1)
    for distance, kernel in rounds:
        target = _model_view(samples, T, eyes, center, radius)
        if len(target) < 10:
            break
        # The map's neighbour search reaches the voxels around the query's: voxels of the
        # correspondence distance let every correspondence within it be found.
        vmap = VoxelHashMap(voxel_size=distance * radius, max_distance=1e9, max_points_per_voxel=params.points_per_voxel)
        vmap.add_points(target)
        delta = reg.align_points_to_map(points, vmap, np.eye(4), distance * radius, kernel * radius)
        if not np.isfinite(delta).all():
            break
        # delta moves the scan onto the model; the model moves by its inverse.
        T = np.linalg.inv(delta) @ T
    return T


def _score(points: np.ndarray, target: np.ndarray, inlier: float) -> tuple[float, float, float]:
    """(fitness, inlier RMS m, overlap) of sensed ``points`` against the visible model ``target``."""
    if len(target) == 0:
        return 0.0, math.inf, 0.0
    d, _ = cKDTree(target).query(points, distance_upper_bound=inlier)
    hit = np.isfinite(d)
    back, _ = cKDTree(points).query(target, distance_upper_bound=inlier)
    rms = float(np.sqrt(np.mean(d[hit] ** 2))) if hit.any() else math.inf
    return float(hit.mean()), rms, float(np.isfinite(back).mean())


def _downsample(points: np.ndarray, n: int, seed: int) -> np.ndarray:
    if len(points) <= n:
        return points
    return points[np.sort(np.random.default_rng(seed).choice(len(points), n, replace=False))]


def align(
    sensor: SensorViews,
    surface: ModelSurface,
    best_view: int,
    *,
    params: AlignParams = AlignParams(),
    icp: bool = True,
) -> Alignment:
    """Align a model, given by its `ModelSurface` at a stored scale, to the scan: the model's pose in
    the sensor frame.

    ``best_view``: the model's best view for the scan's Cap (eq. 4; ``Neighbours.views[i]``), an
    index into ``surface.directions``. Its best roll is always a hypothesis (the paper's rough
    alignment); the other ``params.hypotheses - 1`` are the best (view, roll) pairs by silhouette
    IoU over all viewpoints, since eq. (4)'s view is often far from the true one on a partial scan
    (`benchmarks/bench_align.py` measures both). ``icp=False`` stops after the rough stage. A failed
    alignment (fitness below ``params.min_fitness``) comes back with ``ok`` False and its reason;
    bad input (too few points, a view out of range) is a CgdbInputError.
    """
    t0 = time.perf_counter()
    if not 0 <= int(best_view) < len(surface.directions):
        raise CgdbInputError(f"best_view {best_view} is not one of the model's {len(surface.directions)} viewpoints")
    c_s, r_s, points, few, eyes, Ts, polar = _scan(sensor, params)
    geo = params.silhouette
    iou = spectrum_iou(polar, surface.spectrum, surface.area)
    n_roll = iou.shape[1]

    def pose(view: int, k: int) -> np.ndarray:
        c, v = surface.centers[view], surface.directions[view]
        Tm = look_at(c + view_distance(float(surface.radii[view]), geo) * v, c)
        T = np.eye(4)
        T[:3, :3] = Ts[:3, :3] @ _rot_z(2 * math.pi * k / n_roll) @ Tm[:3, :3].T
        T[:3, 3] = c_s - T[:3, :3] @ c
        return T

    # The paper's hypothesis first, then the best silhouette matches unlike every one kept.
    order = itertools.chain([(int(best_view), int(np.argmax(iou[best_view])))],
                            (divmod(int(f), n_roll) for f in np.argsort(-iou, axis=None, kind="stable")))
    hypotheses: list[tuple[int, int, np.ndarray]] = []
    for view, k in order:
        T = pose(view, k)
        if all(_angle(T[:3, :3], H[:3, :3]) >= params.separation for _, _, H in hypotheses):
            hypotheses.append((view, k, T))
            if len(hypotheses) == params.hypotheses:
                break

    # Every hypothesis gets the first, coarse ICP round; the best of them the finer ones.
    inlier = params.inlier * r_s
    coarse, rest = params.icp_rounds[:1], params.icp_rounds[1:]
    scored = []
    for view, k, rough in hypotheses:
        T = _icp(few, surface.samples, rough, eyes, c_s, r_s, coarse, params) if icp else rough
        score = _score(few, _model_view(surface.samples, T, eyes, c_s, r_s), inlier)
        scored.append((score[0], -score[1], view, k, rough, T, score))
    tried = tuple((view, 2 * math.pi * k / n_roll, float(iou[view, k]), sc[0]) for *_, view, k, _, _, sc in scored)
    *_, view, k, rough, T, (fit, rms, overlap) = max(scored, key=lambda x: (x[0], x[1]))
    if icp and rest:
        T = _icp(points, surface.samples, T, eyes, c_s, r_s, rest, params)
        fit, rms, overlap = _score(points, _model_view(surface.samples, T, eyes, c_s, r_s), inlier)
    roll, sil = 2 * math.pi * k / n_roll, float(iou[view, k])
    ok = fit >= params.min_fitness
    reason = "" if ok else f"fitness {fit:.2f} below {params.min_fitness}: the model does not fit the scan"
    return Alignment(T, rough, fit, rms, overlap, view, roll, sil, tried, time.perf_counter() - t0, ok, reason)
