"""Depth views of an object (paper §II-B): the 60 truncated-icosahedron viewpoints, linear depth
images from MuJoCo's offscreen renderer, and their 8-bit grey mapping (sensor input is `cgdb_mj.sensor`).

Conventions, used by every function here:

- **Camera frame**: OpenCV's: x right, y down, z forward (the optical axis). A camera pose is
  ``T_<frame>_camera`` (4, 4), the camera frame expressed in ``<frame>`` (the object frame for
  database views, the sensor's world frame for real data). MuJoCo's OpenGL camera (looking along
  -z, y up) is only used inside :class:`DepthRenderer`, which converts.
- **Pixels**: (u, v) = (column, row), row 0 at the top, pixel centres at integer coordinates, so a
  centred principal point is ((W - 1) / 2, (H - 1) / 2). Square pixels.
- **Depth**: float32 metres along the optical axis (z in the camera frame: the paper's linearly
  spaced "w-buffer", not the hyperbolic z-buffer). **Background (no surface) is 0**, as real
  depth sensors report a missing return; every function here treats 0 and non-finite depth as
  invalid.
- **View geometry**: the object's bounding sphere is the sphere about its centre of mass of radius
  ``ObjectModel.max_radius`` (it contains the whole mesh). A database camera looks at the centre of
  mass from distance ``d = margin * r / sin(fovy / 2)``, so the sphere's silhouette fills the field
  of view up to the margin for every model whatever its size; depth is mapped to grey over the
  sphere's depth range ``[d - r, d + r]`` (near = bright), so grey images of models of different
  sizes are comparable (:func:`depth_range`, :func:`depth_to_gray`).
- **Up vector** of a database view (:func:`look_at`): the object's +z projected onto the image
  plane points up in the image; within 8 degrees of the poles (never the case for the 60
  viewpoints, whose largest |z| is 0.979, 11.6 degrees off), +y is used instead, so there is no
  degeneracy.
- **Resolution**: 256 x 256 pixels, fovy 30 degrees by default (the paper does not say; Ohbuchi
  et al., whose depth-image SIFT the paper builds on, used 256 x 256). With the SIFT settings of
  ``cgdb_mj.features`` this gives 46 features per view on the PSB train split (35 with
  OpenCV's edge threshold) and 25.6 on the graspable YCB objects (the paper: 24 on average;
  ``benchmarks/bench_views.py`` measures it). At 128 x 128 the PSB train split has the paper's
  23 features per view, but nearest-neighbour precision drops (k-means codebook, 1500 words;
  Ω = 0 / π/3 / π / 2π / 4π: 0.33 / 0.57 / 0.63 / 0.71 / 0.69 against 0.41 / 0.59 / 0.66 / 0.70 /
  0.70 at 256 x 256).

Rendering backend: MuJoCo's classic OpenGL renderer in an offscreen context, EGL when it works
(Mesa's software EGL on a CPU-only machine, the GPU's where there is one), OSMesa otherwise,
chosen once per process (:func:`gl_backend`). ``MUJOCO_GL=egl`` or ``MUJOCO_GL=osmesa`` forces one.
On Debian/Ubuntu the system packages are ``libegl1 libgl1 libgl1-mesa-dri libegl-mesa0
libosmesa6``. Renders are cheap (a few ms per view on the CPU) and large (15 MB per model for the
60 views), so they are not cached on disk; the SIFT features derived from them are
(``cgdb_mj.features.object_features``).
"""

from __future__ import annotations

import atexit
import ctypes
import ctypes.util
import logging
import math
import os
import sys
import threading
import weakref
from collections.abc import Iterator
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from cgdb_mj.descriptors import unit_directions
from cgdb_mj.errors import CgdbInputError
from cgdb_mj.vectors import cross

if TYPE_CHECKING:  # importing this module must not start MuJoCo or a GL context
    import trimesh

    from cgdb_mj.objects import ObjectModel

__all__ = [
    "DepthRenderer",
    "RendererUnavailable",
    "ViewParams",
    "backproject",
    "camera_intrinsics",
    "depth_range",
    "depth_to_gray",
    "gl_backend",
    "look_at",
    "object_view_poses",
    "points_to_depth",
    "render_views",
    "view_angles",
    "view_distance",
    "view_poses",
    "viewpoints",
]

log = logging.getLogger(__name__)

N_VIEWS = 60
_POLE_COS = math.cos(math.radians(8.0))
_INSTALL_HINT = (
    "install Mesa's EGL or OSMesa (Debian/Ubuntu: apt-get install libegl1 libgl1 libgl1-mesa-dri "
    "libegl-mesa0 libosmesa6; scripts/install.sh does it when run as root), or on a GPU machine "
    "the GPU driver's EGL (e.g. NVIDIA's libnvidia-gl)"
)


class RendererUnavailable(RuntimeError):
    """No offscreen OpenGL backend (EGL or OSMesa) works in this process; the message says what to install."""


@dataclass(frozen=True)
class ViewParams:
    """Geometry of the database views.

    ``width``, ``height`` in pixels; ``fovy`` the vertical field of view (radians); ``margin`` >= 1
    how much larger than the bounding sphere's silhouette the field of view is (1.05: the sphere
    touches 95% of the half-height).
    """

    width: int = 256
    height: int = 256
    fovy: float = math.radians(30.0)
    margin: float = 1.05

    def __post_init__(self) -> None:
        for name in ("width", "height"):
            v = getattr(self, name)
            if not isinstance(v, (int, np.integer)) or not 8 <= v <= 8192:
                raise CgdbInputError(f"ViewParams.{name} must be an integer in [8, 8192] pixels, got {v!r}")
        if not 0 < self.fovy < math.radians(170.0):
            raise CgdbInputError(f"ViewParams.fovy must be in (0, 170 deg) (radians), got {self.fovy!r}")
        if not 1.0 <= self.margin < 10.0:
            raise CgdbInputError(f"ViewParams.margin must be in [1, 10), got {self.margin!r}")

    @property
    def K(self) -> np.ndarray:
        """Intrinsics (3, 3) of a database view."""
        return camera_intrinsics(self.width, self.height, self.fovy)


# ---------------------------------------------------------------------------------------------
# Viewpoints and view geometry


def viewpoints() -> np.ndarray:
    """The 60 viewpoints: unit vectors (60, 3) from the centre to the vertices of a truncated
    icosahedron (12 pentagons, 20 hexagons), object frame.

    The vertices are the cyclic permutations of (0, ±1, ±3φ), (±1, ±(2+φ), ±2φ) and
    (±φ, ±2, ±(2φ+1)), φ the golden ratio, normalised. Order: by z descending (rounded to 1e-9),
    then by azimuth atan2(y, x) ascending, so view 0 is nearest the +z pole.
    """
    phi = (1.0 + math.sqrt(5.0)) / 2.0
    base = np.array([[0.0, 1.0, 3 * phi], [1.0, 2 + phi, 2 * phi], [phi, 2.0, 2 * phi + 1]])
    signs = np.array([[sx, sy, sz] for sx in (1, -1) for sy in (1, -1) for sz in (1, -1)], dtype=float)
    pts = np.concatenate([np.roll(b, k) * signs for b in base for k in range(3)])
    pts = np.unique(np.round(pts, 12), axis=0)  # the zero coordinate makes 4 of 8 sign patterns repeat
    pts /= np.linalg.norm(pts, axis=1, keepdims=True)
    order = np.lexsort((np.arctan2(pts[:, 1], pts[:, 0]).round(9), -pts[:, 2].round(9)))
    out = pts[order]
    assert out.shape == (N_VIEWS, 3)
    return out


def face_directions(mesh: trimesh.Trimesh) -> np.ndarray:
    """(6, 3) unit view directions perpendicular to the faces of the mesh's oriented bounding box
    (+a1, -a1, +a2, -a2, +a3, -a3 for its axes a1..a3), object frame: the paper's codebook views
    and its six test views."""
    axes = np.asarray(mesh.bounding_box_oriented.primitive.transform, dtype=float)[:3, :3].T
    return np.repeat(axes, 2, axis=0) * np.tile([[1.0], [-1.0]], (3, 1))


def view_angles() -> np.ndarray:
    """Angles (60, 60) in radians between the viewpoints of :func:`viewpoints`."""
    v = viewpoints()
    return np.arccos(np.clip(v @ v.T, -1.0, 1.0))


def camera_intrinsics(width: int, height: int, fovy: float) -> np.ndarray:
    """Pinhole intrinsics K (3, 3) of a ``width`` x ``height`` camera with vertical field of view
    ``fovy`` (radians), square pixels and the principal point at the image centre (pixel centres at
    integer coordinates: cx = (W - 1) / 2)."""
    f = 0.5 * height / math.tan(0.5 * fovy)
    return np.array([[f, 0.0, 0.5 * (width - 1)], [0.0, f, 0.5 * (height - 1)], [0.0, 0.0, 1.0]])


def view_distance(radius: float, params: ViewParams = ViewParams()) -> float:
    """Camera distance (m) from the centre of a bounding sphere of ``radius`` (m): margin * r / sin(fovy / 2)."""
    return params.margin * radius / math.sin(0.5 * params.fovy)


def depth_range(radius: float, params: ViewParams = ViewParams()) -> tuple[float, float]:
    """(near, far) depth (m) of the bounding sphere seen at :func:`view_distance`: d - r, d + r.
    The grey mapping of every database view uses this range."""
    d = view_distance(radius, params)
    return d - radius, d + radius


def look_at(eye: np.ndarray, target: np.ndarray, up: np.ndarray | None = None) -> np.ndarray:
    """Camera pose T_frame_camera (4, 4), OpenCV convention, at ``eye`` (3,) looking at ``target``
    (3,), with ``up`` (3,) (default: +z, or +y within 8 degrees of the poles) pointing up in the image."""
    eye = np.asarray(eye, dtype=float)
    forward = np.asarray(target, dtype=float) - eye
    n = np.linalg.norm(forward)
    if not n > 0:
        raise CgdbInputError(f"look_at: eye and target coincide at {eye.tolist()}: move the camera away")
    forward /= n
    if up is None:
        up = np.array([0.0, 1.0, 0.0]) if abs(forward[2]) > _POLE_COS else np.array([0.0, 0.0, 1.0])
    up = np.asarray(up, dtype=float)
    right = cross(forward, up)
    if not np.linalg.norm(right) > 1e-9:
        raise CgdbInputError(f"look_at: up {up.tolist()} is parallel to the view direction: give another up")
    right /= np.linalg.norm(right)
    down = cross(forward, right)
    T = np.eye(4)
    T[:3, 0], T[:3, 1], T[:3, 2], T[:3, 3] = right, down, forward, eye
    return T


def view_poses(
    center: np.ndarray, radius: float, params: ViewParams = ViewParams(), directions: np.ndarray | None = None
) -> np.ndarray:
    """Database camera poses T_object_camera (n, 4, 4): one per direction (default the 60
    :func:`viewpoints`), at :func:`view_distance` from ``center`` (3,) along it, looking at ``center``."""
    dirs = viewpoints() if directions is None else unit_directions(np.atleast_2d(directions))
    c = _check_sphere(center, radius, "view_poses")
    d = view_distance(radius, params)
    return np.stack([look_at(c + d * v, c) for v in dirs])


def _check_sphere(center: np.ndarray, radius: float, what: str) -> np.ndarray:
    """A bounding sphere's centre as (3,) float64, or CgdbInputError unless it is finite and the
    radius (m) finite and positive."""
    c = np.asarray(center, dtype=float)
    if c.shape != (3,) or not np.isfinite(c).all() or not (math.isfinite(radius) and radius > 0):
        raise CgdbInputError(f"{what}: need a finite centre (3,) and a finite radius > 0 (m), got centre "
                             f"{c.tolist()} and radius {radius}")
    return c


def object_view_poses(obj: ObjectModel, params: ViewParams = ViewParams()) -> np.ndarray:
    """The 60 database camera poses T_object_camera (60, 4, 4) of ``obj`` (about its centre of mass)."""
    return view_poses(obj.center_of_mass, obj.max_radius, params)


# ---------------------------------------------------------------------------------------------
# Depth images as data


def depth_to_gray(depth: np.ndarray, near: float, far: float) -> np.ndarray:
    """8-bit grey image(s) (..., H, W) uint8 of depth (..., H, W) metres: ``near`` -> 255, ``far``
    -> 1 linearly (clipped), background (0 or non-finite depth) -> 0."""
    if not far > near:
        raise CgdbInputError(f"depth_to_gray: far ({far}) must exceed near ({near})")
    z = np.asarray(depth, dtype=np.float32)
    valid = np.isfinite(z) & (z > 0)
    g = 1.0 + 254.0 * (far - z) / (far - near)
    return np.where(valid, np.clip(np.rint(g), 1, 255), 0).astype(np.uint8)


def _pixels_to_camera(u: np.ndarray, v: np.ndarray, z: np.ndarray, K: np.ndarray) -> np.ndarray:
    """Camera-frame points (..., 3) m of pixels (column u, row v) at depths z (m), pinhole ``K``."""
    return np.stack([(u - K[0, 2]) * z / K[0, 0], (v - K[1, 2]) * z / K[1, 1], z], axis=-1)


def _camera_to_pixels(points_camera: np.ndarray, K: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The pixel (column u, row v) int64 nearest each camera-frame point (n, 3) (z > 0), pinhole ``K``."""
    p = points_camera
    return (np.rint(K[0, 0] * p[:, 0] / p[:, 2] + K[0, 2]).astype(np.int64),
            np.rint(K[1, 1] * p[:, 1] / p[:, 2] + K[1, 2]).astype(np.int64))


def backproject(depth: np.ndarray, K: np.ndarray, T_frame_camera: np.ndarray | None = None) -> np.ndarray:
    """Points (n, 3) metres of the valid pixels of ``depth`` (H, W) (row-major pixel order), in the
    frame of ``T_frame_camera`` (4, 4) (the camera frame when None), through intrinsics ``K`` (3, 3)."""
    z = np.asarray(depth, dtype=np.float64)
    if z.ndim != 2:
        raise CgdbInputError(f"backproject: depth must be (H, W), got shape {z.shape}")
    v, u = np.nonzero(np.isfinite(z) & (z > 0))
    pts = _pixels_to_camera(u, v, z[v, u], K)
    if T_frame_camera is None:
        return pts
    T = np.asarray(T_frame_camera, dtype=float)
    return pts @ T[:3, :3].T + T[:3, 3]


def points_to_depth(
    points_camera: np.ndarray, K: np.ndarray, width: int, height: int, *, footprint: int | np.ndarray = 1
) -> np.ndarray:
    """Depth image (height, width) float32 of points (n, 3) in the camera frame: each point covers a
    ``footprint`` x ``footprint`` pixel square around its projection (an int, or (n,) ints per
    point, to close the holes left by a sparser source), the nearest point wins; uncovered pixels
    are 0."""
    p = np.asarray(points_camera, dtype=np.float64)
    fp = np.broadcast_to(np.asarray(footprint, dtype=np.int64), (len(p),))
    keep = p[:, 2] > 0
    p, fp = p[keep], fp[keep]
    out = np.zeros((height, width), dtype=np.float32)
    if len(p) == 0:
        return out
    u, v = _camera_to_pixels(p, K)
    pix, zs = [], []
    for k in np.unique(fp):  # a handful of footprint sizes, each splatted in one vectorised pass
        sel = fp == k
        lo = -((k - 1) // 2)
        du, dv = np.meshgrid(np.arange(lo, lo + k), np.arange(lo, lo + k))
        uu = (u[sel, None] + du.ravel()).ravel().astype(np.int64)
        vv = (v[sel, None] + dv.ravel()).ravel().astype(np.int64)
        zz = np.repeat(p[sel, 2], k * k)
        inside = (uu >= 0) & (uu < width) & (vv >= 0) & (vv < height)
        pix.append(vv[inside] * width + uu[inside])
        zs.append(zz[inside])
    pix, zz = np.concatenate(pix), np.concatenate(zs)
    # z-buffer: sort by (pixel, depth) and keep the first, nearest, entry of each pixel.
    order = np.lexsort((zz, pix))
    pix, zz = pix[order], zz[order]
    first = np.ones(len(pix), dtype=bool)
    first[1:] = pix[1:] != pix[:-1]
    out.ravel()[pix[first]] = zz[first]
    return out


# ---------------------------------------------------------------------------------------------
# The GL backend


_BACKEND: str | None = None
# The backend is chosen, and GL contexts are made, one thread at a time: two threads probing at
# once (a Dask worker's) saw EGL fail for one of them, which then chose OSMesa in an EGL process.
_GL_LOCK = threading.RLock()
# Renderers still open at exit are closed before the interpreter tears PyOpenGL down.
_OPEN_RENDERERS: weakref.WeakSet = weakref.WeakSet()


@atexit.register
def _close_open_renderers() -> None:
    for r in list(_OPEN_RENDERERS):
        r.close()


def gl_backend() -> str:
    """The offscreen OpenGL backend of this process, ``"egl"`` or ``"osmesa"``, chosen on first use.

    ``MUJOCO_GL=egl|osmesa`` (or ``PYOPENGL_PLATFORM``) forces one; otherwise EGL is used when a
    probe of its device platform succeeds, else OSMesa. PyOpenGL binds one platform per process, so
    the choice cannot change afterwards. Raises :class:`RendererUnavailable` when neither works.
    """
    global _BACKEND
    with _GL_LOCK:
        if _BACKEND is None:
            _BACKEND = _choose_backend()
            log.info("offscreen rendering through %s", _BACKEND)
    return _BACKEND


def _choose_backend() -> str:
    bound = _pyopengl_platform()
    forced = os.environ.get("MUJOCO_GL", "").strip().lower()
    if bound is not None:
        candidates = [bound]
    elif forced in ("egl", "osmesa"):
        candidates = [forced]
    elif os.environ.get("PYOPENGL_PLATFORM", "").strip().lower() in ("egl", "osmesa"):
        candidates = [os.environ["PYOPENGL_PLATFORM"].strip().lower()]
    else:
        candidates = ["egl", "osmesa"]
    if candidates == ["other"]:
        raise RendererUnavailable(
            "PyOpenGL is already bound to another platform "
            f"({type(sys.modules['OpenGL.platform'].PLATFORM).__name__}) in this process, and it binds one per "
            "process: set MUJOCO_GL=egl (or osmesa) before anything imports mujoco, dm_control or OpenGL"
        )
    reasons = []
    for name in candidates:
        reason = _probe_egl() if name == "egl" else _probe_osmesa()
        if reason is None:
            return name
        reasons.append(f"{name}: {reason}")
        log.info("offscreen backend %s unavailable: %s", name, reason)
    raise RendererUnavailable(f"no offscreen OpenGL backend works ({'; '.join(reasons)}): {_INSTALL_HINT}")


def _pyopengl_platform() -> str | None:
    """The platform PyOpenGL is already bound to in this process ("egl", "osmesa", "other"), or None."""
    mod = sys.modules.get("OpenGL.platform")
    if mod is None or getattr(mod, "PLATFORM", None) is None:
        return None
    name = type(mod.PLATFORM).__name__.lower()
    return "egl" if "egl" in name else "osmesa" if "osmesa" in name else "other"


def _probe_osmesa() -> str | None:
    if ctypes.util.find_library("OSMesa") is None:
        return "libOSMesa is not installed"
    return None


def _probe_egl() -> str | None:
    """None when an EGL device display, an OpenGL context and a surfaceless make-current all work
    (mujoco.egl's steps, with plain ctypes so that PyOpenGL stays unbound if they do not)."""
    try:
        lib = ctypes.CDLL(ctypes.util.find_library("EGL") or "libEGL.so.1")
    except OSError as exc:
        return f"libEGL is not installed ({exc})"
    vp, i32 = ctypes.c_void_p, ctypes.c_int32
    gpa = lib.eglGetProcAddress
    gpa.restype, gpa.argtypes = vp, [ctypes.c_char_p]
    q_addr, d_addr = gpa(b"eglQueryDevicesEXT"), gpa(b"eglGetPlatformDisplayEXT")
    if not q_addr or not d_addr:
        return "the EGL library lacks the device-platform extensions"
    query = ctypes.CFUNCTYPE(ctypes.c_uint, i32, ctypes.POINTER(vp), ctypes.POINTER(i32))(q_addr)
    get_display = ctypes.CFUNCTYPE(vp, ctypes.c_uint, vp, ctypes.POINTER(i32))(d_addr)
    for fn, res, args in (
        ("eglInitialize", ctypes.c_uint, [vp, ctypes.POINTER(i32), ctypes.POINTER(i32)]),
        ("eglChooseConfig", ctypes.c_uint, [vp, ctypes.POINTER(i32), ctypes.POINTER(vp), i32, ctypes.POINTER(i32)]),
        ("eglBindAPI", ctypes.c_uint, [ctypes.c_uint]),
        ("eglCreateContext", vp, [vp, vp, vp, ctypes.POINTER(i32)]),
        ("eglMakeCurrent", ctypes.c_uint, [vp, vp, vp, vp]),
        ("eglDestroyContext", ctypes.c_uint, [vp, vp]),
        ("eglTerminate", ctypes.c_uint, [vp]),
    ):
        getattr(lib, fn).restype, getattr(lib, fn).argtypes = res, args
    devices, n = (vp * 16)(), i32(0)
    if not query(16, devices, ctypes.byref(n)) or n.value == 0:
        return "EGL lists no devices"
    # RGBA8, depth 24, stencil 8, pbuffer-capable, desktop OpenGL (mujoco.egl's attributes).
    attrs = (i32 * 19)(0x3024, 8, 0x3023, 8, 0x3022, 8, 0x3021, 8, 0x3025, 24, 0x3026, 8,
                       0x3033, 0x0001, 0x3040, 0x0008, 0x3038, 0, 0)
    for k in range(n.value):
        display = get_display(0x313F, devices[k], None)
        if not display or not lib.eglInitialize(display, None, None):
            continue
        config, n_cfg = vp(), i32(0)
        ok = lib.eglChooseConfig(display, attrs, ctypes.byref(config), 1, ctypes.byref(n_cfg)) and n_cfg.value > 0
        ok = ok and lib.eglBindAPI(0x30A2)
        ctx = lib.eglCreateContext(display, config, None, None) if ok else None
        current = bool(ctx) and bool(lib.eglMakeCurrent(display, None, None, ctx))
        if ctx:
            lib.eglMakeCurrent(display, None, None, None)
            lib.eglDestroyContext(display, ctx)
        lib.eglTerminate(display)
        if current:
            return None
    return f"none of the {n.value} EGL devices gives an OpenGL context"


def _gl_context_class(backend: str):
    """mujoco's GLContext class for ``backend``, without its own __del__ (the renderer frees it in
    order: MuJoCo's context first, with the GL context current, then the GL context)."""
    if backend == "egl":
        from mujoco.egl import GLContext
    else:
        from mujoco.osmesa import GLContext
    return type(f"_Owned{GLContext.__name__}", (GLContext,), {"__del__": lambda self: None})


# ---------------------------------------------------------------------------------------------
# Rendering


class DepthRenderer:
    """Renders linear depth images of one object (its full repaired mesh, no hand) with MuJoCo.

    One renderer per object: MuJoCo uploads the mesh into the GL context when it is created. Close
    it (``close()`` or ``with``); it owns a GL context. Back faces are drawn, so open meshes have no
    holes where their inside shows.
    """

    def __init__(self, obj: ObjectModel, *, params: ViewParams = ViewParams()) -> None:
        self._gl = None
        self._con = None
        import mujoco

        self.params = params
        self.K = params.K
        self.center = np.asarray(obj.center_of_mass, dtype=float)
        self.radius = float(obj.max_radius)
        self.name = obj.name
        self._vertices = np.asarray(obj.mesh.vertices, dtype=float)
        self.backend = gl_backend()
        self._model = _object_scene(obj, params.width, params.height)
        data = mujoco.MjData(self._model)
        mujoco.mj_forward(self._model, data)
        try:
            with _GL_LOCK:
                self._gl = _gl_context_class(self.backend)(params.width, params.height)
                _OPEN_RENDERERS.add(self)
            self._gl.make_current()
        except (ImportError, RuntimeError, OSError) as exc:
            msg = f"cannot create a {self.backend} OpenGL context ({exc}): {_INSTALL_HINT}"
            raise RendererUnavailable(msg) from exc
        try:
            self._con = mujoco.MjrContext(self._model, mujoco.mjtFontScale.mjFONTSCALE_50)
            mujoco.mjr_setBuffer(mujoco.mjtFramebuffer.mjFB_OFFSCREEN, self._con)
            # MuJoCo's own reading of the depth buffer (reversed: 1 at near, 0 at far), as mujoco.Renderer's.
            self._con.readDepthMap = mujoco.mjtDepthMap.mjDEPTH_ZEROFAR
            self._scene = mujoco.MjvScene(self._model, maxgeom=8)
            for flag in ("SHADOW", "REFLECTION", "SKYBOX", "HAZE", "FOG", "CULL_FACE", "POST_PROCESSING"):
                self._scene.flags[getattr(mujoco.mjtRndFlag, f"mjRND_{flag}")] = False
            # Segmentation mode: flat colours, no lighting or textures, which depth does not need.
            self._scene.flags[mujoco.mjtRndFlag.mjRND_SEGMENT] = True
            mujoco.mjv_updateScene(
                self._model, data, mujoco.MjvOption(), None, mujoco.MjvCamera(), mujoco.mjtCatBit.mjCAT_ALL, self._scene
            )
            self._rect = mujoco.MjrRect(0, 0, params.width, params.height)
            self._buf = np.empty((params.height, params.width), dtype=np.float32)
            from OpenGL import GL

            self.gl_renderer = GL.glGetString(GL.GL_RENDERER).decode(errors="replace")
        except BaseException:
            self.close()  # the GL context now, not whenever the garbage collector gets to it
            raise

    def render(self, T_object_camera: np.ndarray, *, out: np.ndarray | None = None) -> np.ndarray:
        """Depth image (H, W) float32 metres (background 0) from camera pose ``T_object_camera``
        (4, 4), OpenCV convention, intrinsics ``self.K``; a unit direction (3,) instead renders the
        database view from that direction (:func:`view_poses`)."""
        import mujoco

        if self._con is None:
            raise RuntimeError(f"DepthRenderer({self.name!r}) is closed: create a new one")
        T = np.asarray(T_object_camera, dtype=float)
        if T.shape == (3,):
            T = view_poses(self.center, self.radius, self.params, T[None])[0]
        if T.shape != (4, 4) or not np.allclose(T[:3, :3].T @ T[:3, :3], np.eye(3), atol=1e-6):
            raise CgdbInputError("render: T_object_camera must be a (4, 4) rigid transform with a rotation")
        out = np.empty((self.params.height, self.params.width), dtype=np.float32) if out is None else out
        z = (self._vertices - T[:3, 3]) @ T[:3, 2]
        if z.max() <= 0:
            out[:] = 0.0
            return out
        # Tight clipping planes around the mesh keep the depth buffer's resolution on the object.
        span = z.max() - max(z.min(), 0.0)
        far = z.max() + 1e-3 * span + 1e-9
        near = max(z.min() - 1e-3 * span, 1e-4 * far)
        top = near * math.tan(0.5 * self.params.fovy)
        for cam in self._scene.camera:
            cam.pos[:] = T[:3, 3]
            cam.forward[:] = T[:3, 2]
            cam.up[:] = -T[:3, 1]
            cam.frustum_center, cam.frustum_bottom, cam.frustum_top = 0.0, -top, top
            cam.frustum_near, cam.frustum_far = near, far
            cam.orthographic = 0
        self._gl.make_current()
        mujoco.mjr_render(self._rect, self._scene, self._con)
        mujoco.mjr_readPixels(None, self._buf, self._rect, self._con)
        b = self._buf[::-1].astype(np.float64)  # OpenGL rows start at the bottom
        # Invert the reversed-z projection (the same algebra as mujoco.Renderer's depth mode).
        c = 0.5 * (far + near) / (far - near) - 0.5
        d = far * near / (far - near)
        with np.errstate(divide="ignore"):
            out[:] = np.where(b > 0, d / (b + c), 0.0)
        return out

    def iter_views(self, directions: np.ndarray | None = None) -> Iterator[np.ndarray]:
        """The database views of :meth:`render_views`, one (H, W) float32 m image at a time, each
        rendered when it is asked for (so that its consumer can work on it while the next renders)."""
        for T in view_poses(self.center, self.radius, self.params, directions):
            yield self.render(T)

    def render_views(self, directions: np.ndarray | None = None) -> np.ndarray:
        """Database views (n, H, W) float32 m from ``directions`` (n, 3) (default the 60
        :func:`viewpoints`, in their order: poses :func:`object_view_poses`), at the database
        distance of the renderer's ``ViewParams``."""
        return np.stack(list(self.iter_views(directions)))

    def close(self) -> None:
        """Free the GL resources (idempotent; safe on a renderer whose __init__ raised)."""
        con, gl = getattr(self, "_con", None), getattr(self, "_gl", None)
        if con is not None:
            if gl is not None:
                with gl.as_current():
                    con.free()
            else:
                con.free()
        self._con = None
        if gl is not None:
            gl.free()
        self._gl = None

    def __enter__(self) -> DepthRenderer:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def __del__(self) -> None:
        # At interpreter shutdown PyOpenGL's handlers may already be gone; nothing is left to free then.
        try:
            self.close()
        except Exception:  # noqa: BLE001
            pass


def _object_scene(obj: ObjectModel, width: int, height: int):
    """A compiled MjModel with ``obj``'s mesh as one visual-only geom, object frame = world frame."""
    import mujoco

    spec = mujoco.MjSpec()
    spec.visual.global_.offwidth = width
    spec.visual.global_.offheight = height
    spec.visual.quality.offsamples = 0  # multisampling would blend depth across silhouettes
    mesh = spec.add_mesh(
        name="object",
        uservert=np.asarray(obj.mesh.vertices, dtype=float).ravel().tolist(),
        userface=np.asarray(obj.mesh.faces, dtype=np.int64).ravel().tolist(),
    )
    # Open meshes have no volume: shell inertia keeps the compiler from rejecting them.
    mesh.inertia = mujoco.mjtMeshInertia.mjMESH_INERTIA_SHELL
    spec.worldbody.add_geom(
        name="object", type=mujoco.mjtGeom.mjGEOM_MESH, meshname="object", contype=0, conaffinity=0
    )
    try:
        return spec.compile()
    except ValueError as exc:
        raise CgdbInputError(f"{obj.name}: MuJoCo cannot compile the mesh for rendering ({exc})") from exc


def render_views(
    obj: ObjectModel, params: ViewParams = ViewParams(), directions: np.ndarray | None = None
) -> np.ndarray:
    """Database depth views (n, H, W) float32 m of ``obj`` from ``directions`` (n, 3) (default the
    60 :func:`viewpoints`), a renderer opened and closed."""
    with DepthRenderer(obj, params=params) as r:
        return r.render_views(directions)
