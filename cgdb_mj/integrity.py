"""A store that checks itself: checksummed chunks, no fill values, invariants checked on open.

zarr answers a missing chunk with the array's fill value and, without a checksum codec, decodes a
flipped byte into other values. A cgdb_mj store (``FORMAT``) is written so that neither can
pass unseen:

- every array's chunks end in a CRC-32C checksum (``zarr.codecs.Crc32cCodec``, after zstd), so a
  flipped or truncated chunk fails to decode;
- every chunk is written, even one equal to the fill value (``write_empty_chunks``), so a chunk
  that is not in the store is damage, never zeros: on open, each array of a finished step must
  hold all of its chunks;
- on open (:func:`check_layout`) every array a finished step wrote must exist with the shape the
  layout gives it (counts agree between groups: N models, S scales, 60 views, ...) and every CSR
  offsets array must start at 0, never decrease and end at its values' length; this reads the
  metadata and the small offsets arrays only;
- :func:`verify` (``Database.verify()``, ``python -m cgdb_mj.database verify STORE``) reads every
  chunk of every array and checks the values: face indices inside their mesh or part, finite
  numbers, stored cardinalities equal to the bags', ε of stored grasps finite and > 0.

Every problem is one :class:`CgdbInputError` naming the array and what is wrong with it.
:func:`upgrade` rewrites a store of the older format (no checksums) in this one, value for value.
"""

from __future__ import annotations

import json
import math
import os
import shutil
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import zarr
from zarr.codecs import Crc32cCodec, ZstdCodec

from cgdb_mj.errors import CgdbInputError

FORMAT = "cgdb_mj.database/2"
OLD_FORMATS = ("cgdb_mj.database/1",)


def compressors() -> tuple:
    """The bytes-to-bytes codecs of every array: zstd, then a CRC-32C of the compressed chunk."""
    return (ZstdCodec(level=0), Crc32cCodec())


ARRAY_CONFIG = {"write_empty_chunks": True}


def write_array(group: zarr.Group, name: str, data: np.ndarray, *, chunks: tuple[int, ...] | None = None) -> None:
    """(Over)write ``group/name`` with ``data``, chunked along the first axis (~4 MB chunks, or
    ``chunks``), every chunk written and checksummed (`cgdb_mj.integrity`)."""
    data = np.asarray(data)
    kw = dict(compressors=compressors(), config=ARRAY_CONFIG, overwrite=True)
    if data.dtype.kind in "UOT":
        arr = group.create_array(name, shape=data.shape, dtype=str, chunks=chunks or "auto", **kw)
        if data.size:
            arr[...] = data.astype(object)
        return
    if chunks is None:
        row = max(1, int(np.prod(data.shape[1:])) * data.dtype.itemsize)
        chunks = (max(1, min(len(data), (4 << 20) // row)),) + data.shape[1:] if data.ndim else ()
    arr = group.create_array(name, shape=data.shape, dtype=data.dtype, chunks=chunks or None, **kw)
    if data.size:
        arr[...] = data


# The layout of the grasps and dynamics steps, per grasp (the reader is cgdb_mj.database).
GRASP_ARRAYS = {"T_object_palm": (4, 4), "pregrasp_dofs": (4,), "dofs": (4,), "standoff": (),
                "epsilon": (), "volume": (), "n_contacts": ()}


def grasp_arrays(n_dofs: int = 4) -> dict[str, tuple[int, ...]]:
    """The grasps step's arrays and their per-grasp shapes for a hand of ``n_dofs`` DOFs."""
    return {**GRASP_ARRAYS, "pregrasp_dofs": (n_dofs,), "dofs": (n_dofs,)}


DYNAMIC_PROTOCOLS = ("paper", "squeeze")
DYNAMIC_ARRAYS = {"held": bool, "directions": np.int8, "reason": object, "epsilon": np.float64,
                  "displacement": np.float64, "penetration": np.float64}


DEFAULT_HAND = "barrett"  # a store's plain grasps/ and dynamics/ are the Barrett's


def hand_step(step: str, hand: str = DEFAULT_HAND) -> str:
    """The store's name of ``step`` ("grasps" or "dynamics") for ``hand``: the Barrett's are the
    plain names (stores written before hands were a parameter), another hand's "step:hand"."""
    return step if hand == DEFAULT_HAND else f"{step}:{hand}"


def hand_group(step: str, hand: str = DEFAULT_HAND) -> str:
    """The group (path in the store) of ``hand``'s ``step``: ``grasps`` or ``hands/H/grasps``."""
    return step if hand == DEFAULT_HAND else f"hands/{hand}/{step}"


def csr_layout(hands: Sequence[str]) -> dict[str, tuple[tuple[str, ...], str]]:
    """Every CSR offsets array of a store holding grasps of ``hands``: the values arrays it indexes
    (none for the parts' model offsets, which index the parts) and what its rows are: "model",
    "part", "model-view" (60 per model), "model-face-view" (6) or "model-scale". A hand's dynamics
    arrays are indexed by its grasps' offsets (a store may lack them)."""
    out = {"mesh/vertex_offsets": (("mesh/vertices",), "model"), "mesh/face_offsets": (("mesh/faces",), "model"),
           "parts/model_offsets": ((), "model"),
           "parts/vertex_offsets": (("parts/vertices",), "part"), "parts/face_offsets": (("parts/faces",), "part"),
           "views/feature_offsets": (("views/features",), "model-view"),
           "views/face_feature_offsets": (("views/face_features",), "model-face-view")}
    for hand in hands:
        gg, dg = hand_group("grasps", hand), hand_group("dynamics", hand)
        out[f"{gg}/offsets"] = (tuple(f"{gg}/{k}" for k in GRASP_ARRAYS)
                                + tuple(f"{dg}/{p}_{k}" for p in DYNAMIC_PROTOCOLS for k in DYNAMIC_ARRAYS), "model-scale")
    return out


def damaged(path: Path | str, what: str, exc: BaseException | None = None) -> CgdbInputError:
    """The error for a damaged store: names the store, the array and what is wrong, and the fix."""
    cause = f" ({type(exc).__name__}: {exc})" if exc is not None else ""
    return CgdbInputError(f"damaged store {path}: {what}{cause}; rebuild it (`python -m cgdb_mj.build`) or restore "
                          "it from a copy (`python -m cgdb_mj.database verify STORE` checks a whole store)")


# Exceptions zarr and its codecs raise on a damaged chunk or metadata file: a checksum mismatch
# (ValueError), a truncated zstd frame (RuntimeError), an unreadable or missing file or key
# (OSError, KeyError), bad JSON (ValueError), a metadata document of the wrong form (TypeError).
_READ_ERRORS = (ValueError, RuntimeError, OSError, KeyError, TypeError, EOFError, IndexError, AttributeError)


class StoreArray:
    """A zarr array whose reads turn any decoding failure into one CgdbInputError naming it."""

    def __init__(self, array: zarr.Array, name: str, path: Path):
        self._array, self.name, self._path = array, name, path

    def __getitem__(self, selection):
        try:
            return self._array[selection]
        except _READ_ERRORS as exc:
            raise damaged(self._path, f"array {self.name} cannot be read", exc) from exc

    def __getattr__(self, attr):
        return getattr(self._array, attr)


class StoreGroup:
    """A zarr group whose members are StoreArray / StoreGroup, and a member that cannot be
    opened (a deleted folder, a corrupt ``zarr.json``) one CgdbInputError naming it."""

    def __init__(self, group: zarr.Group, path: Path, prefix: str = ""):
        self._group, self._path, self._prefix = group, path, prefix

    def __getitem__(self, key: str):
        name = self._prefix + key
        try:
            member = self._group[key]
        except _READ_ERRORS as exc:
            raise damaged(self._path, f"array or group {name} is missing or its metadata unreadable", exc) from exc
        if isinstance(member, zarr.Group):
            return StoreGroup(member, self._path, name + "/")
        return StoreArray(member, name, self._path)

    def __contains__(self, key: str) -> bool:
        return key in self._group

    def __getattr__(self, attr):
        return getattr(self._group, attr)


def open_root(path: Path) -> StoreGroup:
    """The store's root group, its metadata checked readable; CgdbInputError otherwise."""
    try:
        root = zarr.open_group(str(path), mode="r")
        dict(root.attrs)
    except _READ_ERRORS as exc:
        raise damaged(path, "its root metadata (zarr.json) is unreadable", exc) from exc
    return StoreGroup(root, path)


# ---------------------------------------------------------------------------------------------
# The layout: which arrays each step writes, and how their shapes relate.

def _step_arrays(step: str, root: StoreGroup) -> list[str]:
    if step == "objects":
        return (["models/" + k for k in ("name", "source", "labels", "metric", "unit_scale", "mesh_hash", "repairs")]
                + ["mesh/" + k for k in ("vertices", "faces", "vertex_offsets", "face_offsets")]
                + ["parts/" + k for k in ("vertices", "faces", "vertex_offsets", "face_offsets", "model_offsets")]
                + ["scales/" + k for k in ("factors", "approx_radius", "max_radius", "mass", "center_of_mass",
                                           "inertia")]
                + ["rejected/" + k for k in ("name", "source", "reason")])
    if step == "views":
        return ["views/" + k for k in ("directions", "features", "feature_offsets", "face_features",
                                       "face_feature_offsets")]
    if step == "codebook":
        n_caps = len(root["caps"].attrs.get("omegas", [])) if "caps" in root else 0
        return (["codebook/words", "bags/packed", "bags/sizes"]
                + [f"caps/{i}/{k}" for i in range(n_caps) for k in ("packed", "sizes")])
    base, _, hand = step.partition(":")
    if base == "grasps":

        g = hand_group("grasps", hand or DEFAULT_HAND)
        return ([f"{g}/offsets", f"{g}/reason"] + [f"{g}/{k}" for k in GRASP_ARRAYS]
                + [f"{g}/{k}" for k in ("candidates", "grasps_tried", "closures")])
    if base == "dynamics":

        g = hand_group("dynamics", hand or DEFAULT_HAND)
        return ([f"{g}/{p}_{k}" for p in DYNAMIC_PROTOCOLS for k in DYNAMIC_ARRAYS]
                + [f"{g}/mass", f"{g}/mass_source"])
    return []


_STRINGS = {"models/name", "models/source", "models/labels", "models/mesh_hash", "models/repairs"}
_INTEGERS = {"mesh/faces", "parts/faces", "views/features", "views/face_features", "bags/packed", "bags/sizes"}


def expected_kind(name: str) -> str:
    """The kind of values ("float", "integer", "bool" or "string") the layout gives array ``name``:
    a store whose metadata declare another type is damaged, whatever its bytes (float64 bits read as
    int64 would rank grasps on nonsense)."""
    group, _, leaf = name.rpartition("/")
    if name in _STRINGS or group == "rejected" or leaf in ("reason", "mass_source"):
        return "string"
    if name == "models/metric":
        return "bool"
    if (name in _INTEGERS or group.startswith("caps/") or leaf.endswith("offsets")
            or leaf in ("n_contacts", "candidates", "grasps_tried", "closures")):
        return "integer"
    protocol, _, key = leaf.partition("_")
    if protocol in DYNAMIC_PROTOCOLS and key in DYNAMIC_ARRAYS:
        kind = np.dtype(DYNAMIC_ARRAYS[key]).kind
        return {"b": "bool", "i": "integer", "O": "string"}.get(kind, "float")
    return "float"


def _kind_of(data_type: str) -> str:
    s = str(data_type)
    if s.startswith("float"):
        return "float"
    if s.startswith(("int", "uint")):
        return "integer"
    return {"bool": "bool", "string": "string", "str": "string", "StringDType()": "string",
            "variable_length_utf8": "string"}.get(s, s)


def complete_steps(root: StoreGroup) -> list[str]:
    """The finished steps: the fixed ones in order, then other hands' grasps and dynamics."""
    steps = root.attrs.get("steps", {})
    fixed = [s for s in ("objects", "views", "codebook", "grasps", "dynamics") if steps.get(s, {}).get("complete")]
    hands = sorted(s for s, v in steps.items() if s.partition(":")[0] in ("grasps", "dynamics") and ":" in s
                   and isinstance(v, dict) and v.get("complete"))
    return fixed + hands


def _hand_steps(steps: list[str], base: str) -> list[tuple[str, str]]:
    """(hand, group) of every finished ``base`` step ("grasps" or "dynamics") in ``steps``."""
    out = []
    for step in steps:
        b, _, hand = step.partition(":")
        if b == base:
            out.append((hand or DEFAULT_HAND, hand_group(base, hand or DEFAULT_HAND)))
    return out


class _Meta:
    """What the checks need of an array's metadata: shape, chunk shape, codec names, and how many
    chunks the store holds. A local store's ``zarr.json`` files are read directly (a tenth of the
    time of opening each array through zarr); any other store through zarr."""

    def __init__(self, name: str, shape: tuple, chunks: tuple, codecs: list[str], count, data_type: str = ""):
        self.name, self.shape, self.chunks, self.codecs, self._count = name, shape, chunks, codecs, count
        self.data_type = data_type
        self.ndim = len(shape)
        self.size = math.prod(shape)
        self.nchunks = math.prod(math.ceil(s / c) for s, c in zip(shape, chunks)) if self.size else 0

    def stored_chunks(self) -> int:
        return self._count() if self.nchunks else 0

    @classmethod
    def read(cls, root: StoreGroup, path: Path, name: str) -> _Meta:
        folder = path / name
        if isinstance(root.store, zarr.storage.LocalStore):
            try:
                doc = json.loads((folder / "zarr.json").read_text())
                if doc.get("node_type") != "array":
                    raise ValueError(f"node_type {doc.get('node_type')!r}")
                shape = tuple(int(x) for x in doc["shape"])
                chunks = tuple(int(x) for x in doc["chunk_grid"]["configuration"]["chunk_shape"])
                codecs = [c.get("name") for c in doc.get("codecs", [])]
                encoding = doc.get("chunk_key_encoding", {})
                data_type = doc["data_type"] if isinstance(doc["data_type"], str) else json.dumps(doc["data_type"])
            except (OSError, ValueError, KeyError, TypeError, AttributeError) as exc:
                raise damaged(path, f"array {name} is missing or its metadata unreadable", exc) from exc
            if encoding.get("name") == "default" and encoding.get("configuration", {}).get("separator", "/") == "/":
                def count() -> int:
                    return sum(len(files) for _, _, files in os.walk(folder / "c"))
                return cls(name, shape, chunks, codecs, count, data_type)
        arr = root[name]
        codecs = [c.get("name") for c in arr.metadata.to_dict().get("codecs", [])]
        return cls(name, tuple(arr.shape), tuple(arr.chunks), codecs, lambda: arr.nchunks_initialized,
                   str(arr.metadata.to_dict().get("data_type", arr.dtype)))


class _Checker:
    def __init__(self, root: StoreGroup, path: Path):
        self.root, self.path = root, path
        self.arrays: dict[str, _Meta] = {}
        self._seen_groups: set[str] = set()

    def fail(self, what: str) -> None:
        raise damaged(self.path, what)

    def open(self, name: str) -> _Meta:
        """``name``'s metadata, checked: its groups' metadata readable, its values of the kind the
        layout gives, checksummed, every chunk present."""
        self._groups(name)
        meta = _Meta.read(self.root, self.path, name)
        want = expected_kind(name)
        if _kind_of(meta.data_type) != want:
            self.fail(f"array {name} declares data type {meta.data_type!r} in its metadata, the layout wants {want} "
                      "values")
        if "crc32c" not in meta.codecs:
            self.fail(f"array {name} has no checksums (codecs {meta.codecs}): a store of an older format; rewrite "
                      "it with `python -m cgdb_mj.database upgrade STORE`")
        missing = meta.nchunks - meta.stored_chunks()
        if missing:
            self.fail(f"array {name} has {missing} of its {meta.nchunks} chunks missing (zarr would fill them "
                      "with zeros)")
        self.arrays[name] = meta
        return meta

    def _groups(self, name: str) -> None:
        """Every group above array ``name`` has readable group metadata (zarr would not read it
        when the array is opened by its path, but a reader listing the group would fail)."""
        parts = name.split("/")[:-1]
        for i in range(1, len(parts) + 1):
            group = "/".join(parts[:i])
            if group in self._seen_groups:
                continue
            try:
                if isinstance(self.root.store, zarr.storage.LocalStore):
                    doc = json.loads((self.path / group / "zarr.json").read_text())
                    if doc.get("node_type") != "group":
                        raise ValueError(f"node_type {doc.get('node_type')!r}")
                else:
                    dict(self.root[group].attrs)
            except (OSError, ValueError, KeyError, TypeError, AttributeError) as exc:
                raise damaged(self.path, f"group {group} has unreadable metadata (its zarr.json)", exc) from exc
            self._seen_groups.add(group)

    def shape(self, name: str, shape: tuple) -> None:
        """``name``'s shape must be ``shape`` (None: any length on that axis)."""
        got = self.arrays[name].shape
        if len(got) != len(shape) or any(s is not None and g != s for g, s in zip(got, shape)):
            want = "(" + ", ".join("*" if s is None else str(s) for s in shape) + ("," if len(shape) == 1 else "") + ")"
            self.fail(f"array {name} has shape {got}, the layout wants {want}")

    def length(self, name: str, shape: tuple | None = None) -> int:
        """``name``'s first axis: its number of rows (checked against ``shape`` first, when given),
        a failure for an array with no axis."""
        if shape is not None:
            self.shape(name, shape)
        got = self.arrays[name].shape if name in self.arrays else _Meta.read(self.root, self.path, name).shape
        if not got:
            self.fail(f"array {name} has shape (), the layout wants rows")
        return got[0]

    def offsets(self, name: str, rows: int | None, values: str | int) -> np.ndarray:
        """A CSR offsets array: ``rows + 1`` long, starts at 0, never decreases, ends at the
        length of ``values`` (an array name or a count)."""
        off = self.root[name][:]
        if rows is not None and off.shape != (rows + 1,):
            self.fail(f"offsets {name} has shape {off.shape}, the layout wants ({rows + 1},)")
        end = self.length(values) if isinstance(values, str) else values
        if len(off) == 0 or off[0] != 0:
            self.fail(f"offsets {name} do not start at 0")
        if np.any(np.diff(off) < 0):
            self.fail(f"offsets {name} decrease at row {int(np.argmax(np.diff(off) < 0))}")
        if off[-1] != end:
            what = f"the length of {values}" if isinstance(values, str) else "the count the layout gives"
            self.fail(f"offsets {name} end at {int(off[-1])}, not at {what} ({end})")
        return off


def check_layout(root: StoreGroup, path: Path, *, deep: bool = False) -> dict[str, np.ndarray]:
    """The cheap checks on open (module docstring): every array of every finished step exists with
    checksums and all its chunks, and shapes agree; the objects' offsets are read and checked (the
    views' and grasps' ones too when ``deep``, else on first use: `checked_offsets`). Returns the
    offsets arrays it read (name -> array) for the caller to keep."""
    c = _Checker(root, path)
    steps = complete_steps(root)
    for step in steps:
        for name in _step_arrays(step, root):
            c.open(name)
    out: dict[str, np.ndarray] = {}
    if "objects" not in steps:
        return out
    n = c.arrays["models/name"].shape[0] if c.arrays["models/name"].ndim == 1 else -1
    for k in ("name", "source", "labels", "metric", "unit_scale", "mesh_hash", "repairs"):
        c.shape("models/" + k, (n,))
    c.shape("mesh/vertices", (None, 3))
    c.shape("mesh/faces", (None, 3))
    out["mesh/vertex_offsets"] = c.offsets("mesh/vertex_offsets", n, "mesh/vertices")
    out["mesh/face_offsets"] = c.offsets("mesh/face_offsets", n, "mesh/faces")
    c.shape("parts/vertices", (None, 3))
    c.shape("parts/faces", (None, 3))
    c.shape("parts/model_offsets", (n + 1,))
    n_parts = c.length("parts/vertex_offsets") - 1
    out["parts/model_offsets"] = c.offsets("parts/model_offsets", n, n_parts)
    if np.any(np.diff(out["parts/model_offsets"]) == 0):
        c.fail("offsets parts/model_offsets give a model no convex part")
    out["parts/vertex_offsets"] = c.offsets("parts/vertex_offsets", n_parts, "parts/vertices")
    out["parts/face_offsets"] = c.offsets("parts/face_offsets", n_parts, "parts/faces")
    c.shape("scales/factors", (None,))
    s = c.arrays["scales/factors"].shape[0]
    for k, tail in (("approx_radius", ()), ("max_radius", ()), ("mass", ()), ("center_of_mass", (3,)),
                    ("inertia", (3, 3))):
        c.shape("scales/" + k, (n, s) + tail)
    r = c.arrays["rejected/name"].shape
    for k in ("source", "reason"):
        c.shape("rejected/" + k, r)
    if "views" in steps:
        c.shape("views/directions", (None, 3))
        v = c.arrays["views/directions"].shape[0]
        faces = root["views"].attrs.get("face_views")
        if not isinstance(faces, int) or faces < 1:
            c.fail(f"group views has face_views={faces!r} in its attrs, not a positive count")
        for prefix, per in (("", v), ("face_", faces)):
            c.shape(f"views/{prefix}features", (None, 128))
            c.shape(f"views/{prefix}feature_offsets", (n * per + 1,))
            if deep:
                out[f"views/{prefix}feature_offsets"] = c.offsets(f"views/{prefix}feature_offsets", n * per,
                                                                  f"views/{prefix}features")
    if "codebook" in steps:
        c.shape("codebook/words", (None, 128))
        w = math.ceil(c.arrays["codebook/words"].shape[0] / 64)
        v = c.arrays["views/directions"].shape[0] if "views/directions" in c.arrays else None
        c.shape("bags/packed", (n, v, w))
        c.shape("bags/sizes", (n, v))
        for name in [k for k in c.arrays if k.startswith("caps/") and k.endswith("/packed")]:
            c.shape(name, (n, None, w))
            c.shape(name[: -len("packed")] + "sizes", c.arrays[name].shape[:2])
    for hand, gg in _hand_steps(steps, "grasps"):

        n_dofs = 4 if hand == DEFAULT_HAND else root[gg].attrs.get("n_dofs")
        if not isinstance(n_dofs, int) or n_dofs < 1:
            c.fail(f"group {gg} has n_dofs={n_dofs!r} in its attrs, not a positive count")
        c.shape(f"{gg}/offsets", (n * s + 1,))
        g = c.length(f"{gg}/epsilon", (None,))
        for k, tail in grasp_arrays(n_dofs).items():
            c.shape(f"{gg}/{k}", (g,) + tail)
        if deep:
            out[f"{gg}/offsets"] = c.offsets(f"{gg}/offsets", n * s, f"{gg}/epsilon")
        for k in ("candidates", "grasps_tried", "closures"):
            c.shape(f"{gg}/{k}", (n, s))
        c.shape(f"{gg}/reason", (n * s,))
    for hand, dg in _hand_steps(steps, "dynamics"):

        eps = f"{hand_group('grasps', hand)}/epsilon"
        g = c.length(eps) if eps in c.arrays else None
        for k in (f"{p}_{k}" for p in DYNAMIC_PROTOCOLS for k in DYNAMIC_ARRAYS):
            c.shape(f"{dg}/{k}", (g,))
        c.shape(f"{dg}/mass", (n, s))
        c.shape(f"{dg}/mass_source", (n,))
    return out


def checked_offsets(root: StoreGroup, path: Path, name: str, values: str) -> np.ndarray:
    """The CSR offsets array ``name``, checked against its values array ``values`` (starts at 0,
    never decreases, ends at their length); its length was checked on open."""
    return _Checker(root, path).offsets(name, None, values)


def verify(root: StoreGroup, path: Path) -> dict:
    """The full check (module docstring): the layout, then every chunk of every array decoded
    (checksums) and the values checked. Returns a summary ({"arrays", "chunks", "bytes"});
    raises CgdbInputError at the first problem."""
    offsets = check_layout(root, path, deep=True)
    c = _Checker(root, path)
    values: dict[str, np.ndarray] = {}
    chunks = nbytes = 0
    for step in complete_steps(root):
        for name in _step_arrays(step, root):
            chunks += c.open(name).nchunks
            values[name] = root[name][...]
            nbytes += values[name].nbytes
    for name, a in values.items():
        if a.dtype.kind == "f" and not np.isfinite(a).all():
            c.fail(f"array {name} holds {int((~np.isfinite(a)).sum())} values that are not finite")
    if "models/name" in values:
        names = [str(x) for x in values["models/name"]]
        if any(not x for x in names) or len(set(names)) < len(names):
            c.fail("array models/name holds empty or repeated model names")
        for kind in ("mesh", "parts"):
            vo, fo = offsets[f"{kind}/vertex_offsets"], offsets[f"{kind}/face_offsets"]
            faces = values[f"{kind}/faces"]
            # Face indices are local to their model (mesh) or part: each must be < its vertex count.
            rows = np.repeat(np.arange(len(fo) - 1), np.diff(fo))
            counts = np.diff(vo)[rows]
            if faces.size and (faces.min() < 0 or np.any(faces.max(axis=1) >= counts)):
                c.fail(f"array {kind}/faces holds vertex indices outside their {kind[:-1] if kind == 'parts' else kind}")
            if np.any(np.diff(fo) == 0) or np.any(np.diff(vo) < 4):
                c.fail(f"array {kind}/faces or {kind}/vertices gives a {kind[:-1] if kind == 'parts' else kind} "
                       "fewer than 4 vertices or no face")
        for k in ("max_radius", "mass", "approx_radius"):
            if not (values[f"scales/{k}"] > 0).all():
                c.fail(f"array scales/{k} holds values that are not > 0")
        if not (values["scales/factors"] > 0).all():
            c.fail("array scales/factors holds values that are not > 0")
    if "bags/packed" in values:
        from cgdb_mj.descriptors import cardinality

        for name in [k for k in values if k.endswith("/packed")]:
            sizes = name[: -len("packed")] + "sizes"
            if not np.array_equal(cardinality(values[name]), values[sizes]):
                c.fail(f"array {sizes} disagrees with the bags of {name}")
    for _, gg in _hand_steps(complete_steps(root), "grasps"):
        eps = values[f"{gg}/epsilon"]
        if eps.size and not (eps > 0).all():
            c.fail(f"array {gg}/epsilon holds stored grasps that are not in form closure (ε <= 0)")
        counts = np.diff(offsets[f"{gg}/offsets"]).reshape(values[f"{gg}/closures"].shape)
        if np.any(counts > np.maximum(values[f"{gg}/closures"], 0)):
            c.fail(f"arrays {gg}/offsets and {gg}/closures disagree: more grasps stored than closures found")
    return {"arrays": len(values), "chunks": chunks, "bytes": int(nbytes)}


# ---------------------------------------------------------------------------------------------
# Rewriting a store of an older format.

def walk(group: zarr.Group, prefix: str = ""):
    """(name, member) of every group and array under ``group``, depth first, sorted."""
    for name, member in sorted(group.members(), key=lambda kv: kv[0]):
        yield prefix + name, member
        if isinstance(member, zarr.Group):
            yield from walk(member, prefix + name + "/")


def upgrade(path: Path | str) -> dict:
    """Rewrite the store at ``path`` in this format (checksummed, every chunk written): every
    array re-encoded with its values, chunks, dtype and attrs, every group's attrs kept, the root's
    ``format`` set to FORMAT. Written beside the store (``PATH.upgrade.tmp``), checked value for
    value against the old store, then swapped in (the old store kept as ``PATH.old`` until the
    swap is done). Returns {"arrays": n, "identical": True}."""
    path = Path(path)
    if not (path / "zarr.json").is_file():
        raise CgdbInputError(f"no cgdb_mj database at {path}")
    old = zarr.open_group(str(path), mode="r")
    if old.attrs.get("format") not in (FORMAT, *OLD_FORMATS):
        raise CgdbInputError(f"{path} is not a cgdb_mj store (format {old.attrs.get('format')!r})")
    tmp = path.with_name(path.name + ".upgrade.tmp")
    shutil.rmtree(tmp, ignore_errors=True)
    new = zarr.open_group(str(tmp), mode="w")
    new.attrs.update({**dict(old.attrs), "format": FORMAT})
    n = 0
    for name, member in walk(old):
        if isinstance(member, zarr.Group):
            new.require_group(name).attrs.update(dict(member.attrs))
            continue
        parent, _, leaf = name.rpartition("/")
        group = new.require_group(parent) if parent else new
        data = member[...]
        write_array(group, leaf, data, chunks=member.chunks)
        if member.attrs:
            group[leaf].attrs.update(dict(member.attrs))
        n += 1
    # Value for value: the rewritten store holds what the old one held.
    check = zarr.open_group(str(tmp), mode="r")
    for name, member in walk(old):
        other = check[name]
        if isinstance(member, zarr.Group):
            if dict(other.attrs) != dict(member.attrs) and name:
                raise CgdbInputError(f"upgrade of {path}: group {name}'s attrs differ after rewriting")
            continue
        a, b = member[...], other[...]
        if a.dtype != b.dtype and not (a.dtype.kind in "OUT" and b.dtype.kind in "OUT"):
            raise CgdbInputError(f"upgrade of {path}: array {name} changed dtype {a.dtype} -> {b.dtype}")
        if a.shape != b.shape or not np.array_equal(a, b):
            raise CgdbInputError(f"upgrade of {path}: array {name} differs after rewriting")
    backup = path.with_name(path.name + ".old")
    os.replace(path, backup)
    os.replace(tmp, path)
    shutil.rmtree(backup)
    return {"arrays": n, "identical": True}
