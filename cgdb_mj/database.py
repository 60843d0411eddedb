"""The database store: a zarr (v3) directory holding every model, its scales and what later steps add.

Layout (``FORMAT``); ragged data is CSR (values + offsets), never one array per model:

```
attrs            format, collection, config (the resolved BuildConfig), steps {name: summary}
models/          name, source, labels (";"-joined, most specific first), metric, unit_scale
                 (source units -> metres at scale 1.0), mesh_hash, repairs ("; "-joined)   (N,)
mesh/            vertices (V, 3) float32 m at scale 1.0, faces (F, 3) int32 (indices local to
                 the model), vertex_offsets, face_offsets (N + 1,)
parts/           vertices (PV, 3) float64 m at scale 1.0, faces (PF, 3) int32 (local to the part),
                 vertex_offsets, face_offsets (P + 1,), model_offsets (N + 1,) into the parts
scales/          factors (S,), approx_radius, max_radius, mass (N, S), center_of_mass (N, S, 3),
                 inertia (N, S, 3, 3) kg m^2 about the centre of mass, object frame
rejected/        name, source, reason (R,): models that could not be made simulable
views/           directions (60, 3); features (n, 128) uint8 SIFT of the 60 views, CSR by view
                 (feature_offsets (N * 60 + 1,)); face_features of the 6 bounding-box-face views
codebook/        words (k, 128) float32; attrs method, descriptor ("rootsift" | "sift"), params
bags/            packed (N, 60, w) uint64 binary bags of words, sizes (N, 60)
caps/<i>/        packed (N, 60, w) CapSet at the i-th of attrs["omegas"], sizes (N, 60)
grasps/          offsets (N * S + 1,) CSR by (model, scale); T_object_palm (G, 4, 4) pre-grasp
                 palm poses, pregrasp_dofs, dofs (G, 4), standoff, epsilon, volume, n_contacts (G,);
                 candidates, grasps_tried, closures (N, S); reason (N * S,)
dynamics/        (optional step, `--steps dynamics`) the dynamic analysis of every stored grasp, rows
                 aligned with grasps/ (same offsets): for each protocol P in paper, squeeze:
                 P_held (G,) bool, P_directions (G,) int8 disturbance directions held (0-6),
                 P_reason (G,) str ("" when held), P_epsilon, P_displacement (m),
                 P_penetration (m, deepest at any checked step) (G,); mass (N, S) kg, the mass
                 the analysis used, and mass_source (N,) "ycb_published" (Calli et al. 2015,
                 cgdb_mj.masses) or "density" (scales/mass); attrs config (the resolved
                 DynamicsConfig), mu
```

Stores without ``dynamics/`` (every store built before the step existed) read as before:
``Database.has("dynamics")`` is False and ``dynamic_results`` says how to add it.

Grasps are kept per hand. The Barrett's (the paper's hand) are ``grasps/`` and ``dynamics/`` above,
steps "grasps" and "dynamics"; another hand H's are ``hands/H/grasps/`` and ``hands/H/dynamics/``
with the same arrays (``pregrasp_dofs`` and ``dofs`` (G, n_dofs) of H, the group's attrs
``n_dofs``), steps "grasps:H" and "dynamics:H" (`hand_step`). A store written before hands were a
parameter reads as Barrett-only; adding a hand's grasps (``build --hand H --steps grasps,dynamics``)
leaves every other array as it was.

Models are in the order of their collection (rejected ones left out), so a store does not depend
on the order in which parallel workers finished.
"""

from __future__ import annotations

import json
import math
import warnings
from collections import Counter, OrderedDict
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
import trimesh
import zarr

from cgdb_mj.codebook import Codebook
from cgdb_mj.descriptors import CapIndex
from cgdb_mj.errors import CgdbInputError
from cgdb_mj.features import OPENCV_DESCRIPTORS, SiftParams
from cgdb_mj.integrity import (DEFAULT_HAND, DYNAMIC_ARRAYS, DYNAMIC_PROTOCOLS, FORMAT, GRASP_ARRAYS, OLD_FORMATS, check_layout,
                               checked_offsets, grasp_arrays, hand_group, hand_step, open_root, write_array)
from cgdb_mj.integrity import upgrade as upgrade_store
from cgdb_mj.integrity import verify as verify_store
from cgdb_mj.objects import DEFAULT_DENSITY, CoacdParams, ObjectModel
from cgdb_mj.planner import PlannerConfig
from cgdb_mj.scales import REFERENCE_RADIUS, SCALES
from cgdb_mj.views import ViewParams

# Settings that stores written before they existed lack, with the value those stores were built with.
_ADDED_SETTINGS = {"sift": OPENCV_DESCRIPTORS}


@dataclass(frozen=True)
class BuildConfig:
    """Everything that decides a store's content; written into its attrs.

    ``max_faces``: meshes with more faces are decimated to this many before anything else (None:
    keep them whole); the default database uses it to stay small. ``n_words``,
    ``codebook_method`` ("affinity_propagation", the paper's, or "kmeans") and
    ``codebook_descriptor`` ("rootsift" or the paper's raw "sift") make the codebook.
    """

    scales: tuple[float, ...] = SCALES
    reference_radius: float = REFERENCE_RADIUS
    density: float = DEFAULT_DENSITY
    max_faces: int | None = None
    coacd: CoacdParams = field(default_factory=CoacdParams)
    views: ViewParams = field(default_factory=ViewParams)
    sift: SiftParams = field(default_factory=SiftParams)
    n_words: int = 1500
    codebook_method: str = "affinity_propagation"
    codebook_descriptor: str = "rootsift"
    planner: PlannerConfig = field(default_factory=PlannerConfig)

    def __post_init__(self) -> None:
        scales = tuple(self.scales)
        if not scales or not all(math.isfinite(s) and s > 0 for s in scales) or len(set(scales)) < len(scales):
            raise CgdbInputError(f"BuildConfig: scales {scales} must be distinct, finite and > 0, at least one")
        if not (math.isfinite(self.reference_radius) and self.reference_radius > 0
                and math.isfinite(self.density) and self.density > 0):
            raise CgdbInputError(f"BuildConfig: reference_radius ({self.reference_radius} m) and density "
                                 f"({self.density} kg/m³) must be finite and > 0")
        if self.max_faces is not None and (type(self.max_faces) is not int or self.max_faces < 4):
            raise CgdbInputError(f"BuildConfig: max_faces={self.max_faces!r}: give None or an int >= 4 (a tetrahedron)")
        if type(self.n_words) is not int or self.n_words < 1:
            raise CgdbInputError(f"BuildConfig: n_words={self.n_words!r}: give a positive int")
        if self.codebook_method not in ("affinity_propagation", "kmeans"):
            raise CgdbInputError(f"BuildConfig: codebook_method={self.codebook_method!r}: "
                                 "use 'affinity_propagation' or 'kmeans'")
        if self.codebook_descriptor not in ("rootsift", "sift"):
            raise CgdbInputError(f"BuildConfig: codebook_descriptor={self.codebook_descriptor!r}: use 'rootsift' or 'sift'")
        object.__setattr__(self, "scales", scales)

    def to_dict(self) -> dict:
        """The configuration as plain JSON values (tuples as lists), as the store's attrs keep it."""
        return json.loads(json.dumps(asdict(self)))

    @classmethod
    def from_dict(cls, d: dict) -> BuildConfig:
        """The configuration a store recorded; settings added since it was written take the value
        that reproduces it (`_ADDED_SETTINGS`), not today's default."""
        nested = {"coacd": CoacdParams, "views": ViewParams, "sift": SiftParams, "planner": PlannerConfig}
        known = {f for f in cls.__dataclass_fields__}
        unknown = set(d) - known
        if unknown:
            raise CgdbInputError(f"unknown build configuration keys {sorted(unknown)}: known are {sorted(known)}")
        kw = {}
        for key, value in d.items():
            if key in nested:
                fields = nested[key].__dataclass_fields__
                bad = set(value) - set(fields)
                if bad:
                    raise CgdbInputError(f"unknown {key} configuration keys {sorted(bad)}")
                value = {**_ADDED_SETTINGS.get(key, {}), **value}
                value = nested[key](**{k: tuple(v) if isinstance(v, list) else v for k, v in value.items()})
            elif isinstance(value, list):
                value = tuple(value)
            kw[key] = value
        return cls(**kw)


def csr(arrays: list[np.ndarray], dtype: np.typing.DTypeLike, width: int) -> tuple[np.ndarray, np.ndarray]:
    """Stack ragged (n_i, width) arrays: values (sum n_i, width) and offsets (len + 1,) int64."""
    offsets = np.zeros(len(arrays) + 1, np.int64)
    offsets[1:] = np.cumsum([len(a) for a in arrays])
    values = np.concatenate(arrays).astype(dtype) if arrays else np.empty((0, width), dtype)
    return values.reshape(-1, width), offsets


def write_objects(root: zarr.Group, records: list[dict], rejected: list[dict]) -> None:
    """Write the objects step (models, mesh, parts, scales, rejected) from per-model records
    (see ``cgdb_mj.build.build_object``), in the given order."""
    models = root.require_group("models")
    for key in ("name", "source", "labels", "mesh_hash", "repairs"):
        write_array(models, key, np.array([r[key] for r in records], dtype=object))
    write_array(models, "metric", np.array([r["metric"] for r in records], bool))
    write_array(models, "unit_scale", np.array([r["unit_scale"] for r in records], np.float64))

    mesh = root.require_group("mesh")
    v, vo = csr([r["mesh_vertices"] for r in records], np.float32, 3)
    f, fo = csr([r["mesh_faces"] for r in records], np.int32, 3)
    for key, a in (("vertices", v), ("faces", f), ("vertex_offsets", vo), ("face_offsets", fo)):
        write_array(mesh, key, a)

    parts = root.require_group("parts")
    pv = [np.split(r["part_vertices"], np.cumsum(r["part_vertex_counts"])[:-1]) for r in records]
    pf = [np.split(r["part_faces"], np.cumsum(r["part_face_counts"])[:-1]) for r in records]
    v, vo = csr([a for m in pv for a in m], np.float64, 3)
    f, fo = csr([a for m in pf for a in m], np.int32, 3)
    mo = np.zeros(len(records) + 1, np.int64)
    mo[1:] = np.cumsum([len(m) for m in pv])
    for key, a in (("vertices", v), ("faces", f), ("vertex_offsets", vo), ("face_offsets", fo), ("model_offsets", mo)):
        write_array(parts, key, a)

    scales = root.require_group("scales")
    write_array(scales, "factors", np.array(records[0]["scales"] if records else [], np.float64))
    for key, shape in (("approx_radius", ()), ("max_radius", ()), ("mass", ()), ("center_of_mass", (3,)), ("inertia", (3, 3))):
        data = np.array([r[key] for r in records], np.float64).reshape((len(records), -1) + shape)
        write_array(scales, key, data)

    rej = root.require_group("rejected")
    for key in ("name", "source", "reason"):
        write_array(rej, key, np.array([r[key] for r in rejected], dtype=object))


def write_views(root: zarr.Group, records: list[dict], directions: np.ndarray, face_counts: int) -> None:
    """Write the views step: SIFT descriptors (uint8: OpenCV's SIFT values are integers 0-255) of
    the 60 views and of the ``face_counts`` bounding-box-face views of every model, CSR by view."""
    g = root.require_group("views")
    write_array(g, "directions", np.asarray(directions, np.float64))
    for prefix in ("", "face_"):
        desc = [r[prefix + "descriptors"] for r in records]
        counts = np.concatenate([np.diff(r[prefix + "offsets"]) for r in records]) if records else np.zeros(0, int)
        offsets = np.zeros(len(counts) + 1, np.int64)
        offsets[1:] = np.cumsum(counts)
        write_array(g, prefix + "features", np.concatenate(desc).astype(np.uint8) if desc else np.zeros((0, 128), np.uint8))
        write_array(g, prefix + "feature_offsets", offsets)
    g.attrs["face_views"] = face_counts


def write_codebook(root: zarr.Group, codebook: Codebook) -> None:
    """The codebook (cgdb_mj.codebook.Codebook): its words, method, descriptor space and params."""
    g = root.require_group("codebook")
    write_array(g, "words", np.asarray(codebook.words, np.float32))
    g.attrs.update({"method": codebook.method, "descriptor": codebook.descriptor,
                    "params": json.loads(json.dumps(dict(codebook.params), default=str))})


def write_bags(root: zarr.Group, packed: np.ndarray, directions: np.ndarray) -> None:
    """Packed binary bags of words (N, 60, w) uint64 with their cardinalities (N, 60), and the
    CapSets at the 5 distinguishable Ω (``caps/<i>``: packed (N, 60, w), sizes (N, 60); attrs
    ``omegas``), ready for ``descriptors.match``."""
    from cgdb_mj.descriptors import caps, cardinality, distinguishable_omegas

    g = root.require_group("bags")
    write_array(g, "packed", packed)
    write_array(g, "sizes", cardinality(packed).astype(np.int32))
    c = root.require_group("caps")
    omegas = distinguishable_omegas(directions)
    for i, omega in enumerate(omegas):
        capsets = caps(packed, directions, omega)
        write_array(c, f"{i}/packed", capsets)
        write_array(c, f"{i}/sizes", cardinality(capsets).astype(np.int32))
    c.attrs["omegas"] = [float(o) for o in omegas]


def write_grasps(root: zarr.Group, records: list[dict], n_models: int, n_scales: int, *,
                 hand: str = DEFAULT_HAND, n_dofs: int = 4) -> None:
    """Write the grasps step of ``hand`` (with ``n_dofs`` DOFs): per (model, scale), row
    ``model * n_scales + scale`` of the CSR offsets, the planned grasps best ε first, with the
    planner's counts and reason."""
    g = root.require_group(hand_group("grasps", hand))
    if hand != DEFAULT_HAND:
        g.attrs["n_dofs"] = int(n_dofs)
    for key, shape in grasp_arrays(n_dofs).items():
        parts = [np.asarray(r[key]).reshape((-1,) + shape) for r in records]
        write_array(g, key, np.concatenate(parts) if parts else np.zeros((0,) + shape))
    offsets = np.zeros(len(records) + 1, np.int64)
    offsets[1:] = np.cumsum([len(r["epsilon"]) for r in records])
    write_array(g, "offsets", offsets)
    for key in ("candidates", "grasps_tried", "closures"):
        write_array(g, key, np.array([r[key] for r in records], np.int64).reshape(n_models, n_scales))
    write_array(g, "reason", np.array([r["reason"] for r in records], dtype=object))


def write_dynamics(root: zarr.Group, records: list[dict], n_models: int, n_scales: int, mass_source: list[str],
                   config: dict, mu: float, *, hand: str = DEFAULT_HAND) -> None:
    """Write the dynamics step of ``hand``: per (model, scale) record, in its grasps' row order,
    each grasp's dynamic result under both protocols, the masses used and their source."""
    g = root.require_group(hand_group("dynamics", hand))
    for protocol in DYNAMIC_PROTOCOLS:
        for key, dtype in DYNAMIC_ARRAYS.items():
            name = f"{protocol}_{key}"
            parts = [np.asarray(r[name]).reshape(-1) for r in records]
            data = np.concatenate(parts) if parts else np.zeros(0)
            write_array(g, name, data.astype(dtype) if dtype is not object else data.astype(str).astype(object))
    write_array(g, "mass", np.array([r["mass"] for r in records], np.float64).reshape(n_models, n_scales))
    write_array(g, "mass_source", np.array(mass_source, dtype=object))
    g.attrs.update({"config": config, "mu": float(mu)})


class Database:
    """A read-only view of a store: model names and labels, and simulable objects at any stored scale.

    >>> db = Database("cgdb.zarr")
    >>> obj = db.object_model("m1298", scale=1.25)

    It keeps what it has read (offsets, tables, and up to ``CHUNK_CACHE_BYTES`` of decompressed
    mesh and parts chunks) without locks: use a Database from one thread, and open one per thread
    to read in several (each holds its own chunks). What it read of a store that changes after
    it opened stays as it was read: open a new one to see a grown store.
    """

    def __init__(self, path: str | Path):
        self.path = Path(path)
        if not (self.path / "zarr.json").is_file():
            raise CgdbInputError(f"no cgdb_mj database at {self.path}: build one with `python -m cgdb_mj.build`")
        self.root = open_root(self.path)
        fmt = self.root.attrs.get("format")
        if fmt in OLD_FORMATS:
            raise CgdbInputError(f"{self.path} is a store of the older format {fmt!r} (no checksums): rewrite it "
                                 "with `python -m cgdb_mj.database upgrade STORE`")
        if fmt != FORMAT:
            raise CgdbInputError(f"{self.path} is not a {FORMAT} store (format {fmt!r})")
        steps = self.root.attrs.get("steps", {})
        if not steps.get("objects", {}).get("complete"):
            raise CgdbInputError(f"{self.path} is an unfinished build: run `python -m cgdb_mj.build` again to finish it")
        adding = self.root.attrs.get("adding")
        if adding:
            raise CgdbInputError(f"{self.path} is in the middle of adding {adding.get('source')!r}: run the "
                                 "`build --add` or `database merge` that began it again (it undoes the partial append first)")
        self.config = BuildConfig.from_dict(self.root.attrs["config"])
        # Every finished step's arrays present, checksummed, whole, with consistent shapes and offsets.
        offsets = check_layout(self.root, self.path)
        m = self.root["models"]
        self.names: tuple[str, ...] = tuple(str(x) for x in m["name"][:])
        self.sources: tuple[str, ...] = tuple(str(x) for x in m["source"][:])
        self.labels: tuple[tuple[str, ...], ...] = tuple(tuple(s for s in str(x).split(";") if s) for x in m["labels"][:])
        self.scales: tuple[float, ...] = tuple(float(s) for s in self.root["scales/factors"][:])
        self._index = {n: i for i, n in enumerate(self.names)}
        self._mesh_vo = offsets["mesh/vertex_offsets"]
        self._mesh_fo = offsets["mesh/face_offsets"]
        self._part_mo = offsets["parts/model_offsets"]
        self._part_vo = offsets["parts/vertex_offsets"]
        self._part_fo = offsets["parts/face_offsets"]
        self._memo: dict[str, object] = {}  # codebook and stored CapSets, read once
        self._chunks: OrderedDict[tuple[str, int], np.ndarray] = OrderedDict()  # `_rows`' cache, oldest first
        self._chunk_bytes = 0

    def __len__(self) -> int:
        return len(self.names)

    @property
    def hands(self) -> tuple[str, ...]:
        """The hands whose grasps the store holds (`cgdb_mj.hands` names), the Barrett first."""
        steps = self.steps
        others = sorted(k.split(":", 1)[1] for k, v in steps.items() if k.startswith("grasps:") and v.get("complete"))
        return ((DEFAULT_HAND,) if self.has("grasps") else ()) + tuple(others)

    @property
    def steps(self) -> dict:
        """Summary of each finished build step (e.g. counts of models and rejections)."""
        return dict(self.root.attrs.get("steps", {}))

    def verify(self) -> dict:
        """Read every chunk of every array (checksums) and check the values (`cgdb_mj.integrity`):
        a summary {"arrays", "chunks", "bytes"}, or CgdbInputError naming the first problem."""
        return verify_store(self.root, self.path)

    @property
    def views_failed(self) -> dict[str, str]:
        """Models whose views step failed, with why: their bags are empty, and an empty bag is at
        Jaccard distance 1 from everything (`descriptors.jaccard`), so they never match."""
        return dict(self.steps.get("views", {}).get("failed", {}))

    @property
    def rejected(self) -> dict[str, str]:
        """Model name -> why it could not be made simulable."""
        r = self.root["rejected"]
        return {str(n): str(why) for n, why in zip(r["name"][:], r["reason"][:])}

    def index(self, model: str | int) -> int:
        """Row of a model given by name or row; CgdbInputError for an unknown one."""
        if isinstance(model, (int, np.integer)):
            if not 0 <= model < len(self.names):
                raise CgdbInputError(f"model index {model} out of range: the store has {len(self.names)} models")
            return int(model)
        i = self._index.get(model)
        if i is None:
            why = self.rejected.get(model)
            hint = f" (rejected at build: {why})" if why else ""
            raise CgdbInputError(f"unknown model {model!r} in {self.path}{hint}")
        return i

    def scale_index(self, scale: float) -> int:
        """Column of a stored scale; CgdbInputError for a scale that is not stored."""
        for j, s in enumerate(self.scales):
            if abs(s - scale) < 1e-9:
                return j
        raise CgdbInputError(f"scale {scale} is not stored: the store has scales {self.scales}")

    def mesh(self, model: str | int, scale: float = 1.0) -> trimesh.Trimesh:
        """The model's repaired mesh at ``scale``, metres, object frame."""
        i, s = self.index(model), self.scales[self.scale_index(scale)]
        v = self._rows("mesh/vertices", self._mesh_vo[i], self._mesh_vo[i + 1]).astype(np.float64) * s
        f = self._rows("mesh/faces", self._mesh_fo[i], self._mesh_fo[i + 1]).copy()
        return trimesh.Trimesh(v, f, process=False)

    def object_model(self, model: str | int, scale: float = 1.0) -> ObjectModel:
        """The simulable object (mesh + stored convex parts, mass properties) at ``scale``."""
        i, j = self.index(model), self.scale_index(scale)
        s = self.scales[j]
        p0, p1 = self._part_mo[i], self._part_mo[i + 1]
        vo, fo = self._part_vo[p0 : p1 + 1], self._part_fo[p0 : p1 + 1]
        verts = self._rows("parts/vertices", vo[0], vo[-1]) * s
        faces = self._rows("parts/faces", fo[0], fo[-1]).copy()
        parts = tuple(zip(np.split(verts, vo[1:-1] - vo[0]), np.split(faces, fo[1:-1] - fo[0])))
        repairs = str(self._stored_array("models/repairs")[i])
        return ObjectModel.from_parts(
            self.mesh(i, s), parts, self.names[i], density=self.config.density, scale=s,
            mesh_hash=str(self._stored_array("models/mesh_hash")[i]), repairs=tuple(repairs.split("; ")) if repairs else (),
        )

    def has(self, step: str) -> bool:
        """Whether the build step (objects, views, codebook, grasps, dynamics) is in the store."""
        return bool(self.steps.get(step, {}).get("complete"))

    def _need(self, step: str) -> None:
        if not self.has(step):
            raise CgdbInputError(f"{self.path} has no {step}: build them with `python -m cgdb_mj.build --steps {step}`")

    def view_features(self, model: str | int, *, faces: bool = False) -> tuple[np.ndarray, np.ndarray]:
        """SIFT descriptors of a model's 60 views (or of its bounding-box-face views), CSR:
        (n, 128) float32 and offsets (views + 1,)."""
        self._need("views")
        i = self.index(model)
        prefix = "face_" if faces else ""
        per = int(self.root["views"].attrs["face_views"]) if faces else self.root["views/directions"].shape[0]
        off = self._offsets(f"views/{prefix}feature_offsets", f"views/{prefix}features")[i * per : (i + 1) * per + 1]
        desc = self.root[f"views/{prefix}features"][off[0] : off[-1]].astype(np.float32)
        return desc, off - off[0]

    def codebook(self) -> Codebook:
        """The store's codebook."""
        if "codebook" not in self._memo:
            self._need("codebook")
            g = self.root["codebook"]
            # Stores written before codebooks had a descriptor space clustered raw SIFT.
            self._memo["codebook"] = Codebook(g["words"][:], str(g.attrs["method"]), dict(g.attrs["params"]),
                                                 str(g.attrs.get("descriptor", "sift")))
        return self._memo["codebook"]

    def bags(self) -> np.ndarray:
        """Packed binary bags of words of every model's 60 views, (N, 60, w) uint64."""
        self._need("codebook")
        return self.root["bags/packed"][:]

    @property
    def cap_omegas(self) -> tuple[float, ...]:
        """Solid angles (sr) whose CapSets the store keeps (the 5 distinguishable Ω), increasing."""
        if "cap_omegas" not in self._memo:
            self._need("codebook")
            omegas = self.root["caps"].attrs.get("omegas", []) if "caps" in self.root else []
            self._memo["cap_omegas"] = tuple(float(x) for x in omegas)
        return self._memo["cap_omegas"]

    def _stored_cap(self, omega: float) -> int | None:
        for i, stored in enumerate(self.cap_omegas):
            if abs(stored - omega) < 1e-9:
                return i
        return None

    def capsets(self, omega: float) -> np.ndarray:
        """CapSet_Ω of every model, (N, 60, w) uint64: Cap_Ω(v) = OR of the bags of the views within
        the cap of solid angle ``omega`` (sr) around view v (stored for the 5 distinguishable Ω)."""
        from cgdb_mj.descriptors import caps

        i = self._stored_cap(omega)
        if i is not None:
            return self._stored_array(f"caps/{i}/packed")
        return caps(self.bags(), self.root["views/directions"][:], omega)

    def capset_sizes(self, omega: float) -> np.ndarray:
        """(N, 60) integers, the number of words in each cap of ``capsets(omega)`` (what
        `descriptors.match` takes as sizes)."""
        from cgdb_mj.descriptors import cardinality

        i = self._stored_cap(omega)
        if i is not None:
            return self._stored_array(f"caps/{i}/sizes")
        return cardinality(self.capsets(omega))

    def cap_index(self, omega: float) -> CapIndex:
        """``capsets(omega)`` laid out for matching sensed Caps (`descriptors.CapIndex`), built on
        the first call and then kept for a stored Ω (built anew for any other). It reads the
        stored CapSets without keeping them: once built, it holds their memory once (twice
        while it is being built)."""
        # No sizes given: the index counts them itself (it checks given ones in full, which would
        # be the same pass again; for an unstored Ω, capset_sizes would compute the caps twice).
        i = self._stored_cap(omega)
        if i is None:
            return CapIndex(self.capsets(omega))
        key = f"cap_index/{i}"
        if key not in self._memo:
            packed = self._memo.get(f"caps/{i}/packed")
            self._memo[key] = CapIndex(self.root[f"caps/{i}/packed"][:] if packed is None else packed)
        return self._memo[key]

    def _offsets(self, key: str, values: str) -> np.ndarray:
        """A CSR offsets array, read and checked on first use (`integrity.checked_offsets`), then kept."""
        if key not in self._memo:
            a = checked_offsets(self.root, self.path, key, values)
            a.flags.writeable = False
            self._memo[key] = a
        return self._memo[key]

    def _opened(self, key: str):
        """A stored array opened once (its metadata read), for the slices read from it."""
        memo = f"opened:{key}"
        if memo not in self._memo:
            self._memo[memo] = self.root[key]
        return self._memo[memo]

    # What `_rows` keeps of decompressed chunks: the meshes and parts of the whole PSB train split
    # are about 110 MB, the default database's 11 MB.
    CHUNK_CACHE_BYTES = 128 * 2**20

    def _rows(self, key: str, start: int, stop: int) -> np.ndarray:
        """Rows ``start:stop`` of a stored array (read-only), from the chunks it holds, each read
        once and kept while the cache has room (least recently used dropped first). A model's rows
        are a sliver of a chunk of several MB; read through zarr, every model decompressed and
        checksummed its chunks again (25 ms of an object model's 30)."""
        a = self._opened(key)
        step = int(a.chunks[0])
        start, stop = int(start), int(stop)
        if stop <= start:
            return a[start:stop]
        pieces = []
        for k in range(start // step, (stop - 1) // step + 1):
            chunk = self._chunks.get((key, k))
            if chunk is None:
                chunk = a[k * step : (k + 1) * step]
                chunk.flags.writeable = False
                self._chunks[(key, k)] = chunk
                self._chunk_bytes += chunk.nbytes
                while self._chunk_bytes > self.CHUNK_CACHE_BYTES and len(self._chunks) > 1:
                    self._chunk_bytes -= self._chunks.popitem(last=False)[1].nbytes
            else:
                self._chunks.move_to_end((key, k))
            pieces.append(chunk[max(start - k * step, 0) : stop - k * step])
        return pieces[0] if len(pieces) == 1 else np.concatenate(pieces)

    def drop_chunks(self) -> None:
        """Forget the decompressed chunks kept by reads (they are read again when next needed)."""
        self._chunks.clear()
        self._chunk_bytes = 0

    def _stored_array(self, key: str) -> np.ndarray:
        """A stored array, read once and then kept (read-only) for the next call."""
        if key not in self._memo:
            a = self.root[key][:]
            a.flags.writeable = False
            self._memo[key] = a
        return self._memo[key]

    def hand_source(self, hand: str) -> str:
        """What `hands.load` takes to make the hand whose grasps the store keeps as ``hand``: a
        shipped hand's name, or the description file its build step recorded (``hand_file``);
        a description file's path is returned as given."""
        from cgdb_mj.hands import names
        from cgdb_mj.hands.files import is_description

        if not isinstance(hand, str) or hand in names() or is_description(hand):
            return hand
        step = self.steps.get(hand_step("grasps", hand), {})
        recorded = step.get("hand_file")
        if recorded is None:
            return hand  # hands.load names the shipped hands in its error
        if not Path(recorded).is_file():
            raise CgdbInputError(f"{self.path} keeps grasps of the hand {hand!r} described by {recorded}, "
                                 "which no longer exists: put it back (build --add reads it there), or give its new path "
                                 "with --hand")
        from cgdb_mj.hands.files import description_digest

        sha1 = step.get("hand_sha1")
        if sha1 is not None and description_digest(recorded) != sha1:
            warnings.warn(f"{recorded} or the hand file it names changed since {self.path} stored the grasps of {hand!r}: "
                          "they were made with the hand as it was", stacklevel=2)
        return recorded

    def load_hand(self, hand: str):
        """The `cgdb_mj.hands.Hand` named ``hand`` here (`hand_source`): a shipped hand, a lab's
        hand the store holds grasps of, or a hand description file."""
        from cgdb_mj.hands import load

        return load(self.hand_source(hand))

    def require_hand(self, hand: str) -> None:
        """CgdbInputError, saying how to add them, unless the store holds grasps of ``hand``."""
        if hand not in self.hands:
            held = f"grasps for {', '.join(self.hands)}" if self.hands else "no grasps"
            raise CgdbInputError(f"{self.path} holds {held}, not for the hand {hand!r}: add them with "
                                 f"`python -m cgdb_mj.build --hand {hand} --steps grasps,dynamics`")

    def _need_hand(self, step: str, hand: str) -> str:
        """The group of ``hand``'s ``step``, or CgdbInputError saying how to add it."""
        if not isinstance(hand, str):
            raise CgdbInputError(f"hand={hand!r}: give a hand's name (cgdb_mj.hands.names())")
        if hand != DEFAULT_HAND and not self.has(hand_step("grasps", hand)):
            raise CgdbInputError(f"{self.path} holds no grasps for the hand {hand!r} (it has {', '.join(self.hands)}): "
                                 f"add them with `python -m cgdb_mj.build --hand {hand} --steps grasps,dynamics`")
        if hand != DEFAULT_HAND and not self.has(hand_step(step, hand)):
            raise CgdbInputError(f"{self.path} has no {step} for the hand {hand!r}: add them with "
                                 f"`python -m cgdb_mj.build --hand {hand} --steps {step}`")
        if hand == DEFAULT_HAND:
            self._need(step)
        return hand_group(step, hand)

    def grasps(self, model: str | int, scale: float = 1.0, hand: str = DEFAULT_HAND) -> dict[str, np.ndarray | str]:
        """The planned grasps of ``hand`` (a `cgdb_mj.hands` name; the Barrett's by default) on a
        model at a scale, best ε first: arrays ``T_object_palm`` (n, 4, 4) pre-grasp palm poses in
        the object frame, ``pregrasp_dofs`` and ``dofs`` (n, n_dofs), ``standoff``, ``epsilon``,
        ``volume``, ``n_contacts`` (n,), and the planner's ``reason`` ("" when it found at least
        its minimum)."""
        group = self._need_hand("grasps", hand)
        row = self.index(model) * len(self.scales) + self.scale_index(scale)
        a, b = self._offsets(f"{group}/offsets", f"{group}/epsilon")[row : row + 2]
        # Whole arrays read once: one zarr read per slice cost more than the slice (a sweep over
        # every model-scale of the default database read for 47 s, 0.9 s from memory).
        out: dict[str, np.ndarray | str] = {k: self._stored_array(f"{group}/{k}")[a:b].copy() for k in GRASP_ARRAYS}
        out["reason"] = str(self._stored_array(f"{group}/reason")[row])
        return out

    def dynamic_results(self, model: str | int, scale: float = 1.0, hand: str = DEFAULT_HAND) -> dict[str, np.ndarray]:
        """The dynamic analysis of a model's stored grasps of ``hand`` at a scale, rows as in
        ``grasps``: for each protocol P ("paper", "squeeze") ``P_held``, ``P_directions`` (0-6
        disturbance directions held), ``P_reason``, ``P_epsilon``, ``P_displacement`` (m),
        ``P_penetration`` (m)."""
        group = self._need_hand("dynamics", hand)
        row = self.index(model) * len(self.scales) + self.scale_index(scale)
        gg = hand_group("grasps", hand)
        a, b = self._offsets(f"{gg}/offsets", f"{gg}/epsilon")[row : row + 2]
        out = {}
        for protocol in DYNAMIC_PROTOCOLS:
            for key in DYNAMIC_ARRAYS:
                values = self._stored_array(f"{group}/{protocol}_{key}")[a:b]
                out[f"{protocol}_{key}"] = np.array([str(v) for v in values]) if key == "reason" else values.copy()
        return out

    def dynamic_mass(self, model: str | int, scale: float = 1.0) -> float | None:
        """The mass (kg) the store's dynamic analysis gave the model at ``scale``; None without the
        dynamics step (cgdb_mj.masses then decides)."""
        if not self.has("dynamics"):
            return None
        return float(self._stored_array("dynamics/mass")[self.index(model), self.scale_index(scale)])

    def grasp_counts(self, hand: str = DEFAULT_HAND) -> np.ndarray:
        """Number of stored grasps of ``hand`` per (model, scale), (N, S) int."""
        group = self._need_hand("grasps", hand)
        return np.diff(self._offsets(f"{group}/offsets", f"{group}/epsilon")).reshape(len(self), len(self.scales))

    def scalar(self, key: str) -> np.ndarray:
        """A per-model-and-scale table from ``scales/``, (N, S, ...), object frame, SI units:
        "approx_radius" and "max_radius" (m), "mass" (kg), "center_of_mass" (m, (3,)), "inertia"
        (kg m², (3, 3) about the centre of mass)."""
        tables = sorted(name for name in self.root["scales"].array_keys() if name != "factors")
        if key not in tables:
            raise CgdbInputError(f"no per-scale table {key!r} in {self.path}: the store has {tables}")
        return self.root["scales"][key][:]

    @property
    def provenance(self) -> dict:
        """Per build step, what wrote it: ``command`` (the command line, None when built from
        Python), ``model_timeout`` (s) and ``versions`` (Python and the libraries that decide the
        content); empty for a store built before steps recorded it."""
        return dict(self.root.attrs.get("provenance", {}))

    def summary(self) -> str:
        """The store's path, model count, sources, scales, hands (with the description file of a
        lab's own hand) and build steps, as one JSON line."""
        steps = self.steps
        return json.dumps({"path": str(self.path), "models": len(self), "sources": self.source_names,
                           "models_by_kind": dict(Counter(self.sources)), "scales": self.scales, "hands": self.hands,
                           # A lab's hand, by the description file its grasps were built with.
                           "hand_files": {h: f for h in self.hands
                                          if (f := steps.get(hand_step("grasps", h), {}).get("hand_file"))},
                           "steps": steps})

    @property
    def source_names(self) -> list[str]:
        """The sources the store was built and grown from (``build --source``, ``--add``), in the
        order they came; each model's kind of source (ycb, psb, folder, primitives) is ``sources``."""
        return list(self.root.attrs.get("sources") or str(self.root.attrs.get("collection", "")).split(" + "))


def main(argv: list[str] | None = None) -> int:
    """``python -m cgdb_mj.database verify|upgrade|info|show|remove|merge STORE ...``: 0 when the
    command succeeded, 2 with one line naming the problem otherwise."""
    import argparse
    import sys

    from cgdb_mj import __version__
    from cgdb_mj.cli import HelpFormatter

    ap = argparse.ArgumentParser(prog="python -m cgdb_mj.database",
                                 description="Check a whole store (verify), rewrite an older one (upgrade), say what it "
                                             "holds and which commands built it (info), or write an interactive 3D page "
                                             "of a model's grasps (show).",
                                 formatter_class=HelpFormatter)
    ap.add_argument("command", choices=("verify", "upgrade", "info", "show", "remove", "merge"),
                    help="verify: read every chunk and check its checksum and the layout; upgrade: rewrite a store "
                         "of an older format in the current one; info: models, scales, steps and each step's "
                         "provenance (command and library versions); show: a self-contained HTML page of MODEL "
                         "with its stored grasps (cgdb_mj.view3d); remove: the store without the models named, "
                         "or with --hand NAME and no models without that hand's grasps and dynamics; merge: every model of "
                         "the finished store OTHER added to STORE as it is, nothing planned again (cgdb_mj.grow)")
    ap.add_argument("store", help="the store directory (STORE.zarr)")
    ap.add_argument("model", nargs="*", help="show: the model's name; remove: the models' names; merge: OTHER")
    ap.add_argument("--scale", type=float, default=1.0, help="show: the stored scale")
    ap.add_argument("--hand", default=None, help="show: whose stored grasps (a hand the store holds grasps of, "
                    "or a hand description .toml file; default barrett); remove: the hand whose grasps and dynamics "
                    "to take out")
    ap.add_argument("--dynamics-only", action="store_true",
                    help="remove --hand NAME: only that hand's dynamics (an optional step; the Barrett's too), "
                         "e.g. before merging a store built without them")
    ap.add_argument("--grasps", type=int, default=None, metavar="N", help="show: at most the N best grasps (default all)")
    ap.add_argument("--dynamic", choices=("paper", "squeeze"), default=None,
                    help="show: instead, simulate grasp row --grasp under this protocol with the disturbance test "
                         "and show where the object settled")
    ap.add_argument("--grasp", type=int, default=0, metavar="ROW", help="show --dynamic: the grasp row (0 is the best ε)")
    ap.add_argument("--out", type=Path, default=None, metavar="PAGE.html", help="show: the page to write")
    ap.add_argument("--version", action="version", version=f"%(prog)s {__version__}")
    args = ap.parse_args(argv)
    try:
        if args.command == "show":
            return _show(args)
        if args.command == "remove":
            from cgdb_mj.grow import remove_hand, remove_models

            if args.hand is not None and args.model:
                raise CgdbInputError("remove takes models or --hand NAME, not both")
            if args.dynamics_only and args.hand is None:
                raise CgdbInputError("--dynamics-only needs --hand NAME")
            print(json.dumps(remove_hand(args.store, args.hand, args.dynamics_only) if args.hand is not None
                             else remove_models(args.store, args.model)))
            return 0
        if args.command == "merge":
            from cgdb_mj.grow import merge_store

            if len(args.model) != 1 or args.hand is not None:
                raise CgdbInputError("merge takes STORE and one OTHER store (and no --hand: it merges every hand of STORE)")
            raw = list(argv) if argv is not None else sys.argv[1:]
            print(json.dumps(merge_store(args.store, args.model[0], command=["python -m cgdb_mj.database", *raw])))
            return 0
        if args.model:
            raise CgdbInputError(f"{args.command} takes a store only, not models ({' '.join(args.model)})")
        if args.command == "upgrade":
            result = upgrade_store(args.store)
        else:
            db = Database(args.store)
            result = db.verify() if args.command == "verify" else {**json.loads(db.summary()), "provenance": db.provenance}
    except CgdbInputError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    print(json.dumps({"store": args.store, args.command: result}))
    return 0


def _show(args) -> int:
    import time

    from cgdb_mj.view3d import check_out_path, stored_view

    if len(args.model) != 1 or args.out is None:
        raise CgdbInputError("show needs one MODEL and --out PAGE.html")
    out = check_out_path(args.out)
    t = time.perf_counter()
    db = Database(args.store)
    page = stored_view(db, args.model[0], args.scale, db.hand_source(args.hand or DEFAULT_HAND), dynamic=args.dynamic,
                       grasp=args.grasp, max_grasps=args.grasps)
    page.save(out)
    print(f"wrote {out} ({len(page.html) / 1e6:.1f} MB, {time.perf_counter() - t:.1f} s): {page.title}")
    return 0


if __name__ == "__main__":
    import sys

    sys.exit(main())
