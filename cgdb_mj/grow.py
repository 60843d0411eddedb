"""Growing a store: a lab's own models added to a finished store, and models taken out again.

`add_models` builds the new models alone, with the store's own configuration, in a side store in
the store's work folder (``STORE.build/add/``): their objects, views and every hand's grasps (and
dynamics) that the store holds. That build is the ordinary one (`cgdb_mj.build.build`): parallel,
resumable, one bad model recorded and skipped. Their views are then encoded with the store's
codebook (bags, CapSets; the matching index is built from them on open) and every array of the
store grows by the new rows: the rows already there are not rewritten, so every chunk that held
old rows only keeps its bytes and checksum (the last, partly filled chunk of an array is written
again, its old rows unchanged). The append is resumable too: its start is recorded in the store's
attrs with every array's length, and a run that finds that record cuts the arrays back first.

`merge_store` appends every model of another finished store (a PSB store built apart, a shard
built on another machine) the same way, its per-model arrays taken as they are: nothing is computed
again but the bags of its views under the store's codebook.

`remove_models` writes the store again without some models, aside, then puts it in place;
`remove_hand` takes one hand's grasps and dynamics out (to build them again, after the hand changed),
or only its dynamics.

Names stay unique: a new model whose name the store (or an earlier source of the same build)
already has takes its source's prefix (``folder-mug``); one that still collides is an error, and
so is a model whose mesh the store already holds under another name.
"""

from __future__ import annotations

import hashlib
import json
import shutil
import time
from collections.abc import Iterable, Sequence
from dataclasses import replace
from pathlib import Path

import numpy as np
import zarr

from cgdb_mj.build import DEFAULT_MODEL_TIMEOUT, build, held_shares, provenance, work_dir
from cgdb_mj.collections import Collection, ModelSpec
from cgdb_mj.database import DEFAULT_HAND, Database
from cgdb_mj.errors import CgdbInputError
from cgdb_mj.hands.base import SEARCH_SETTINGS
from cgdb_mj.integrity import ARRAY_CONFIG, DYNAMIC_PROTOCOLS, csr_layout, hand_group, hand_step, walk, write_array

# Arrays every model shares, equal in a store and in its side store.
_SHARED = ("views/directions", "scales/factors")
# Written from the store's codebook for the new models, not taken from the side store.
_ENCODED = ("bags/", "caps/", "codebook/")


def unique_names(specs: Sequence[ModelSpec], taken: Sequence[str], what: str) -> tuple[ModelSpec, ...]:
    """``specs`` with every name that ``taken`` (or an earlier spec) already has prefixed by its
    source (``folder-mug``); CgdbInputError naming the models whose names still collide."""
    names = _unique(((s.name, s.source) for s in specs), taken, what)
    return tuple(s if n == s.name else replace(s, name=n) for s, n in zip(specs, names))


def _unique(models: Iterable[tuple[str, str]], taken: Sequence[str], what: str) -> list[str]:
    """The names of ``models`` (name, kind of source), each one ``taken`` (or an earlier model)
    already has prefixed by its source; CgdbInputError naming the models whose names still collide."""
    seen = set(taken)
    out, clash = [], []
    for name, source in models:
        if name in seen:
            if f"{source}-{name}" in seen:
                clash.append(name)
                continue
            name = f"{source}-{name}"
        seen.add(name)
        out.append(name)
    if clash:
        raise CgdbInputError(f"{len(clash)} model names of {what} collide with models already there and cannot be "
                             f"told apart by their source's prefix: {', '.join(clash[:5])}"
                             + ("..." if len(clash) > 5 else "") + "; rename them")
    return out


def combine(collections: Sequence[Collection]) -> Collection:
    """One collection of several sources, in order; later names that collide take their source's
    prefix (`unique_names`)."""
    if not collections:
        raise CgdbInputError("give at least one source")
    models: tuple[ModelSpec, ...] = ()
    for c in collections:
        models += unique_names(c.models, [m.name for m in models], f"source {c.name!r}")
    return Collection(" + ".join(c.name for c in collections), models,
                      tuple(m for c in collections for m in c.missing))


def add_models(store: str | Path, collection: Collection, *, workers: int | None = None, scheduler: str | None = None,
               progress: bool = True, model_timeout: float | None = DEFAULT_MODEL_TIMEOUT,
               command: Sequence[str] | None = None) -> dict:
    """Add the models of ``collection`` to the finished store ``store`` (module docstring): the
    steps the store has, for the new models only. Returns a summary (models added, rejected,
    seconds per stage)."""
    from cgdb_mj.views import viewpoints

    path = Path(store)
    if not (path / "zarr.json").is_file():
        Database(path)  # says what is missing
    root = zarr.open_group(str(path), mode="r+")
    _roll_back(root)
    db = Database(path)
    steps = db.steps
    for step in ("objects", "views", "codebook"):
        if not steps.get(step, {}).get("complete"):
            raise CgdbInputError(f"{path} has no finished {step} step: finish its build before adding models")
    directions = db.root["views/directions"][:]
    if directions.shape != viewpoints().shape or not np.allclose(directions, viewpoints()):
        raise CgdbInputError(f"{path} has another view geometry than this version's 60 viewpoints: rebuild it")
    specs = unique_names(collection.models, db.names, f"source {collection.name!r}")
    if not specs:
        raise CgdbInputError(f"source {collection.name!r} has no models to add")
    coll = Collection(collection.name, specs, collection.missing)
    key = hashlib.sha1(json.dumps([(s.name, s.source, s.labels, s.metric, s.path, s.params) for s in specs]).encode())
    side = work_dir(path) / "add" / f"{key.hexdigest()[:16]}.zarr"
    side.parent.mkdir(parents=True, exist_ok=True)
    run = {"workers": workers, "scheduler": scheduler, "progress": progress, "model_timeout": model_timeout,
           "command": command}
    seconds = {}
    t = time.perf_counter()
    build(coll, side, db.config, steps=("objects",), **run)
    seconds["objects"] = time.perf_counter() - t
    _check_not_held(db, Database(side))
    t = time.perf_counter()
    build(coll, side, db.config, steps=("views",), **run)
    seconds["views"] = time.perf_counter() - t
    for hand in db.hands:
        t = time.perf_counter()
        wanted = ("grasps", "dynamics") if db.has(hand_step("dynamics", hand)) else ("grasps",)
        build(coll, side, db.config, steps=wanted, hand=db.hand_source(hand), **run)
        seconds[f"grasps+dynamics:{hand}" if len(wanted) == 2 else f"grasps:{hand}"] = time.perf_counter() - t
    t = time.perf_counter()
    new = Database(side)
    summary = _append(root, db, new, [coll.name], provenance(command, run["model_timeout"]))
    seconds["append"] = time.perf_counter() - t
    shutil.rmtree(side)
    shutil.rmtree(work_dir(side), ignore_errors=True)
    return {**summary, "seconds": seconds}


# Settings that say how a mesh was made simulable or how a codebook was made, not what a model's
# rows mean: a store merged from another may differ in them (each addition records its own).
_OWN_SETTINGS = ("max_faces", "coacd", "n_words", "codebook_method", "codebook_descriptor")


def merge_store(store: str | Path, other: str | Path, *, command: Sequence[str] | None = None) -> dict:
    """Append every model of the finished store ``other`` to the finished store ``store``: its
    objects, views (their bags and CapSets encoded with ``store``'s codebook) and the grasps and
    dynamics of every hand ``store`` holds, which ``other`` must hold too, built the same way
    (other hands of ``other`` are left out). The two must agree on every setting that decides what a
    model's rows mean (scales, views, SIFT, the planner, the dynamics): a one-line error names the
    first that differs. A name ``store`` already has takes its model's source prefix (``psb-m101``);
    a model it already holds is an error (by mesh, or by name and kind of source where the mesh
    settings differ). Resumable like ``add_models``; returns its summary."""
    path, other_path = Path(store), Path(other)
    if path.resolve() == other_path.resolve():
        raise CgdbInputError(f"cannot merge {path} into itself")
    for p in (path, other_path):
        if not (p / "zarr.json").is_file():
            Database(p)  # says what is missing
    root = zarr.open_group(str(path), mode="r+")
    _roll_back(root)
    db, new = Database(path), Database(other_path)
    for d, steps in ((db, ("objects", "views", "codebook")), (new, ("objects", "views"))):
        for step in steps:
            if not d.steps.get(step, {}).get("complete"):
                raise CgdbInputError(f"{d.path} has no finished {step} step: finish its build before merging")
    ours, theirs = db.config.to_dict(), new.config.to_dict()
    differ = _differences({k: v for k, v in ours.items() if k not in _OWN_SETTINGS},
                          {k: v for k, v in theirs.items() if k not in _OWN_SETTINGS}, theirs="in the other")
    if differ:
        raise CgdbInputError(f"{other_path} was built with another configuration than {path}: {differ[0]}")
    for hand in db.hands:
        for step in ("grasps", "dynamics") if db.has(hand_step("dynamics", hand)) else ("grasps",):
            key = hand_step(step, hand)
            if not new.steps.get(key, {}).get("complete"):
                raise CgdbInputError(f"{other_path} has no finished {key} step, which {path} holds: "
                                     f"build it with --hand {hand} --steps {step}, or remove the hand from {path}")
    own = {k: v for k, v in theirs.items() if k in _OWN_SETTINGS and v != ours[k]}
    if "max_faces" in own or "coacd" in own:
        # Mesh hashes cover the mesh as made simulable: with other settings the same model hashes
        # apart, so its name and kind of source are what tell it.
        held = set(zip(db.names, db.sources))
        again = [n for n, src in zip(new.names, new.sources) if (n, src) in held]
        if again:
            raise CgdbInputError(f"{path} already holds {len(again)} models of {other_path} by name and source "
                                 f"({', '.join(again[:5])}), built with other mesh settings: remove them from one store")
    _check_not_held(db, new)
    names = _unique(zip(new.names, new.sources), db.names, f"store {other_path}")
    # What built the merged models (and what grew their store before) goes with them.
    wrote_by = {**provenance(command, None), "from_store": str(other_path.resolve()), "own_settings": own,
                "from_store_provenance": new.provenance, "from_store_additions": new.root.attrs.get("additions", [])}
    return _append(root, db, new, new.source_names, wrote_by, names=names)


def _check_not_held(db: Database, new: Database) -> None:
    held = {h: n for n, h in zip(db.names, db.root["models/mesh_hash"][:])}
    again = [(n, held[h]) for n, h in zip(new.names, new.root["models/mesh_hash"][:]) if h in held]
    if again:
        raise CgdbInputError(f"{db.path} already holds the mesh of {len(again)} new models under another name: "
                             + ", ".join(f"{n} (as {o})" for n, o in again[:5]) + "; leave them out")


def _lengths(root: zarr.Group) -> dict[str, int]:
    return {name: int(a.shape[0]) for name, a in walk(root) if isinstance(a, zarr.Array) and a.ndim}


def _roll_back(root: zarr.Group) -> None:
    """Cut every array back to the lengths recorded when an append began, if one did not finish."""
    pending = root.attrs.get("adding")
    if not pending:
        return
    for name, n in pending["lengths"].items():
        a = root[name]
        if a.shape[0] != n:
            a.resize((n,) + a.shape[1:])
    attrs = dict(root.attrs)
    attrs.pop("adding")
    root.attrs.put(attrs)


def _offsets_base(name: str, lengths: dict[str, int], layout: dict) -> int | None:
    """What the CSR offsets array ``name`` counts, before the append: the length of its values
    (the parts, for the parts' model offsets); None when ``name`` is no offsets array."""
    if name not in layout:
        return None
    values, _ = layout[name]
    return lengths[values[0]] if values else lengths["parts/vertex_offsets"] - 1


def _append(root: zarr.Group, db: Database, new: Database, sources: list[str], wrote_by: dict,
            names: Sequence[str] | None = None) -> dict:
    """Every model of ``new`` appended to ``root`` (store ``db``), named ``names`` when given."""
    from cgdb_mj.descriptors import caps, cardinality, pack_bags

    lengths = _lengths(root)
    side = zarr.open_group(str(new.path), mode="r")
    side_arrays = {name: a for name, a in walk(side) if isinstance(a, zarr.Array)}
    for name in lengths:
        if name.startswith(_ENCODED) or name in _SHARED:
            continue
        if name not in side_arrays:
            raise CgdbInputError(f"the new models ({new.path}) have no {name}, which the store holds")
    for name in _SHARED:
        if not np.array_equal(root[name][:], side_arrays[name][:]):
            raise CgdbInputError(f"the new models' {name} differ from the store's: they were built with another "
                                 "configuration")
    for hand in db.hands:
        for setting in ("hand_sha1", *SEARCH_SETTINGS):
            a, b = (d.steps[hand_step("grasps", hand)].get(setting) for d in (db, new))
            if a != b:
                raise CgdbInputError(f"the new models' grasps of {hand!r} were planned with another hand than the "
                                     f"store's ({setting}: {a!r} in the store, {b!r} now): build the store's "
                                     f"{hand} grasps again (`database remove --hand {hand}`, then `build --hand {hand}`)")
        g = hand_group("dynamics", hand)
        if g in root:
            differ = _differences(dict(root[g].attrs), dict(side[g].attrs))
            if differ:
                raise CgdbInputError(f"the new models' dynamics of {hand} ran with another configuration than the "
                                     f"store's ({'; '.join(differ[:3])})")
    codebook = db.codebook()
    packed = np.stack([pack_bags(codebook.bags(*new.view_features(i))) for i in range(len(new))])
    directions = root["views/directions"][:]
    rows = {"bags/packed": packed, "bags/sizes": cardinality(packed).astype(np.int32)}
    for i, omega in enumerate(root["caps"].attrs["omegas"]):
        capsets = caps(packed, directions, omega)
        rows[f"caps/{i}/packed"], rows[f"caps/{i}/sizes"] = capsets, cardinality(capsets).astype(np.int32)
    layout = csr_layout(db.hands)
    for name in lengths:
        if name in _SHARED or name.startswith("codebook/") or name in rows:
            continue
        data = side_arrays[name][:]
        base = _offsets_base(name, lengths, layout)
        rows[name] = data[1:] + base if base is not None else data
    failed = new.steps["views"].get("failed", {})
    if names is not None:
        rows["models/name"] = np.asarray(names, dtype=object)
        renamed = dict(zip(new.names, names))
        failed = {renamed.get(k, k): v for k, v in failed.items()}
    source = " + ".join(sources)

    root.attrs["adding"] = {"source": source, "lengths": lengths}  # from here on, a kill is rolled back
    for name, data in rows.items():
        a = root[name].with_config(ARRAY_CONFIG)  # every chunk written, as write_array does
        n = a.shape[0]
        a.resize((n + len(data),) + a.shape[1:])
        if len(data):
            a[n:] = data.astype(object) if a.dtype.kind == "T" else data
    attrs = dict(root.attrs)
    attrs.pop("adding")
    n_old, n_new = len(db), len(new)
    attrs["steps"] = _grown_steps(root, attrs["steps"], db, failed={**attrs["steps"]["views"].get("failed", {}),
                                                                  **failed},
                                  missing=new.steps["objects"].get("missing_from_source", 0))
    attrs["sources"] = db.source_names + list(sources)
    attrs["collection"] = " + ".join(attrs["sources"])
    names = "\n".join(str(x) for x in root["models/name"][:]).encode()
    attrs["models_sha1"] = hashlib.sha1(names).hexdigest()
    attrs["specs_sha1"] = hashlib.sha1((attrs.get("specs_sha1", "") + new.root.attrs["specs_sha1"]).encode()).hexdigest()
    attrs["additions"] = list(attrs.get("additions", [])) + [{"source": source, "models": n_new, **wrote_by}]
    root.attrs.put(attrs)
    return {"store": str(db.path), "source": source, "models_before": n_old, "models_added": n_new,
            "rejected": int(new.root["rejected/name"].shape[0]), "models": n_old + n_new}


def _differences(a: dict, b: dict, prefix: str = "", theirs: str = "now") -> list[str]:
    """The settings two recorded configurations both have and give different values. A setting
    only one of them records is not a difference: a store's dynamics recorded before a setting
    existed (or before it moved to the hand, as the Barrett's motors did) ran as today's default
    does, which the replay of the default database's sweep checks."""
    out = []
    for key in sorted(set(a) & set(b)):
        if isinstance(a[key], dict) and isinstance(b[key], dict):
            out += _differences(a[key], b[key], f"{prefix}{key}.", theirs)
        elif a[key] != b[key]:
            out.append(f"{prefix}{key}: {a[key]!r} in the store, {b[key]!r} {theirs}")
    return out


def _grown_steps(root: zarr.Group, steps: dict, db: Database, *, failed: dict, missing: int) -> dict:
    """The steps' summaries recomputed over the grown (or shrunk) store: ``failed`` the models
    whose views failed, ``missing`` more models listed by a source but absent on disk."""
    out = json.loads(json.dumps(steps))
    n = int(root["models/name"].shape[0])
    out["objects"].update(models=n, rejected=int(root["rejected/name"].shape[0]),
                          missing_from_source=out["objects"].get("missing_from_source", 0) + missing)
    views = root["views/features"].shape[0] / max(1, root["views/directions"].shape[0] * n)
    out["views"].update(models=n, failed=failed, features_per_view=views)
    minimum = db.config.planner.min_wanted
    for hand in db.hands:
        counts = np.diff(root[f"{hand_group('grasps', hand)}/offsets"][:])
        out[hand_step("grasps", hand)].update(model_scales=len(counts), grasps=int(counts.sum()),
                                              share_with_5=float(np.mean(counts >= minimum)))
        # The build's count of closures its held check refused is not kept per model: no longer true.
        out[hand_step("grasps", hand)].pop("refused_by_held_check", None)
        step = hand_step("dynamics", hand)
        if step in out:
            g = root[hand_group("dynamics", hand)]
            summary = {"grasps": int(counts.sum()),
                       "published_masses": sum(str(x) == "ycb_published" for x in g["mass_source"][:])}
            for p in DYNAMIC_PROTOCOLS:
                summary[p] = held_shares(g[f"{p}_held"][:], g[f"{p}_directions"][:])
            out[step].update(summary)
    return out


def remove_models(store: str | Path, names: Sequence[str]) -> dict:
    """The store ``store`` written again without the models ``names`` (written aside as
    ``STORE.build/removing.zarr``, then put in place of the store): every other model's data
    unchanged, the steps' summaries recomputed."""
    path = Path(store)
    db = Database(path)
    unknown = [n for n in names if n not in db.names]
    if unknown:
        raise CgdbInputError(f"{path} has no models {', '.join(map(repr, unknown[:5]))}")
    if not names:
        raise CgdbInputError("give the names of the models to remove")
    drop = set(names)
    keep = np.array([name not in drop for name in db.names])
    if not keep.any():
        raise CgdbInputError(f"removing {len(drop)} models would leave {path} empty")
    root = zarr.open_group(str(path), mode="r")
    aside = work_dir(path) / "removing.zarr"
    shutil.rmtree(aside, ignore_errors=True)
    out = zarr.open_group(str(aside), mode="w")
    n, s = len(db), len(db.scales)
    arrays = {name: a for name, a in walk(root) if isinstance(a, zarr.Array)}
    layout = {o: v for o, v in csr_layout(db.hands).items() if o in arrays}
    offsets = {o: arrays[o][:] for o in layout}
    views = arrays["views/directions"].shape[0] if "views/directions" in arrays else 0
    face_views = root["views"].attrs.get("face_views", 0) if "views" in root else 0
    # Which rows of each kind stay: those of the kept models.
    kept = {"model": keep, "model-scale": np.repeat(keep, s), "model-view": np.repeat(keep, views),
            "model-face-view": np.repeat(keep, face_views), "part": np.repeat(keep, np.diff(offsets["parts/model_offsets"]))}
    indexed_by = {v: o for o, (values, _) in layout.items() for v in values}
    for name, a in arrays.items():
        data = a[:]
        if name in layout:
            data = np.concatenate([[0], np.cumsum(np.diff(data)[kept[layout[name][1]]])]).astype(data.dtype)
        elif name in indexed_by:
            o = indexed_by[name]
            data = data[np.repeat(kept[layout[o][1]], np.diff(offsets[o]))]
        elif name in _SHARED or name.startswith(("codebook/", "rejected/")) or a.ndim == 0:
            pass
        elif a.shape[0] == n:
            data = data[keep]
        elif a.shape[0] == n * s:
            data = data[kept["model-scale"]]
        else:
            raise CgdbInputError(f"cannot tell which models' rows {name} {a.shape} holds: not removed")
        group, _, leaf = name.rpartition("/")
        g = out.require_group(group) if group else out
        write_array(g, leaf, data.astype(object) if data.dtype.kind == "T" else data)
    for name, member in walk(root):
        if isinstance(member, zarr.Group):
            out.require_group(name).attrs.update(dict(member.attrs))
    attrs = dict(root.attrs)
    attrs["models_sha1"] = hashlib.sha1("\n".join(n for n in db.names if n not in drop).encode()).hexdigest()
    attrs["removed"] = list(attrs.get("removed", [])) + sorted(drop)
    out.attrs.update(attrs)
    failed = {k: v for k, v in attrs["steps"].get("views", {}).get("failed", {}).items() if k not in drop}
    out.attrs["steps"] = _grown_steps(out, attrs["steps"], Database(aside), failed=failed, missing=0)
    old = path.with_name(path.name + ".removed-old")
    path.rename(old)
    aside.rename(path)
    shutil.rmtree(old)
    return {"store": str(path), "removed": sorted(drop), "models": int(keep.sum())}


def remove_hand(store: str | Path, hand: str, dynamics_only: bool = False) -> dict:
    """The store ``store`` without the grasps and dynamics of ``hand`` (a stored hand's name, not
    the Barrett's: its grasps are the store's own), so that ``build --hand NAME --steps
    grasps,dynamics`` builds them again; every other array unchanged. With ``dynamics_only``, only
    ``hand``'s dynamics (an optional step, the Barrett's too: e.g. to merge a store built without
    them). The steps' records go first, so that a kill in between leaves a store that no longer
    claims them."""
    path = Path(store)
    db = Database(path)
    if hand not in db.hands:
        raise CgdbInputError(f"{path} holds no grasps of a hand {hand!r} (it holds {', '.join(db.hands)})")
    if dynamics_only and not db.has(hand_step("dynamics", hand)):
        raise CgdbInputError(f"{path} holds no dynamics of {hand}")
    if hand == DEFAULT_HAND and not dynamics_only:
        raise CgdbInputError(f"the Barrett's grasps are {path}'s own and cannot be removed: build another store")
    root = zarr.open_group(str(path), mode="a")
    names = ("dynamics",) if dynamics_only else ("grasps", "dynamics")
    steps = tuple(hand_step(step, hand) for step in names)
    for key in ("steps", "provenance"):
        root.attrs[key] = {k: v for k, v in root.attrs.get(key, {}).items() if k not in steps}
    for step in names:
        group = hand_group(step, hand)
        if group in root:
            del root[group]
        shutil.rmtree(work_dir(path) / "staging" / hand_step(step, hand), ignore_errors=True)
    return {"store": str(path), "removed_hand": hand, "removed_steps": list(steps), "hands": list(Database(path).hands)}
