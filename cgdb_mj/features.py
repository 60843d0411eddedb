"""SIFT features of depth images (paper §II-B): OpenCV's SIFT on the 8-bit grey depth views.

Features are detected on the object only: the background (grey 0) is masked out, dilated by
``SiftParams.mask_dilation`` pixels so that keypoints on the silhouette, the strongest structure of a
depth image, are kept. Descriptors are OpenCV's, over a window ``SiftParams.descriptor_scale``
times OpenCV's own: 128 floats, each in [0, 255] (the normalised gradient histogram scaled by 512
and clipped). With the defaults below and the 256 x 256 views of ``cgdb_mj.views`` there are
about 46 features per view (the paper averaged 24).

A model's 60 views give a CSR batch: ``descriptors`` (N, 128) float32 and ``offsets`` (61,) int64,
view i owning rows ``offsets[i]:offsets[i + 1]``.
"""

from __future__ import annotations

import logging
import threading
from collections.abc import Iterable
from concurrent.futures import ThreadPoolExecutor
from dataclasses import asdict, dataclass
from types import MappingProxyType
from typing import TYPE_CHECKING

import numpy as np

from cgdb_mj import cache
from cgdb_mj.errors import CgdbInputError
from cgdb_mj.parallel import model_threads

if TYPE_CHECKING:
    from cgdb_mj.objects import ObjectModel
    from cgdb_mj.views import ViewParams

__all__ = ["OPENCV_DESCRIPTORS", "SiftParams", "object_features", "sift", "views_features"]

log = logging.getLogger(__name__)

DESCRIPTOR_SIZE = 128
OPENCV_DESCRIPTORS = MappingProxyType(
    {"descriptor_scale": 1.0, "descriptor_octave": 0, "descriptor_min_octave": -1})
"""The ``SiftParams`` descriptor settings of OpenCV's own descriptors: ``SiftParams(**OPENCV_DESCRIPTORS)``."""
# Bump when the rendering or feature code changes what it produces for the same parameters.
_FEATURES_VERSION = 1


@dataclass(frozen=True)
class SiftParams:
    """OpenCV SIFT settings (``cv2.SIFT_create``'s; OpenCV's defaults but the edge threshold) and the background mask.

    ``mask_dilation`` (pixels) widens the object mask: silhouette keypoints, whose centres often
    fall a pixel or two outside the object, are kept (0 px gives ~18 features per 256 x 256 view,
    2 px ~23, no mask ~31, on PSB + YCB models). ``crop_pad`` (pixels): SIFT runs on the object's
    bounding box grown by this much (half the time of the whole image, the same features up to a
    few at coarse scales, where the image border's reflection differs from the empty background).
    The contrast threshold barely matters: depth views have strong edges (0.01 to 0.04 changes
    the count by 5%). ``edge_threshold`` is 40, not OpenCV's 10: the edge test drops keypoints
    on straight edges, and a depth view's structure is its silhouette and depth steps. On the PSB
    train split 40 keeps 46 features per view instead of 35 and raises the nearest-neighbour
    precision of CapSet_π from 0.61 to 0.63, of CapSet_4π from 0.60 to 0.62 and of CapSet_0 from
    0.30 to 0.37 (k-means RootSIFT codebook, 1500 words; 20 and 100 score within 0.02 of 40).

    ``descriptor_scale``: each descriptor's window is this many times OpenCV's (the keypoint's
    size scaled by it; the keypoints themselves are unchanged), sampled ``descriptor_octave``
    pyramid octaves above the keypoint's own (0: at its own level) and never finer than octave
    ``descriptor_min_octave`` (-1: SIFT's 2x upsampled image, which more than half the keypoints
    come from; 0: the image itself). A wider window sees more of the shape around a silhouette
    corner than a stroke of it. On the PSB train split (k-means RootSIFT codebook, 1500 words; NN
    at Ω = 0 / π / 2π / 4π) OpenCV's windows (1, 0) give 0.37 / 0.63 / 0.65 / 0.62, the default
    (3, 0) 0.41 / 0.66 / 0.70 / 0.70 (``python -m cgdb_mj.retrieval --method kmeans``), (3, 1)
    0.40 / 0.65 / 0.71 / 0.68, (3, 0) with ``descriptor_min_octave=0`` 0.42 / 0.64 / 0.69 / 0.67
    and (2, 1) only 0.38 / 0.61 at Ω = 0 / π. Partial scans tell them apart: three noisy views of
    a default-database model find it first / among their 3 nearest in 47% / 73% of scans with
    the default, 41% / 69% with ``descriptor_min_octave=0`` (``benchmarks/bench_neighbours.py
    --seeds 5``), 36% / 62% with (3, 1) and 36% / 61% with (1, 0) (``--seeds 2``). The price is
    time: views + SIFT take 0.83 to 0.97 s per model with the default on two threads
    (``views_features``'s, OpenCV's too) and 1.8 to 1.9 s on one core; 0.58 to 0.68 s on two and
    1.19 s on one with ``descriptor_min_octave=0`` (the fast setting: no upsampled pyramid for
    the descriptors, a quarter of the pixels in the finest windows; the other descriptors move by
    a few units too, the pyramid then starting from the image itself); 0.38 s on two and 0.80 s
    on one with OpenCV's windows (``benchmarks/bench_views.py [--threads 1]``). Wider windows
    take a second OpenCV pass, on the crop grown by ``crop_pad`` times ``descriptor_scale``;
    ``OPENCV_DESCRIPTORS`` is OpenCV's one pass.
    Stores built before these settings existed read as OpenCV's.
    """

    n_features: int = 0  # 0: keep every feature passing the thresholds
    n_octave_layers: int = 3
    contrast_threshold: float = 0.04
    edge_threshold: float = 40.0
    sigma: float = 1.6
    mask_dilation: int = 2
    crop_pad: int = 16
    descriptor_scale: float = 3.0
    descriptor_octave: int = 0
    descriptor_min_octave: int = -1

    def __post_init__(self) -> None:
        if self.n_features < 0 or self.n_octave_layers < 1 or not 0 <= self.mask_dilation <= self.crop_pad:
            raise CgdbInputError(
                f"SiftParams: need n_features >= 0, n_octave_layers >= 1, 0 <= mask_dilation <= crop_pad ({self})"
            )
        if not (self.contrast_threshold > 0 and self.edge_threshold > 0 and self.sigma > 0):
            raise CgdbInputError(f"SiftParams: contrast_threshold, edge_threshold and sigma must be > 0 ({self})")
        octaves = (self.descriptor_octave, self.descriptor_min_octave)
        if (not 1.0 <= self.descriptor_scale <= 8.0 or not all(type(o) is int for o in octaves)
                or self.descriptor_octave not in (0, 1, 2, 3) or self.descriptor_min_octave not in (-1, 0, 1, 2)):
            raise CgdbInputError("SiftParams: need descriptor_scale in [1, 8], descriptor_octave in 0..3 and "
                                 f"descriptor_min_octave in -1..2 ({self})")

    @property
    def opencv_descriptors(self) -> bool:
        """True when the descriptors are OpenCV's own (one ``detectAndCompute`` pass)."""
        return all(getattr(self, k) == v for k, v in OPENCV_DESCRIPTORS.items())


def _detector(params: SiftParams):
    import cv2

    return cv2.SIFT_create(
        nfeatures=params.n_features,
        nOctaveLayers=params.n_octave_layers,
        contrastThreshold=params.contrast_threshold,
        edgeThreshold=params.edge_threshold,
        sigma=params.sigma,
    )


def _mask(gray: np.ndarray, dilation: int) -> np.ndarray:
    import cv2

    mask = (gray > 0).astype(np.uint8)
    if dilation > 0:
        mask = cv2.dilate(mask, np.ones((2 * dilation + 1, 2 * dilation + 1), np.uint8))
    return mask


def sift(gray: np.ndarray, params: SiftParams = SiftParams(), *, _detector_=None) -> tuple[np.ndarray, np.ndarray]:
    """SIFT features of one grey depth image (H, W) uint8 (0 = background).

    Returns keypoints (n, 4) float32 [x, y, size, angle] (pixels, x = column, y = row; size the
    diameter in pixels; angle in radians, counter-clockwise in OpenCV's sense) and descriptors
    (n, 128) float32, sorted by (y, x, size, angle) so that the output does not depend on OpenCV's
    internal order.
    """
    g = np.asarray(gray)
    if g.ndim != 2 or g.dtype != np.uint8:
        raise CgdbInputError(f"sift: expected a (H, W) uint8 grey image, got {g.dtype} of shape {g.shape}")
    empty = np.zeros((0, 4), np.float32), np.zeros((0, DESCRIPTOR_SIZE), np.float32)
    rows, cols = np.nonzero(g.any(axis=1))[0], np.nonzero(g.any(axis=0))[0]
    if len(rows) == 0:
        return empty
    crop, r0, c0 = _crop(g, rows, cols, params.crop_pad)
    det = _detector(params) if _detector_ is None else _detector_
    mask = _mask(crop, params.mask_dilation)
    if params.opencv_descriptors:
        kps, desc = det.detectAndCompute(crop, mask)
    else:
        kps, desc = det.detect(crop, mask), None
        if kps:
            kps, desc, (r0, c0) = _wide_descriptors(g, rows, cols, kps, (r0, c0), params, det)
    if not kps:
        return empty
    kp = np.array([(k.pt[0] + c0, k.pt[1] + r0, k.size / params.descriptor_scale, k.angle) for k in kps],
                  dtype=np.float32)
    kp[:, 3] = np.deg2rad(kp[:, 3])
    order = np.lexsort((kp[:, 3], kp[:, 2], kp[:, 0], kp[:, 1]))
    return kp[order], np.asarray(desc, dtype=np.float32)[order]


def _crop(g: np.ndarray, rows: np.ndarray, cols: np.ndarray, pad: int) -> tuple[np.ndarray, int, int]:
    """The object's bounding box (occupied ``rows``, ``cols``) grown by ``pad`` pixels, and its origin."""
    # Even crop origins keep the crop on the grid of SIFT's 2x upsampled first octave.
    r0, c0 = max(rows[0] - pad, 0) & ~1, max(cols[0] - pad, 0) & ~1
    return np.ascontiguousarray(g[r0 : rows[-1] + pad + 1, c0 : cols[-1] + pad + 1]), r0, c0


def _signed_octave(packed: int) -> int:
    low = packed & 0xFF
    return low - 256 if low >= 128 else low


def _wide_descriptors(g, rows, cols, kps, origin, params: SiftParams, det):
    """Descriptors of keypoints ``kps`` (some, detected on the crop at ``origin``) over windows
    ``params.descriptor_scale`` times OpenCV's, ``params.descriptor_octave`` octaves up and at
    octave ``params.descriptor_min_octave`` or coarser, computed on a crop grown in proportion;
    returns the keypoints (sizes scaled), the descriptors and the wider crop's origin."""
    import cv2

    scale = params.descriptor_scale
    wide, r0, c0 = _crop(g, rows, cols, round(params.crop_pad * scale))
    dr, dc = origin[0] - r0, origin[1] - c0
    # OpenCV samples a descriptor at the level its keypoint's octave field names (low byte: the
    # signed octave; next byte: the layer).
    up, lowest = params.descriptor_octave, params.descriptor_min_octave
    grown = [cv2.KeyPoint(k.pt[0] + dc, k.pt[1] + dr, k.size * scale, k.angle, k.response,
                          (k.octave & ~0xFF) | (max(_signed_octave(k.octave) + up, lowest) & 0xFF), k.class_id)
             for k in kps]
    grown, desc = det.compute(wide, grown)
    return grown, desc, (r0, c0)


def views_features(
    grays: np.ndarray | Iterable[np.ndarray], params: SiftParams = SiftParams(), *, threads: int | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """SIFT descriptors of k grey views, (k, H, W) uint8 or an iterable of (H, W) uint8 images, as
    CSR: descriptors (N, 128) float32 and offsets (k + 1,) int64 (view i's features are rows
    offsets[i]:offsets[i + 1]).

    ``threads`` views run at once (default ``parallel.model_threads()``; OpenCV releases the GIL);
    the result does not depend on it. An iterable is drawn in the calling thread while earlier
    views' SIFT runs, so a generator of renders overlaps rendering with SIFT."""
    if isinstance(grays, np.ndarray) and (grays.ndim != 3 or grays.dtype != np.uint8):
        raise CgdbInputError(
            f"views_features: expected (k, H, W) uint8 grey views, got {grays.dtype} of shape {grays.shape}")
    threads = model_threads() if threads is None else threads
    if type(threads) is not int or threads < 1:
        raise CgdbInputError(f"views_features: threads must be a positive int, got {threads!r}")
    local = threading.local()

    def view_descriptors(img: np.ndarray) -> np.ndarray:
        # One detector per thread: OpenCV does not promise that one may run in two threads at once.
        if not hasattr(local, "det"):
            local.det = _detector(params)
        return sift(img, params, _detector_=local.det)[1]

    if threads == 1:
        descs = [view_descriptors(img) for img in grays]
    else:
        with ThreadPoolExecutor(threads) as pool:
            descs = list(pool.map(view_descriptors, grays))
    offsets = np.zeros(len(descs) + 1, dtype=np.int64)
    offsets[1:] = np.cumsum([len(d) for d in descs])
    desc = np.concatenate(descs) if descs else np.zeros((0, DESCRIPTOR_SIZE), np.float32)
    return desc, offsets


def object_features(
    obj: ObjectModel,
    views: ViewParams | None = None,
    params: SiftParams = SiftParams(),
    *,
    directions: np.ndarray | None = None,
    use_cache: bool = True,
) -> tuple[np.ndarray, np.ndarray]:
    """SIFT descriptors of the database views of ``obj`` from ``directions`` (n, 3) (default the 60
    viewpoints) as CSR (descriptors (N, 128) float32, offsets (n + 1,) int64), cached on disk keyed
    by the mesh content, centre of mass, radius, directions and every parameter (read-only arrays
    when they come from the cache)."""
    import mujoco

    from cgdb_mj.views import DepthRenderer, ViewParams, depth_range, depth_to_gray, viewpoints

    views = ViewParams() if views is None else views
    dirs = viewpoints() if directions is None else np.atleast_2d(np.asarray(directions, dtype=float))
    key = cache.content_key(
        np.asarray(obj.mesh.vertices, dtype=float), np.asarray(obj.mesh.faces, dtype=np.int64),
        np.asarray(obj.center_of_mass, dtype=float), float(obj.max_radius), dirs,
        asdict(views), _cache_settings(params), mujoco.__version__, _opencv_version(), _FEATURES_VERSION,
    )
    if use_cache:
        hit = cache.load_arrays("view_features", key)
        if hit is not None:
            return hit["descriptors"], hit["offsets"]
    near, far = depth_range(obj.max_radius, views)
    with DepthRenderer(obj, params=views) as renderer:
        desc, offsets = views_features((depth_to_gray(d, near, far) for d in renderer.iter_views(dirs)), params)
    log.debug("%s: %d SIFT features over %d views", obj.name, len(desc), len(offsets) - 1)
    if use_cache:
        cache.store_arrays("view_features", key, {"descriptors": desc, "offsets": offsets})
    return desc, offsets


def _cache_settings(params: SiftParams) -> dict:
    """The settings that key cached features. The descriptor settings were added one at a time
    after features were first cached: each is left out at OpenCV's value, which reproduces the
    features from before it existed, so that those cache entries stay valid."""
    return {k: v for k, v in asdict(params).items() if OPENCV_DESCRIPTORS.get(k, object()) != v}


def _opencv_version() -> str:
    import cv2

    return cv2.__version__
