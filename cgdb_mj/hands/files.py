"""A lab's own hand from files: its MJCF or URDF and a short TOML description of what the file
does not say (the palm frame, the closing DOFs, the motors), read into a `HandDescription`.

Every key is a field of `HandDescription` (``name``, ``file`` relative to the description,
``root_body`` and ``[[dofs]]`` required); ``[motor]`` holds `MotorSpec`'s fields and each
``[[dofs]]`` table `DofSpec`'s. docs/hands.md gives a whole example. ``hands.load("path/to/
hand.toml")`` builds the hand, and every command's ``--hand`` takes the same path, so a store
holds the lab's hand's grasps beside the shipped hands'.
"""

from __future__ import annotations

import dataclasses
import hashlib
import math
import re
import tomllib
from pathlib import Path

from cgdb_mj.errors import CgdbInputError
from cgdb_mj.hands.mjcf import DofSpec, HandDescription, MotorSpec

SUFFIX = ".toml"
_NAME = re.compile(r"[A-Za-z0-9_-]+")

_REQUIRED = ("name", "file", "root_body", "dofs")
_VECTORS = {"palm_pos": 3, "approach": 3, "closing_axis": 3}
_NUMBERS = ("pregrasp_closure", "closing_step", "closing_tolerance", "min_closing_step", "clearance", "max_part_width")


def is_description(spec: str | Path) -> bool:
    """Whether ``spec`` names a hand description file (ends in .toml) rather than a shipped hand."""
    return str(spec).endswith(SUFFIX)


def description_digest(path: str | Path) -> str:
    """SHA-1 of a description file and of the MJCF or URDF it names (not the meshes): what a
    store records with the grasps built from it, to notice an edit since."""
    path = Path(path)
    digest = hashlib.sha1(path.read_bytes())
    digest.update(Path(read_description(path).file).read_bytes())
    return digest.hexdigest()


def read_description(path: str | Path) -> HandDescription:
    """The `HandDescription` in the TOML file ``path`` (see the module docstring), its ``file``
    resolved against the description's folder; CgdbInputError naming the first problem."""
    path = Path(path)
    if not path.is_file():
        raise CgdbInputError(f"hand description {path} does not exist")
    try:
        doc = tomllib.loads(path.read_text())
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise CgdbInputError(f"hand description {path} is not valid TOML: {exc}") from exc
    except OSError as exc:
        raise CgdbInputError(f"hand description {path} cannot be read: {exc}") from exc

    def fail(what: str) -> CgdbInputError:
        return CgdbInputError(f"hand description {path}: {what}")

    fields = {f.name for f in dataclasses.fields(HandDescription)}
    unknown = sorted(set(doc) - fields)
    if unknown:
        raise fail(f"unknown key {unknown[0]!r} (the keys are HandDescription's: {', '.join(sorted(fields))})")
    missing = [k for k in _REQUIRED if k not in doc]
    if missing:
        raise fail(f"no {missing[0]!r} (required: {', '.join(_REQUIRED)})")
    for key in ("name", "file", "root_body", "palm_site", "search", "dof_unit"):
        if key in doc and not (isinstance(doc[key], str) and doc[key]):
            raise fail(f"{key} = {doc[key]!r}: give a non-empty string")
    if not _NAME.fullmatch(doc["name"]):
        raise fail(f"name = {doc['name']!r}: use letters, digits, _ and - only (it names the hand's group in a store)")
    for key, n in _VECTORS.items():
        if key in doc:
            doc[key] = _numbers(doc[key], n, key, fail)
    for key in _NUMBERS:
        if key in doc:
            if not _is_number(doc[key]):
                raise fail(f"{key} = {doc[key]!r}: give a finite number")
            doc[key] = float(doc[key])
    if "max_mesh_faces" in doc and not (type(doc["max_mesh_faces"]) is int and doc["max_mesh_faces"] > 0):
        raise fail(f"max_mesh_faces = {doc['max_mesh_faces']!r}: give a positive whole number")
    if not isinstance(doc["dofs"], list) or not doc["dofs"] or not all(isinstance(d, dict) for d in doc["dofs"]):
        raise fail("dofs must be one or more [[dofs]] tables")
    doc["dofs"] = tuple(_table(DofSpec, d, f"[[dofs]] {i + 1}", fail) for i, d in enumerate(doc["dofs"]))
    if "motor" in doc:
        if not isinstance(doc["motor"], dict):
            raise fail("motor must be a [motor] table")
        doc["motor"] = _table(MotorSpec, doc["motor"], "[motor]", fail)
    if "eigengrasps" in doc:
        rows = doc["eigengrasps"]
        if not isinstance(rows, list) or not rows:
            raise fail("eigengrasps must be a list of rows, one number per DOF")
        doc["eigengrasps"] = tuple(_numbers(r, len(doc["dofs"]), "eigengrasps row", fail) for r in rows)
    if "posture_ranges" in doc:
        doc["posture_ranges"] = _numbers(doc["posture_ranges"], len(doc.get("eigengrasps") or (0,)), "posture_ranges", fail)
    doc["file"] = (path.parent / doc["file"]).resolve()
    return HandDescription(**doc)


def _table(cls, values: dict, where: str, fail):
    fields = {f.name for f in dataclasses.fields(cls)}
    unknown = sorted(set(values) - fields)
    if unknown:
        raise fail(f"{where}: unknown key {unknown[0]!r} (the keys are {cls.__name__}'s: {', '.join(sorted(fields))})")
    args = dict(values)
    for key in ("joints", "gains", "offsets"):
        if key in args and not isinstance(args[key], list):
            raise fail(f"{where}: {key} must be a list")
    for key in ("gains", "offsets"):
        if key in args:
            args[key] = _numbers(args[key], len(args[key]), f"{where}: {key}", fail)
    if "joints" in args:
        args["joints"] = tuple(args["joints"])
    # Not-finite uppers go on to DofSpec, which names them.
    if "upper" in args and (isinstance(args["upper"], bool) or not isinstance(args["upper"], (int, float))):
        raise fail(f"{where}: upper = {args['upper']!r}: give a number")
    for key in ("closes", "backdrivable"):
        if key in args and not isinstance(args[key], bool):
            raise fail(f"{where}: {key} = {args[key]!r}: give true or false")
    if "joints" in args and not all(isinstance(j, str) and j for j in args["joints"]):
        raise fail(f"{where}: joints = {list(args['joints'])!r}: give the file's joint names")
    if "name" in args and not (isinstance(args["name"], str) and args["name"]):
        raise fail(f"{where}: name = {args['name']!r}: give a non-empty string")
    try:
        return cls(**args)
    except TypeError as exc:  # a required key missing
        raise fail(f"{where}: {exc}") from exc


def _is_number(v) -> bool:
    """A finite int or float, not a bool (TOML's true is Python's True, an int)."""
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)


def _numbers(values, n: int, key: str, fail) -> tuple[float, ...]:
    ok = isinstance(values, list) and len(values) == n and all(_is_number(v) for v in values)
    if not ok:
        raise fail(f"{key} = {values!r}: give {n} finite number{'s' if n > 1 else ''}")
    return tuple(float(v) for v in values)
