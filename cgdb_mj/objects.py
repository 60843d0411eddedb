"""Objects MuJoCo can collide accurately: a repaired mesh, its coacd convex parts and mass properties.

All quantities are in the object's own frame, in metres and kilograms. Mass properties come from
the convex parts (closed by construction), never from the volume of the possibly open input mesh:
most PSB models and a quarter of the YCB meshes are open. The decomposition is the expensive step
(seconds to tens of seconds); it is cached on disk keyed by the mesh content and the coacd
parameters (``cgdb_mj.cache``), and a scaled copy of an object scales its parts instead of
decomposing again.
"""

from __future__ import annotations

import logging
import time
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path

import numpy as np
import trimesh
from scipy.spatial import QhullError

from cgdb_mj import cache
from cgdb_mj.coacd_run import coacd_hulls
from cgdb_mj.errors import CgdbInputError

log = logging.getLogger(__name__)

# Solid plastic/wood-like density (kg/m^3): GraspIt!'s database objects are wood (~700) and many
# household objects are plastic (~1000-1200); the mass only matters for dynamic analysis.
DEFAULT_DENSITY = 1000.0


@dataclass(frozen=True)
class CoacdParams:
    """coacd settings. ``threshold`` is coacd's concavity bound relative to the mesh's bounding box
    diagonal (coacd's default is 0.05). 0.1 with a coarse manifold remesh (resolution 20), a short
    tree search and at most 24 parts keeps handles, rims and limbs as parts of their own while a
    PSB model takes about a second (seconds for the most intricate ones) and the YCB mug ~7 s;
    finer settings cost 2-3 times more for a grasp-level difference."""

    threshold: float = 0.1
    preprocess_mode: str = "auto"
    preprocess_resolution: int = 20
    resolution: int = 1000
    mcts_nodes: int = 8
    mcts_iterations: int = 30
    mcts_max_depth: int = 2
    max_convex_hull: int = 24
    seed: int = 0


# coacd on a 200-triangle soup ran for over 120 s; a few thousand faces take 5-60 s.
COACD_TIME_LIMIT = 600.0


@dataclass(frozen=True, eq=False)
class ObjectModel:
    """A simulable object: the (repaired) mesh, convex parts, and mass properties, object frame.

    ``parts`` is a tuple of (vertices (n, 3) float64 m, faces (m, 3) int32) convex hulls;
    ``max_radius`` is the largest distance (m) from the centre of mass to a mesh vertex (the ε
    torque scale); ``inertia`` (3, 3) kg m^2 is about the centre of mass, in the object frame.
    """

    name: str
    mesh: trimesh.Trimesh = field(repr=False)
    parts: tuple[tuple[np.ndarray, np.ndarray], ...] = field(repr=False)
    mass: float
    center_of_mass: np.ndarray = field(repr=False)
    inertia: np.ndarray = field(repr=False)
    max_radius: float
    density: float = DEFAULT_DENSITY
    scale: float = 1.0
    mesh_hash: str = ""
    repairs: tuple[str, ...] = ()

    @classmethod
    def from_mesh(
        cls,
        mesh: trimesh.Trimesh,
        name: str,
        *,
        density: float = DEFAULT_DENSITY,
        coacd_params: CoacdParams = CoacdParams(),
        use_cache: bool = True,
        timings: dict[str, float] | None = None,
        coacd_time_limit: float | None = COACD_TIME_LIMIT,
    ) -> ObjectModel:
        """Repair ``mesh`` (metres), decompose it with coacd (cached), and compute mass properties.
        Warns where the convex parts (whose volume gives the mass) hold more than
        ``OVERFILL`` × the volume of a closed mesh: fins, thin walls or cavities coacd filled.

        ``timings``, when given, receives the seconds spent in ``repair``, ``coacd`` (cache
        look-up included) and ``mass``. ``coacd_time_limit`` (s): coacd runs in a subprocess
        stopped past it, a CgdbInputError (coacd can run for minutes on a triangle soup); None
        runs it in this process without a limit (the build does, under its per-model limit).
        """
        t0 = time.perf_counter()
        check_density(density, name)  # before coacd's minutes, not after
        repaired, repairs = repair_mesh(mesh, name)
        check_size(repaired, name)
        t1 = time.perf_counter()
        key = cache.content_key(repaired.vertices, repaired.faces, coacd_params, _coacd_version())
        parts = load_parts(key) if use_cache else None
        if parts is None:
            parts = decompose(repaired, name, coacd_params, time_limit=coacd_time_limit)
            if use_cache:
                store_parts(key, parts)
        t2 = time.perf_counter()
        obj = cls.from_parts(repaired, parts, name, density=density, mesh_hash=key, repairs=repairs)
        _warn_if_parts_overfill(obj)
        if timings is not None:
            timings.update(repair=t1 - t0, coacd=t2 - t1, mass=time.perf_counter() - t2)
        return obj

    @classmethod
    def from_file(cls, path: str | Path, name: str | None = None, **kwargs) -> ObjectModel:
        """``from_mesh`` on a mesh file (any format trimesh reads, in metres)."""
        from cgdb_mj.collections import load_mesh_file

        return cls.from_mesh(load_mesh_file(path), name or Path(path).stem, **kwargs)

    @classmethod
    def from_parts(
        cls,
        mesh: trimesh.Trimesh,
        parts: tuple[tuple[np.ndarray, np.ndarray], ...],
        name: str,
        *,
        density: float = DEFAULT_DENSITY,
        scale: float = 1.0,
        mesh_hash: str = "",
        repairs: tuple[str, ...] = (),
    ) -> ObjectModel:
        """An object from a mesh and given convex parts (e.g. read back from the database store)."""
        mass, com, inertia = mass_properties(parts, density, name)
        return cls(
            name=name,
            mesh=mesh,
            parts=parts,
            mass=mass,
            center_of_mass=com,
            inertia=inertia,
            max_radius=float(np.linalg.norm(mesh.vertices - com, axis=1).max()),
            density=density,
            scale=scale,
            mesh_hash=mesh_hash,
            repairs=repairs,
        )

    def scaled(self, factor: float) -> ObjectModel:
        """The same object uniformly scaled about its frame origin by ``factor`` (parts scaled, not re-decomposed)."""
        if not np.isfinite(factor) or factor <= 0:
            raise CgdbInputError(f"scale factor must be a positive finite number, got {factor!r}")
        mesh = self.mesh.copy()
        mesh.apply_scale(factor)
        parts = tuple((v * factor, f) for v, f in self.parts)
        obj = ObjectModel.from_parts(
            mesh, parts, self.name, density=self.density, scale=self.scale * factor,
            mesh_hash=self.mesh_hash, repairs=self.repairs,
        )
        return obj

    @property
    def n_parts(self) -> int:
        return len(self.parts)

    @property
    def extents(self) -> np.ndarray:
        """Axis-aligned bounding box size (3,) in metres."""
        return self.mesh.extents

    def with_density(self, density: float) -> ObjectModel:
        """The same geometry with another density (kg/m^3)."""
        mass, com, inertia = mass_properties(self.parts, density, self.name)
        return replace(self, density=density, mass=mass, inertia=inertia, center_of_mass=com)


# Measured on the default database's closed meshes: the parts hold 1.00-1.09x the mesh's volume,
# but for the hammer (1.7x), the cups (2.0-2.3x), a toy airplane and two duplo bricks (1.3-1.4x).
OVERFILL = 1.1


def _warn_if_parts_overfill(obj: ObjectModel) -> None:
    """A warning naming how much more volume (so mass) ``obj``'s convex parts hold than its
    closed mesh; nothing for a mesh that is not closed (no volume to compare with)."""
    import warnings

    if not obj.mesh.is_watertight or obj.mesh.volume <= 0:
        return
    ratio = obj.mass / obj.density / obj.mesh.volume
    if ratio > OVERFILL:
        warnings.warn(f"{obj.name}: its coacd parts hold {ratio:.2f}x the mesh's volume (fins, thin walls or "
                      f"cavities filled), so its mass from the parts, {obj.mass:.3g} kg, is that much too high; "
                      "give the real mass where it matters (masses.with_mass)", stacklevel=3)


def repair_mesh(mesh: trimesh.Trimesh, name: str = "mesh") -> tuple[trimesh.Trimesh, tuple[str, ...]]:
    """A cleaned copy of ``mesh`` and the repairs made: merged vertices, dropped degenerate and
    duplicate faces, consistent winding, outward normals where the mesh is closed.

    Raises CgdbInputError for an empty, non-finite or flat (zero-extent) mesh.
    """
    if not isinstance(mesh, trimesh.Trimesh):
        raise CgdbInputError(f"{name}: expected a trimesh.Trimesh, got {type(mesh).__name__}")
    v = np.asarray(mesh.vertices, dtype=float)
    f = np.asarray(mesh.faces)
    if len(v) == 0 or len(f) == 0:
        raise CgdbInputError(f"{name}: the mesh is empty ({len(v)} vertices, {len(f)} faces)")
    if not np.all(np.isfinite(v)):
        raise CgdbInputError(f"{name}: the mesh has non-finite vertex coordinates (NaN or inf)")
    if f.min() < 0 or f.max() >= len(v):
        raise CgdbInputError(f"{name}: the mesh has face indices outside its {len(v)} vertices")
    m = trimesh.Trimesh(vertices=v, faces=f, process=False, validate=False)
    repairs = []
    n_v, n_f = len(m.vertices), len(m.faces)
    m.merge_vertices()
    if len(m.vertices) < n_v:
        repairs.append(f"merged {n_v - len(m.vertices)} duplicate vertices")
    keep = m.nondegenerate_faces() & m.unique_faces()
    if not keep.all():
        m.update_faces(keep)
        m.remove_unreferenced_vertices()
        repairs.append(f"dropped {n_f - len(m.faces)} degenerate or duplicate faces")
    if len(m.faces) == 0:
        raise CgdbInputError(f"{name}: no faces are left after dropping degenerate ones")
    ext = m.extents
    if np.min(ext) <= 1e-9 * max(np.max(ext), 1e-12):
        raise CgdbInputError(
            f"{name}: the mesh is flat (extents {np.round(ext, 6).tolist()} m) and has zero volume"
        )
    if not m.is_winding_consistent:
        trimesh.repair.fix_winding(m)
        repairs.append("made the winding consistent")
    if not m.is_watertight:
        # coacd's manifold remesh closes holes smaller than its voxels but turns a big hole into a
        # thin shell, whose parts would have almost no mass: close what trimesh can first.
        n_f = len(m.faces)
        trimesh.repair.fill_holes(m)
        if len(m.faces) > n_f:
            repairs.append(f"filled holes with {len(m.faces) - n_f} faces")
            if not m.is_winding_consistent:
                trimesh.repair.fix_winding(m)
    if m.is_watertight and m.volume < 0:
        m.invert()
        repairs.append("flipped inward-facing normals")
    return m, tuple(repairs)


def decompose(mesh: trimesh.Trimesh, name: str, params: CoacdParams = CoacdParams(),
              time_limit: float | None = None) -> tuple[tuple[np.ndarray, np.ndarray], ...]:
    """Convex parts of ``mesh`` from coacd: a tuple of (vertices (n, 3) m, faces (m, 3) int32) hulls.
    ``time_limit`` (s): coacd runs in a subprocess, stopped past it with a CgdbInputError
    (coacd's native code cannot be interrupted from Python); None: in this process, no limit."""
    vertices, faces = np.asarray(mesh.vertices, dtype=float), np.asarray(mesh.faces, dtype=np.int64)
    if time_limit is None:
        result = coacd_hulls(vertices, faces, **asdict(params))
    else:
        if not (isinstance(time_limit, (int, float)) and time_limit > 0):
            raise CgdbInputError(f"{name}: coacd_time_limit={time_limit!r}: give seconds > 0, or None for no limit")
        result = _coacd_in_subprocess(vertices, faces, params, float(time_limit), name)
    parts = []
    for v, f in result:
        # coacd's hulls can carry stray interior points; re-hulling makes every part strictly convex
        # and closed, which both MuJoCo and the mass computation rely on.
        try:
            hull = trimesh.convex.convex_hull(np.asarray(v, dtype=float))
        except QhullError as exc:  # qhull rejects flat or tiny point sets
            log.debug("%s: dropped a degenerate coacd part (%s)", name, exc)
            continue
        if hull.volume > 0:
            parts.append((np.asarray(hull.vertices, dtype=float), np.asarray(hull.faces, dtype=np.int32)))
    if not parts:
        raise CgdbInputError(f"{name}: coacd produced no convex part with volume; the mesh cannot be simulated")
    log.info("%s: coacd made %d convex parts", name, len(parts))
    return tuple(parts)


def _coacd_in_subprocess(v: np.ndarray, f: np.ndarray, params: CoacdParams, limit: float, name: str):
    """`coacd_run.coacd_hulls` in a fresh Python process (``python -c``: nothing of the caller's main
    module is imported again), stopped past ``limit`` seconds: the mesh and the hulls travel as
    ``.npz`` files in a temporary folder. A CgdbInputError naming ``name`` when it runs out of
    time or its process fails."""
    import json
    import subprocess
    import sys
    import tempfile

    with tempfile.TemporaryDirectory(prefix="cgdb_mj-coacd-") as tmp:
        given, got = Path(tmp) / "mesh.npz", Path(tmp) / "parts.npz"
        np.savez(given, v=v, f=f)
        code = "import sys; from cgdb_mj.coacd_run import decompose_files; decompose_files(*sys.argv[1:])"
        try:
            run = subprocess.run([sys.executable, "-c", code, str(given), str(got), json.dumps(asdict(params))],
                                 timeout=limit, capture_output=True, text=True)
        except subprocess.TimeoutExpired:
            raise CgdbInputError(f"{name}: coacd ran past its time limit of {limit:g} s (a triangle soup, or a mesh "
                                 "with no inside?): repair the mesh, or raise coacd_time_limit") from None
        if run.returncode != 0 or not got.is_file():
            last = (run.stderr.strip().splitlines() or ["no message"])[-1]
            raise CgdbInputError(f"{name}: coacd's process failed (exit {run.returncode}): {last}")
        with np.load(got) as z:
            return [(z[f"v{i}"], z[f"f{i}"]) for i in range(int(z["n"]))]


def check_density(density, name: str = "object") -> float:
    """``density`` (kg/m³) as a float, or CgdbInputError: a positive finite number."""
    if isinstance(density, bool) or not isinstance(density, (int, float, np.number)) or not np.isfinite(density) \
            or density <= 0:
        raise CgdbInputError(f"{name}: density must be a positive finite number of kg/m^3, got {density!r}")
    return float(density)


def mass_properties(
    parts: tuple[tuple[np.ndarray, np.ndarray], ...], density: float, name: str = "object"
) -> tuple[float, np.ndarray, np.ndarray]:
    """Mass (kg), centre of mass (3,) m and inertia (3, 3) kg m^2 about it, of the union of convex
    parts as uniform solids (overlaps between parts are counted twice; coacd parts barely overlap)."""
    check_density(density, name)
    masses, coms, inertias = [], [], []
    for v, f in parts:
        props = trimesh.triangles.mass_properties(v[f], density=density, skip_inertia=False)
        masses.append(props["mass"])
        coms.append(props["center_mass"])
        inertias.append(props["inertia"])
    m = np.array(masses)
    total = float(m.sum())
    if not total > 0:
        raise CgdbInputError(f"{name}: the convex parts have zero volume; the object has no mass")
    c = np.array(coms)
    com = (m[:, None] * c).sum(axis=0) / total
    # Parallel-axis theorem moves each part's inertia from its own centre to the common one.
    d = c - com
    shift = m[:, None, None] * ((d**2).sum(axis=1)[:, None, None] * np.eye(3) - d[:, :, None] * d[:, None, :])
    inertia = np.sum(inertias, axis=0) + shift.sum(axis=0)
    return total, com, inertia


def load_parts(key: str) -> tuple[tuple[np.ndarray, np.ndarray], ...] | None:
    """Convex parts cached under ``key``, or None."""
    z = cache.load_arrays("coacd", key)
    if z is None or not {"vertices", "faces", "vertex_offsets", "face_offsets"} <= z.keys():
        return None
    return tuple(zip(np.split(z["vertices"], z["vertex_offsets"][1:-1]), np.split(z["faces"], z["face_offsets"][1:-1])))


def store_parts(key: str, parts: tuple[tuple[np.ndarray, np.ndarray], ...]) -> None:
    """Cache convex parts under ``key`` in CSR layout (values + offsets)."""
    vo = np.cumsum([0] + [len(v) for v, _ in parts])
    fo = np.cumsum([0] + [len(f) for _, f in parts])
    cache.store_arrays(
        "coacd", key,
        {
            "vertices": np.concatenate([v for v, _ in parts]),
            "faces": np.concatenate([f for _, f in parts]).astype(np.int32),
            "vertex_offsets": vo,
            "face_offsets": fo,
        },
    )


def _coacd_version() -> str:
    from importlib.metadata import version

    return version("coacd")


MIN_EXTENT, MAX_EXTENT = 1e-3, 10.0
"""Objects `ObjectModel.from_mesh` takes, by their largest bounding-box side (m): 1 mm to 10 m.
Outside it a mesh is almost surely in other units (a 10^6 m box would weigh 6e20 kg)."""


def check_size(mesh: trimesh.Trimesh, name: str) -> None:
    """CgdbInputError naming the mesh's size unless its largest side is within [MIN_EXTENT, MAX_EXTENT] m."""
    extent = float(np.max(mesh.extents)) if len(mesh.vertices) else 0.0
    if not MIN_EXTENT <= extent <= MAX_EXTENT:
        raise CgdbInputError(
            f"{name}: the mesh is {extent:.3g} m across, outside the {MIN_EXTENT:g} to {MAX_EXTENT:g} m an object "
            "may span: give its vertices in metres (scale a mesh in other units first), or load it from a "
            "unit-less collection, which brings it to graspable size")
