"""Build a database store from a model collection, in parallel and resumably.

    python -m cgdb_mj.build --source psb:PATH[:split] | ycb[:graspable] | folder:PATH | primitives[:N[:SEED]]
                            [--source ...] --out STORE.zarr [--workers N | --scheduler ADDRESS] [--every K] [--limit N]
    python -m cgdb_mj.build --add SOURCE --out STORE.zarr       (models added to a finished store: cgdb_mj.grow)

Workers (a local process pool, or a Dask distributed cluster with ``--scheduler``) compute one
model each; this process is the one writer. Each finished model is first written to
``STORE.build/staging/<step>/`` as its own file (atomically: written aside, then renamed), so a build
killed at any point loses nothing finished and, started again, computes only what is missing.
When every model of a step is staged, the step is compacted into the store's CSR arrays in
collection order, its summary is recorded in the store's attrs, and the staging files go. The
store is therefore the same whether the build ran once or was killed and resumed, and whatever
order workers finished in. A model that cannot be made simulable is recorded with its reason;
it never stops the batch, and neither does a worker dying on one (only that model is rejected,
:func:`run_step`).
"""

from __future__ import annotations

import argparse
import hashlib
import json
import logging
import os
import shutil
import signal
import sys
import threading
import time
from collections.abc import Callable, Iterable, Sequence
from pathlib import Path

import numpy as np
import trimesh
import zarr
from tqdm import tqdm

from cgdb_mj.cache import save_npz_atomic
from cgdb_mj.collections import Collection, ModelSpec, parse_source
from cgdb_mj.database import (
    DEFAULT_HAND,
    FORMAT,
    OLD_FORMATS,
    BuildConfig,
    Database,
    grasp_arrays,
    hand_step,
    write_bags,
    write_codebook,
    write_dynamics,
    write_grasps,
    write_objects,
    write_views,
)
from cgdb_mj.errors import CgdbInputError
from cgdb_mj.grasping import GraspResult
from cgdb_mj.hands.base import SEARCH_SETTINGS, Hand
from cgdb_mj.objects import ObjectModel, repair_mesh
from cgdb_mj.parallel import available_cores, isolate_crashes, run_tasks
from cgdb_mj.planner import HELD_CHECKS, PlannerConfig, raised_search
from cgdb_mj.scales import approximate_radius, unit_scale

log = logging.getLogger(__name__)

DEFAULT_MODEL_TIMEOUT = 1800.0
"""Seconds one model may take in one step (its coacd, its views, its planning at one scale)
before its worker is killed and the model rejected (``--model-timeout``): 30 minutes, against
the seconds to a minute or two a YCB or PSB model takes."""
LARGE_STORE = 300
"""From this many models on, the command line's default codebook is 8000 k-means words instead
of the paper's 1500 of affinity propagation (`default_codebook`)."""

WORK_MARKER = ".cgdb_mj-build"
"""The file that marks ``STORE.build/`` as a build's own work folder: only such a folder is ever
removed or written into."""

def work_dir(store: Path) -> Path:
    """``STORE.build/`` beside the store: staged results and the build log (``log.jsonl``: per
    model, its status, convex parts and seconds per stage), kept out of the zarr hierarchy."""
    return store.with_name(store.name + ".build")


def simulable_object(spec: ModelSpec, config: BuildConfig, seconds: dict[str, float] | None = None
                     ) -> tuple[ObjectModel, float, tuple[str, ...]]:
    """One model made simulable as the build makes it (decimated to ``config.max_faces``, repaired,
    brought to size, decomposed by coacd): (the object at scale 1.0, the unit scale applied, the
    repairs made). ``seconds`` gets the time per stage (load, repair, coacd, mass)."""
    seconds = {} if seconds is None else seconds
    t = time.perf_counter()
    mesh = spec.load_mesh()
    seconds["load"] = time.perf_counter() - t
    t = time.perf_counter()
    if config.max_faces is not None and len(mesh.faces) > config.max_faces:
        mesh = decimate(mesh, config.max_faces)
    repaired, repairs = repair_mesh(mesh, spec.name)
    factor = unit_scale(repaired, spec.metric, config.reference_radius)
    repaired.apply_scale(factor)
    seconds["repair"] = time.perf_counter() - t
    timings: dict[str, float] = {}
    # The build's workers have their own per-model time limit: coacd runs in them.
    obj = ObjectModel.from_mesh(repaired, spec.name, density=config.density, coacd_params=config.coacd, timings=timings,
                                coacd_time_limit=None)
    seconds["repair"] += timings["repair"]
    seconds["coacd"] = timings["coacd"]
    seconds["mass"] = timings["mass"]
    return obj, factor, repairs


def build_object(spec: ModelSpec, config: BuildConfig) -> dict:
    """One model made simulable at every scale (runs in a worker): a record of plain arrays, or
    ``{"status": "rejected", "reason": ...}``. ``seconds`` holds the time per stage."""
    seconds: dict[str, float] = {}
    base = {"name": spec.name, "source": spec.source, "seconds": seconds}
    try:
        obj, factor, repairs = simulable_object(spec, config, seconds)
        t = time.perf_counter()
        scaled = [obj.scaled(s) for s in config.scales]
        seconds["mass"] += time.perf_counter() - t
    except CgdbInputError as exc:
        return {**base, "status": "rejected", "reason": str(exc)}
    return {
        **base,
        "status": "ok",
        "labels": ";".join(spec.labels),
        "metric": spec.metric,
        "unit_scale": factor,
        "mesh_hash": obj.mesh_hash,
        "repairs": "; ".join(repairs + tuple(r for r in obj.repairs if r not in repairs)),
        "mesh_vertices": np.asarray(obj.mesh.vertices, np.float32),
        "mesh_faces": np.asarray(obj.mesh.faces, np.int32),
        "part_vertices": np.concatenate([v for v, _ in obj.parts]),
        "part_faces": np.concatenate([f for _, f in obj.parts]).astype(np.int32),
        "part_vertex_counts": np.array([len(v) for v, _ in obj.parts]),
        "part_face_counts": np.array([len(f) for _, f in obj.parts]),
        "scales": np.array(config.scales),
        "approx_radius": np.array([approximate_radius(o.mesh) for o in scaled]),
        "max_radius": np.array([o.max_radius for o in scaled]),
        "mass": np.array([o.mass for o in scaled]),
        "center_of_mass": np.array([o.center_of_mass for o in scaled]),
        "inertia": np.array([o.inertia for o in scaled]),
    }


def decimate(mesh: trimesh.Trimesh, max_faces: int) -> trimesh.Trimesh:
    """``mesh`` with at most ``max_faces`` faces (quadric decimation), shape kept."""
    return mesh.simplify_quadric_decimation(face_count=max_faces)


def view_features(store: str, name: str, config: BuildConfig) -> dict:
    """SIFT features of a model's 60 views and of its 6 bounding-box-face views (runs in a worker)."""
    from cgdb_mj.features import object_features
    from cgdb_mj.views import face_directions

    t = time.perf_counter()
    obj = Database(store).object_model(name, 1.0)
    desc, offsets = object_features(obj, config.views, config.sift)
    face_desc, face_offsets = object_features(obj, config.views, config.sift, directions=face_directions(obj.mesh))
    return {"name": name, "status": "ok", "seconds": {"features": time.perf_counter() - t}, "descriptors": np.asarray(desc, np.uint8),
            "offsets": np.asarray(offsets), "face_descriptors": np.asarray(face_desc, np.uint8),
            "face_offsets": np.asarray(face_offsets)}


def plan_model(store: str, name: str, scale: float, config: BuildConfig, hand: str = DEFAULT_HAND,
               max_checks: int = HELD_CHECKS) -> dict:
    """The planner's grasps of ``hand`` for one model at one scale (runs in a worker); for a hand
    whose grasps must hold (`Hand.grasps_must_hold`), only those `held_check` passes, at most
    ``max_checks`` of them checked (or the hand's `Hand.held_checks`, where more)."""
    from cgdb_mj.hands import load as load_hand
    from cgdb_mj.planner import plan_grasps

    t = time.perf_counter()
    hand = load_hand(hand)
    obj = Database(store).object_model(name, scale)
    keep = held_check(hand, _with_dynamic_mass(obj, name, scale)[0], config.planner.mu) if hand.grasps_must_hold else None
    planned = plan_grasps(hand, obj, config.planner, keep=keep, max_checks=max_checks)
    record = {"name": name, "status": "ok", "seconds": {"plan": time.perf_counter() - t},
              "reason": planned.reason, "candidates": planned.candidates,
              "grasps_tried": planned.grasps_tried, "closures": planned.closures, "refused": planned.refused}
    for key in ("T_object_palm", "pregrasp_dofs", "dofs", "standoff", "epsilon", "volume", "n_contacts"):
        record[key] = np.asarray(getattr(planned, key))
    return record


def held_check(hand: Hand, obj: ObjectModel, mu: float) -> Callable[[GraspResult], bool]:
    """The planner's ``keep`` check for a hand whose stored grasps must hold: a closed grasp passes
    when the dynamic analysis's squeeze protocol, as the dynamics step runs it (``obj`` with its
    dynamic mass, `_with_dynamic_mass`; the planner's ``mu``), holds it, so that every grasp stored
    holds there too."""
    from cgdb_mj.dynamics import dynamic_grasp

    def keep(closed: GraspResult) -> bool:
        # From the pre-grasp, not from ``closed``: the dynamics step closes the stored pre-grasp again.
        return dynamic_grasp(hand, obj, closed.T_object_palm, closed.pregrasp_dofs, protocol="squeeze", mu=mu).held

    return keep


def _with_dynamic_mass(obj: ObjectModel, name: str, scale: float) -> tuple[ObjectModel, float, str]:
    """Model ``name``'s ``obj`` at ``scale`` with the mass dynamic analysis gives it
    (`masses.dynamic_mass`), that mass (kg) and its source."""
    from cgdb_mj.masses import dynamic_mass, with_mass

    mass, source = dynamic_mass(name, scale, obj.mass)
    return with_mass(obj, mass), mass, source


def dynamics_model(store: str, name: str, scale: float, config: BuildConfig, hand: str = DEFAULT_HAND) -> dict:
    """The dynamic analysis (both protocols, with the disturbance test) of one model's stored
    grasps of ``hand`` at one scale (runs in a worker), with the object's mass from cgdb_mj.masses
    and the planner's μ, so that the dynamic and the stored static analysis share one friction."""
    from cgdb_mj.dynamics import dynamic_grasp
    from cgdb_mj.hands import load as load_hand

    t = time.perf_counter()
    db = Database(store)
    obj, mass, source = _with_dynamic_mass(db.object_model(name, scale), name, scale)
    hand = load_hand(hand)
    g = db.grasps(name, scale, hand=hand.name)
    record: dict = {"name": name, "status": "ok", "seconds": {}, "mass": mass, "mass_source": source}
    for protocol in ("paper", "squeeze"):
        rs = [dynamic_grasp(hand, obj, T, d, protocol=protocol, mu=config.planner.mu, disturb=True)
              for T, d in zip(g["T_object_palm"], g["pregrasp_dofs"])]
        record[f"{protocol}_held"] = np.array([r.held for r in rs], bool)
        record[f"{protocol}_directions"] = np.array([r.directions_held or 0 for r in rs], np.int8)
        record[f"{protocol}_reason"] = np.array([r.reason for r in rs], dtype=str)
        record[f"{protocol}_epsilon"] = np.array([r.epsilon for r in rs], np.float64)
        record[f"{protocol}_displacement"] = np.array([r.displacement for r in rs], np.float64)
        record[f"{protocol}_penetration"] = np.array([r.max_penetration for r in rs], np.float64)
    record["seconds"]["dynamics"] = time.perf_counter() - t
    return record


def _stage_path(store: Path, step: str, key: str) -> Path:
    # Names can hold "/" (folder collections): hash them into a flat, safe file name.
    return work_dir(store) / "staging" / step / (hashlib.sha1(key.encode()).hexdigest()[:20] + ".npz")


def _write_stage(path: Path, record: dict) -> None:
    meta = {k: v for k, v in record.items() if not isinstance(v, np.ndarray)}
    arrays = {k: v for k, v in record.items() if isinstance(v, np.ndarray)}
    save_npz_atomic(path, {"_meta": np.array(json.dumps(meta)), **arrays})


def _read_stage(path: Path) -> dict:
    with np.load(path) as z:
        record = json.loads(str(z["_meta"]))
        record.update({k: z[k] for k in z.files if k != "_meta"})
    return record


def run_step(
    store: Path,
    step: str,
    items: Sequence[tuple[str, tuple]],
    task: Callable,
    *,
    workers: int,
    scheduler: str | None,
    progress: bool = True,
    model_timeout: float | None = None,
    unit: str = "model",
    settings: dict | None = None,
) -> list[dict]:
    """Compute ``task(*args)`` for every ``(key, args)`` not yet staged under ``step``, writing each
    result as it arrives; returns every item's record, in ``items`` order.

    A local worker that dies (a crash inside coacd or MuJoCo, a kill) takes the whole pool with
    it and fails every model still pending, through no fault of theirs: those are run again one
    at a time until the one that kills its worker is found, which is rejected, and the rest go
    back to a new pool. A task that raises is rejected with its error. On a local pool, a task
    that runs past ``model_timeout`` seconds is killed with its worker (`_timed_task`) and
    rejected with that reason; the others go back to a new pool. ``unit`` names an item in the
    progress bar. ``settings`` (JSON values) are what the items' results depend on beyond the
    store's configuration (a hand's): a step resumed under other settings is an error, not a mix."""
    if settings is not None:
        _check_staged_settings(store, step, settings)
    staged = [k for k, _ in items if _stage_path(store, step, k).exists()]
    _log_unlogged(store, step, staged)
    done = set(staged)
    pending = [(k, a) for k, a in items if k not in done]
    if pending:
        bar = tqdm(total=len(items), initial=len(items) - len(pending), desc=step, unit=unit, disable=not progress)
        try:
            with open(work_dir(store) / "log.jsonl", "a") as build_log:
                def run(batch: list[tuple[str, tuple]], n: int) -> list[tuple[str, tuple]]:
                    broken, timed_out = _run_batch(store, step, batch, task, n, scheduler, build_log, bar,
                                                   model_timeout)
                    # A pool killed by a model's time limit: the cause is known, the rest go on.
                    while broken and timed_out:
                        broken, timed_out = _run_batch(store, step, broken, task, n, scheduler, build_log, bar,
                                                       model_timeout)
                    return broken

                def died(item: tuple[str, tuple]) -> None:
                    reason = "its worker died while building it (a crash in native code, or killed)"
                    _stage(store, step, item[0], _rejection(item[0], reason), build_log, bar)

                isolate_crashes(pending, run, workers, died)
        finally:
            bar.close()
    return [_read_stage(_stage_path(store, step, k)) for k, _ in items]


def _check_staged_settings(store: Path, step: str, settings: dict) -> None:
    """Record ``settings`` beside ``step``'s staged results, or check them against those recorded."""
    path = work_dir(store) / "staging" / step / "settings.json"
    settings = json.loads(json.dumps(settings))
    if path.exists():
        staged = json.loads(path.read_text())
        # A setting newer than the staging was off then: missing, 0, False and None all read as off.
        differ = ", ".join(f"{k} {staged.get(k)!r} then, {settings.get(k)!r} now" for k in {**staged, **settings}
                           if (staged.get(k) or None) != (settings.get(k) or None))
        if differ:
            raise CgdbInputError(f"{store}'s unfinished {step} step was started with another hand ({differ}): "
                                 f"restore it, or delete {path.parent} to start the step again")
    else:
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(json.dumps(settings))


def _run_batch(store: Path, step: str, batch: list[tuple[str, tuple]], task: Callable, workers: int,
               scheduler: str | None, build_log, bar, model_timeout: float | None = None
               ) -> tuple[list[tuple[str, tuple]], int]:
    """Run and stage ``batch`` on a new executor; returns the items, in ``batch`` order, that a
    dying local pool failed instead of computing (staged: nothing of theirs), and how many
    models it rejected for their time limit."""
    running = work_dir(store) / "running"
    if model_timeout is not None and not scheduler:
        running.mkdir(parents=True, exist_ok=True)
        calls = [(k, _timed_task, (task, float(model_timeout), str(_running_path(store, k)), *a)) for k, a in batch]
    else:
        calls = [(k, task, a) for k, a in batch]

    def failed(key: str, exc: Exception) -> None:  # a worker's unexpected failure is recorded
        log.warning("%s failed: %s: %s", key, type(exc).__name__, exc)
        _stage(store, step, key, _rejection(key, f"build error: {type(exc).__name__}: {exc}"), build_log, bar)

    broken = run_tasks(calls, workers, scheduler, lambda key, record: _stage(store, step, key, record, build_log, bar),
                       failed)
    timed_out = 0
    for key in sorted(broken):
        if model_timeout is not None and _ran_out_of_time(_running_path(store, key), model_timeout):
            reason = (f"exceeded the per-model time limit of {model_timeout:g} s in the {step} step "
                      "(its worker was killed; --model-timeout sets the limit)")
            log.warning("%s: %s", key, reason)
            _stage(store, step, key, _rejection(key, reason), build_log, bar)
            broken.discard(key)
            timed_out += 1
    if running.exists():
        shutil.rmtree(running, ignore_errors=True)
    return [item for item in batch if item[0] in broken], timed_out


def _own_work_dir(work: Path) -> bool:
    """Whether ``work`` is a build's work folder: it has the marker, or (a build's from before
    the marker) it is a folder holding nothing but what a build writes there."""
    if (work / WORK_MARKER).is_file():
        return True
    return work.is_dir() and all(p.name in ("staging", "running", "log.jsonl") for p in work.iterdir())


def _running_path(store: Path, key: str) -> Path:
    return work_dir(store) / "running" / (hashlib.sha1(key.encode()).hexdigest()[:20] + ".json")


def _timed_task(task: Callable, limit: float, marker: str, *args):
    """``task(*args)`` in a local pool's worker, killed with its worker past ``limit`` seconds: a
    SIGALRM left at its default action ends the process even inside native code that never
    returns to Python (coacd on a triangle soup), which no Python-level timeout can. The marker
    file records when the task started, so that the parent can tell a model that ran out of time
    from one its pool's death interrupted."""
    if threading.current_thread() is not threading.main_thread() or not hasattr(signal, "setitimer"):
        return task(*args)
    path = Path(marker)
    path.write_text(json.dumps({"started": time.time(), "limit": limit, "pid": os.getpid()}))
    previous = signal.signal(signal.SIGALRM, signal.SIG_DFL)
    signal.setitimer(signal.ITIMER_REAL, limit)
    try:
        return task(*args)
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGALRM, previous)
        path.unlink(missing_ok=True)


def _ran_out_of_time(marker: Path, limit: float) -> bool:
    """Whether the task whose marker this is was still running ``limit`` seconds after it started."""
    try:
        started = json.loads(marker.read_text())["started"]
    except (OSError, ValueError, KeyError, TypeError):
        return False
    return time.time() - started >= 0.99 * limit


def _rejection(key: str, reason: str) -> dict:
    return {"name": key, "source": "", "status": "rejected", "seconds": {}, "reason": reason}


def _stage(store: Path, step: str, key: str, record: dict, build_log, bar) -> None:
    """Stage one model's record, then log it (a kill in between is mended by `_log_unlogged`)."""
    t = time.perf_counter()
    _write_stage(_stage_path(store, step, key), record)
    record["seconds"]["write"] = time.perf_counter() - t
    build_log.write(_log_line(step, key, record))
    build_log.flush()
    bar.update()


def _log_line(step: str, key: str, record: dict) -> str:
    return json.dumps({"step": step, "key": key, "status": record["status"],
                       "parts": int(len(record.get("part_vertex_counts", []))), "seconds": record["seconds"]}) + "\n"


def _log_unlogged(store: Path, step: str, staged: list[str]) -> None:
    """Log the staged models of ``step`` that a kill left out of ``log.jsonl`` (staged, then killed
    before their line was written), so that the log holds every model once."""
    path = work_dir(store) / "log.jsonl"
    if not staged:
        return
    text = path.read_text() if path.exists() else ""
    logged = set()
    for line in text.splitlines():
        try:
            row = json.loads(line)
        except json.JSONDecodeError:  # a line a kill cut short
            continue
        if row.get("step") == step:
            logged.add(row.get("key"))
    missing = [k for k in staged if k not in logged]
    if missing:
        with open(path, "a") as build_log:
            if text and not text.endswith("\n"):
                build_log.write("\n")
            for key in missing:
                build_log.write(_log_line(step, key, _read_stage(_stage_path(store, step, key))))


def _specs_sha1(collection: Collection) -> str:
    """A digest of what each model is: name, source, labels, units and procedural parameters (not
    the file's path, so that a collection may move; nor its content, which is not read here)."""
    specs = [(s.name, s.source, s.labels, s.metric, s.params) for s in collection]
    return hashlib.sha1(json.dumps(specs).encode()).hexdigest()


def open_store(path: Path, collection: Collection, config: BuildConfig) -> zarr.Group:
    """The store at ``path``, created if absent (or an empty folder), with no work folder left of
    an earlier build; CgdbInputError if it was started with another collection, other model specs
    or another configuration (resuming must not mix two builds), or if ``path`` is some other
    non-empty folder or a file (never overwritten)."""
    names = "\n".join(spec.name for spec in collection).encode()
    meta = {"collection": collection.name, "models_sha1": hashlib.sha1(names).hexdigest(), "config": config.to_dict()}
    specs_sha1 = _specs_sha1(collection)
    if (path / "zarr.json").exists():
        try:
            root = zarr.open_group(str(path), mode="a")
            fmt = root.attrs.get("format")
        except (ValueError, OSError, KeyError, TypeError) as exc:
            raise CgdbInputError(f"{path} has unreadable metadata ({type(exc).__name__}: {exc}): "
                                 "choose another --out") from exc
        if fmt in OLD_FORMATS:
            raise CgdbInputError(f"{path} is a store of the older format {fmt!r}: rewrite it with "
                                 "`python -m cgdb_mj.database upgrade STORE` before resuming its build")
        if fmt != FORMAT:
            raise CgdbInputError(f"{path} exists and is not a cgdb_mj store: choose another --out")
        old = {k: root.attrs.get(k) for k in meta}
        # Stores from before the specs were recorded are checked by their names alone.
        if root.attrs.get("specs_sha1", specs_sha1) != specs_sha1:
            raise CgdbInputError(f"{path} was started with other model specs of the same names (another seed, other "
                                 "labels or units): choose another --out or delete it")
        if isinstance(old["config"], dict):
            # A store written before a setting existed records no value for it: read it as
            # `BuildConfig.from_dict` does (the value it was built with).
            try:
                old["config"] = BuildConfig.from_dict(old["config"]).to_dict()
            except CgdbInputError:
                pass  # unknown settings: another configuration, refused below
        now = json.loads(json.dumps(meta))
        if now != old:
            differ = ""
            if isinstance(old["config"], dict) and now["collection"] == old["collection"]:
                # Name the settings, so that a resume can give the ones the store was started with.
                differ = "; ".join(f"{k}: {old['config'].get(k)!r} there, {v!r} now"
                                   for k, v in now["config"].items() if old["config"].get(k) != v)
            raise CgdbInputError(f"{path} was started with another source or configuration ({differ or old['collection']}): "
                                 "choose another --out or delete it")
        return root
    if path.exists() and (not path.is_dir() or any(path.iterdir())):
        raise CgdbInputError(f"{path} exists and is not a cgdb_mj store: choose another --out (it is left as it is)")
    # Staged results of an earlier build at this path (its store since deleted) are not this build's;
    # a folder of that name that a build did not make is not ours to delete.
    work = work_dir(path)
    if work.exists():
        if not _own_work_dir(work):
            raise CgdbInputError(f"{work} exists and is not a cgdb_mj build's work folder (no {WORK_MARKER} in it): "
                                 "move it, or choose another --out (it is left as it is)")
        shutil.rmtree(work)
    try:
        root = zarr.open_group(str(path), mode="w")
        root.attrs.update({"format": FORMAT, **meta, "specs_sha1": specs_sha1, "steps": {}})
    except OSError as exc:
        raise CgdbInputError(f"cannot write --out {path}: {exc.strerror or exc}") from exc
    return root


STEPS = ("objects", "views", "codebook", "grasps")
# Steps a build takes only when asked for (``--steps dynamics``): they add to a finished store.
OPTIONAL_STEPS = ("dynamics",)


def build(
    collection: Collection,
    out: str | Path,
    config: BuildConfig = BuildConfig(),
    *,
    steps: Sequence[str] = STEPS,
    workers: int | None = None,
    scheduler: str | None = None,
    progress: bool = True,
    model_timeout: float | None = DEFAULT_MODEL_TIMEOUT,
    command: Sequence[str] | None = None,
    hand: str = DEFAULT_HAND,
) -> Path:
    """Build (or finish building) the store ``out`` from ``collection``: the given steps, each
    after the ones it needs (views need objects, the codebook needs views, grasps need objects,
    dynamics need grasps). The grasps and dynamics steps are ``hand``'s (a `cgdb_mj.hands` name,
    or a hand description file, `cgdb_mj.hands.files`, whose absolute path the steps record):
    another hand's grasps are added to a store beside the Barrett's (`database.hand_step`), the
    rest of the store untouched.

    ``model_timeout``: seconds one model may take in one step on a local pool (None: no limit);
    past it, its worker is killed and the model rejected with that reason. Each step records in
    the store's attrs ``provenance`` the ``command`` that wrote it and the library versions."""
    wanted = _wanted_steps(steps)
    from cgdb_mj.hands import load as load_hand

    loaded = load_hand(hand)  # an unknown hand, or a bad description, is an error before anything is written
    n_dofs, hand_name = loaded.n_dofs, loaded.name
    # Workers load the hand again by this: a description by its absolute path, whatever their folder.
    hand = hand if hand_name == hand else str(Path(hand).resolve())
    _check_run(collection, workers, scheduler, model_timeout)
    path = Path(out)
    root = open_store(path, collection, config)
    _claim_work_dir(path)
    run = dict(workers=workers or available_cores(), scheduler=scheduler, progress=progress,
               model_timeout=model_timeout)
    hand_grasps, hand_dynamics = hand_step("grasps", hand_name), hand_step("dynamics", hand_name)
    if hand_name == hand:
        described = {}
    else:
        from cgdb_mj.hands.files import description_digest

        described = {"hand_file": hand, "hand_sha1": description_digest(hand)}
    # What the hand's steps depend on besides the store's configuration: a half-done step resumed
    # with an edited description, or a shipped hand changed since, would mix two hands' results.
    hand_run = {**run, "settings": {"hand_sha1": described.get("hand_sha1"),
                                    **{k: getattr(loaded, k) for k in SEARCH_SETTINGS},
                                    "grasps_must_hold": loaded.grasps_must_hold}}
    recorded = root.attrs.get("steps", {}).get(hand_grasps, {}).get("hand_file")
    if recorded is not None and recorded != described.get("hand_file"):
        raise CgdbInputError(f"{path} keeps grasps of a hand named {hand_name!r} built from {recorded}, not {hand}: "
                             "give this hand another name, or the same file")

    def finish(step: str, summary: dict) -> None:
        root.attrs["provenance"] = {**root.attrs.get("provenance", {}), step: provenance(command, model_timeout)}
        root.attrs["steps"] = {**root.attrs.get("steps", {}), step: {"complete": True, **summary}}
        shutil.rmtree(work_dir(path) / "staging" / step, ignore_errors=True)
        log.info("%s: %s", step, summary)

    def pending(step: str) -> bool:
        return not root.attrs.get("steps", {}).get(step, {}).get("complete")

    if pending("objects"):
        finish("objects", objects_step(root, path, collection, config, run))
    names = Database(path).names
    if "views" in wanted and pending("views"):
        finish("views", views_step(root, path, names, config, run))
    if "codebook" in wanted and pending("codebook"):
        _build_codebook(root, Database(path), config)
        finish("codebook", {"words": int(root["codebook/words"].shape[0])})
    if "grasps" in wanted and pending(hand_grasps):
        summary = grasps_step(root, path, names, config, hand, hand_name, n_dofs, hand_run, loaded.grasps_must_hold)
        summary.update(raised_search(loaded, config.planner))
        finish(hand_grasps, {**summary, **described})
    if "dynamics" in wanted and pending(hand_dynamics):
        finish(hand_dynamics, {**dynamics_step(root, path, names, config, hand, hand_name, hand_run), **described})
    return path


def _wanted_steps(steps: Sequence[str]) -> set[str]:
    """``steps`` and the steps they need (the codebook needs views, dynamics need grasps)."""
    unknown = set(steps) - set(STEPS) - set(OPTIONAL_STEPS)
    if unknown:
        raise CgdbInputError(f"unknown build steps {sorted(unknown)}: choose from {', '.join(STEPS + OPTIONAL_STEPS)}")
    return set(steps) | ({"views"} if "codebook" in steps else set()) | ({"grasps"} if "dynamics" in steps else set())


def _check_run(collection: Collection, workers, scheduler, model_timeout) -> None:
    """How a build is asked to run, checked before anything is written."""
    if len(collection) == 0:
        raise CgdbInputError(f"collection {collection.name!r} is empty: nothing to build")
    if model_timeout is not None and not (isinstance(model_timeout, (int, float)) and model_timeout > 0):
        raise CgdbInputError(f"model_timeout={model_timeout!r}: give a number of seconds > 0, or None for no limit")
    if workers is not None and (type(workers) is not int or workers < 1):
        raise CgdbInputError(f"workers={workers!r}: give at least 1")
    if scheduler:
        try:
            import distributed  # noqa: F401
        except ImportError as exc:
            raise CgdbInputError("--scheduler needs Dask distributed: pip install 'cgdb_mj[distributed]'") from exc


def _claim_work_dir(path: Path) -> None:
    """The store's work folder, made and marked as a build's (also for a store moved or copied
    without it); a folder of that name that is not a build's is a CgdbInputError."""
    work = work_dir(path)
    if work.exists() and not _own_work_dir(work):
        raise CgdbInputError(f"{work} exists and is not a cgdb_mj build's work folder (no {WORK_MARKER} in it): "
                             "move it, and run the build again")
    work.mkdir(parents=True, exist_ok=True)
    (work / WORK_MARKER).write_text(f"work folder of the cgdb_mj build of {path.name}\n")


def objects_step(root, path: Path, collection: Collection, config: BuildConfig, run: dict) -> dict:
    """Every model of ``collection`` made simulable (`build_object`: repaired, scaled, coacd
    parts) and written; the rejected ones recorded with their reasons. Its summary."""
    records = run_step(path, "objects", [(spec.name, (spec, config)) for spec in collection], build_object, **run)
    ok = [r for r in records if r["status"] == "ok"]
    rejected = [r for r in records if r["status"] != "ok"]
    if not ok:
        raise CgdbInputError(f"no model of {collection.name!r} could be made simulable: "
                             + "; ".join(f"{r['name']}: {r['reason']}" for r in rejected[:3])
                             + (f"; and {len(rejected) - 3} more" if len(rejected) > 3 else ""))
    write_objects(root, ok, rejected)
    return {"models": len(ok), "rejected": len(rejected), "missing_from_source": len(collection.missing)}


def views_step(root, path: Path, names: Sequence[str], config: BuildConfig, run: dict) -> dict:
    """Every model's depth views rendered and their SIFT features written (`view_features`); a
    model whose views failed keeps empty bags (it can still be grasped, never matched). Its summary."""
    from cgdb_mj.views import viewpoints

    records = run_step(path, "views", [(n, (str(path), n, config)) for n in names], view_features, **run)
    failed = {r["name"]: r["reason"] for r in records if r["status"] != "ok"}
    records = [r if r["status"] == "ok" else _no_views(r) for r in records]
    write_views(root, records, viewpoints(), 6)
    n_feat = sum(len(r["descriptors"]) for r in records)
    return {"models": len(records), "failed": failed, "features_per_view": n_feat / max(1, 60 * len(records))}


def grasps_step(root, path: Path, names: Sequence[str], config: BuildConfig, hand: str, hand_name: str, n_dofs: int,
                run: dict, must_hold: bool = False) -> dict:
    """The grasps of ``hand`` (what `hands.load` takes; stored as ``hand_name``) planned on every
    model and scale (`plan_model`) and written; a model-scale whose planning failed has none. Its
    summary, with the closures `held_check` refused when the hand's grasps ``must_hold``."""
    items = [(f"{n}@{s}", (str(path), n, s, config, hand)) for n in names for s in config.scales]
    records = run_step(path, hand_step("grasps", hand_name), items, plan_model, unit="model-scale", **run)
    records = [r if r["status"] == "ok" else _no_grasps(r, n_dofs) for r in records]
    write_grasps(root, records, len(names), len(config.scales), hand=hand_name, n_dofs=n_dofs)
    counts = np.array([len(r["epsilon"]) for r in records])
    summary = {"model_scales": len(records), "grasps": int(counts.sum()),
               "share_with_5": float(np.mean(counts >= config.planner.min_wanted))}
    if must_hold:
        summary["refused_by_held_check"] = int(sum(r.get("refused", 0) for r in records))
    return summary


def dynamics_step(root, path: Path, names: Sequence[str], config: BuildConfig, hand: str, hand_name: str,
                  run: dict) -> dict:
    """Every stored grasp of ``hand`` (stored as ``hand_name``) simulated under both protocols with the disturbance test
    (`dynamics_model`) and written with its masses' sources and the resolved `DynamicsConfig`.
    Any model-scale failing is a CgdbInputError (no partial dynamics). Its summary."""
    from dataclasses import asdict

    from cgdb_mj.dynamics import DynamicsConfig

    counts = Database(path).grasp_counts(hand_name)
    items = [(f"{n}@{s}", (str(path), n, s, config, hand)) for n in names for s in config.scales]
    records = run_step(path, hand_step("dynamics", hand_name), items, dynamics_model, **run)
    failed = [r["name"] for r in records if r["status"] != "ok"]
    if failed:
        raise CgdbInputError(f"the dynamics step failed on {len(failed)} model scales ({', '.join(failed[:3])}): "
                             "see the build log; run the build again after fixing the cause")
    sources = [records[i * len(config.scales)]["mass_source"] for i in range(len(names))]
    resolved = json.loads(json.dumps(asdict(DynamicsConfig()), default=str))
    write_dynamics(root, records, len(names), len(config.scales), sources, resolved, config.planner.mu, hand=hand_name)
    share = {p: held_shares(np.concatenate([r[f"{p}_held"] for r in records]),
                            np.concatenate([r[f"{p}_directions"] for r in records])) for p in ("paper", "squeeze")}
    return {"grasps": int(counts.sum()), "published_masses": sources.count("ycb_published"), **share}


def held_shares(held: np.ndarray, directions: np.ndarray) -> dict[str, float]:
    """A dynamics step's summary of one protocol: the share of grasps ``held`` and the share that
    held all 6 disturbance ``directions`` (0 where the hand has no grasps)."""
    return {"held": float(held.mean()) if len(held) else 0.0,
            "all_6_directions": float(np.mean(directions == 6)) if len(directions) else 0.0}


def provenance(command: Sequence[str] | None, model_timeout: float | None) -> dict:
    """What wrote a step: the command line (None when called as a function), the per-model time
    limit, and `provenance.versions` (Python, the libraries that decide the content, the commit)."""
    from cgdb_mj.provenance import versions

    return {"command": list(command) if command is not None else None, "model_timeout": model_timeout,
            "versions": versions()}


def default_codebook(n_models: int) -> tuple[int, str]:
    """The codebook (words, method) ``python -m cgdb_mj.build`` makes for a source of ``n_models``
    when neither is given. Small stores keep the paper's 1500 words of affinity propagation (a
    larger codebook did not find the default database's neighbours better); from `LARGE_STORE`
    models on, 8000 k-means words, which retrieve PSB classes better, grasp as well on the 644 PSB
    train models (docs/evaluate.md) and build in minutes."""
    return (8000, "kmeans") if n_models >= LARGE_STORE else (1500, "affinity_propagation")


def _build_codebook(root: zarr.Group, db: Database, config: BuildConfig) -> None:
    """The codebook from every model's bounding-box-face view features (the paper's choice), then
    every view's binary bag of words."""
    from cgdb_mj.codebook import build_codebook
    from cgdb_mj.descriptors import pack_bags

    faces = np.concatenate([db.view_features(i, faces=True)[0] for i in range(len(db))])
    # A codebook needs several features per word; tiny stores (tests) get fewer words.
    n_words = max(1, min(config.n_words, len(faces) // 4))
    codebook = build_codebook(faces, n_words, method=config.codebook_method, seed=0,
                              descriptor=config.codebook_descriptor)
    write_codebook(root, codebook)
    from cgdb_mj.views import viewpoints

    bags = np.stack([pack_bags(codebook.bags(*db.view_features(i))) for i in range(len(db))])
    write_bags(root, bags, viewpoints())


def _no_views(record: dict) -> dict:
    empty = np.zeros((0, 128), np.uint8)
    return {**record, "descriptors": empty, "offsets": np.zeros(61, np.int64),
            "face_descriptors": empty, "face_offsets": np.zeros(7, np.int64)}


def _no_grasps(record: dict, n_dofs: int = 4) -> dict:
    """A failed planning task as an empty result that keeps its reason."""
    empty = {k: np.zeros((0,) + shape) for k, shape in grasp_arrays(n_dofs).items()}
    return {**record, **empty, "candidates": 0, "grasps_tried": 0, "closures": 0}


def main(argv: Iterable[str] | None = None) -> int:
    from cgdb_mj import __version__
    from cgdb_mj.cli import HelpFormatter
    from cgdb_mj.collections import PRIMITIVE_CLASSES, YCB_LEFT_OUT

    ap = argparse.ArgumentParser(prog="python -m cgdb_mj.build", description=__doc__.splitlines()[0],
                                 formatter_class=HelpFormatter)
    ap.add_argument("--source", action="append", default=None,
                    help="psb:PATH[:train|test] (the Princeton Shape Benchmark's layout) | ycb[:graspable] (the YCB "
                         f"objects; graspable: without the {len(YCB_LEFT_OUT)} the Barrett hand cannot grasp) | "
                         "folder:PATH[:metric] | primitives[:N[:SEED]] (N models of each of the "
                         f"{len(PRIMITIVE_CLASSES)} classes, so primitives:3 is {3 * len(PRIMITIVE_CLASSES)} models; "
                         "N 4, SEED 0 when left out); give it again for one store of several sources (a name that "
                         "an earlier source has takes its source's prefix, folder-NAME)")
    ap.add_argument("--add", action="append", default=None, metavar="SOURCE",
                    help="instead of --source: add the models of SOURCE to the finished store --out (objects, "
                         "views encoded with its codebook, every hand's grasps and dynamics it holds), resumably; "
                         "the models already there are not rewritten (cgdb_mj.grow)")
    ap.add_argument("--out", required=True, help="the store directory (STORE.zarr)")
    ap.add_argument("--workers", type=int, default=None, help="local processes (default: every core)")
    ap.add_argument("--scheduler", default=None, help="a Dask distributed scheduler address, instead of local processes")
    ap.add_argument("--limit", type=int, default=None, help="only the first N models of the source")
    ap.add_argument("--every", type=int, default=None, metavar="K",
                    help="only every K-th model of the sources (of them all, given several), from the first, before "
                         "--limit: a sample spread over their classes where the first N would be a few of them")
    ap.add_argument("--steps", default=",".join(STEPS),
                    help=f"comma-separated, from {','.join(STEPS + OPTIONAL_STEPS)}; each needs the ones before it")
    ap.add_argument("--max-faces", type=int, default=None, help="decimate meshes with more faces to this many (default: keep them whole)")
    ap.add_argument("--codebook-method", default=None, choices=("affinity_propagation", "kmeans"),
                    help="the paper's sparse affinity propagation, or MiniBatchKMeans (fast) (default: "
                         f"affinity_propagation; kmeans for a source of {LARGE_STORE} models or more)")
    ap.add_argument("--words", type=int, default=None,
                    help=f"codebook size (default: 1500; 8000 for a source of {LARGE_STORE} models or more)")
    ap.add_argument("--planner-candidates", type=int, default=PlannerConfig.max_candidates,
                    help="grasp planner budget per model and scale")
    ap.add_argument("--model-timeout", type=float, default=DEFAULT_MODEL_TIMEOUT, metavar="SECONDS",
                    help="wall-clock limit per model and step on a local pool; a model past it is rejected "
                         "(0: no limit)")
    ap.add_argument("--hand", default=DEFAULT_HAND,
                    help="the hand of the grasps and dynamics steps (cgdb_mj.hands.names(), or a hand description "
                         ".toml file, docs/hands.md); another hand's grasps are added to a finished store beside the "
                         "Barrett's with --steps grasps,dynamics")
    ap.add_argument("--quiet", action="store_true", help="no progress bar and no INFO lines (warnings still shown)")
    ap.add_argument("--version", action="version", version=f"%(prog)s {__version__}")

    raw = list(argv) if argv is not None else sys.argv[1:]
    args = ap.parse_args(raw)
    logging.basicConfig(level=logging.WARNING if args.quiet else logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    try:
        if bool(args.source) == bool(args.add):
            raise CgdbInputError("give --source (a new store, or resuming one) or --add (models added to a store), "
                                 "one of the two")
        from cgdb_mj.grow import add_models, combine

        coll = combine([parse_source(text) for text in args.source or args.add])
        for flag in ("limit", "every", "workers"):
            if getattr(args, flag) is not None and getattr(args, flag) < 1:
                raise CgdbInputError(f"--{flag} {getattr(args, flag)}: give at least 1")
        if not (args.model_timeout >= 0 and np.isfinite(args.model_timeout)):
            raise CgdbInputError(f"--model-timeout {args.model_timeout}: give seconds > 0, or 0 for no limit")
        if args.every is not None or args.limit is not None:
            # The sample is part of the store's source: a resume without the same --every is refused by name.
            name = coll.name if args.every in (None, 1) else f"{coll.name} (1 in {args.every})"
            coll = Collection(name, coll.models[:: args.every or 1][: args.limit], coll.missing)
        if args.add:
            summary = add_models(args.out, coll, workers=args.workers, scheduler=args.scheduler,
                                 progress=not args.quiet, model_timeout=args.model_timeout or None,
                                 command=["python -m cgdb_mj.build", *raw])
            print(json.dumps(summary))
            return 0
        words, method = default_codebook(len(coll.models))
        config = BuildConfig(max_faces=args.max_faces, codebook_method=args.codebook_method or method,
                             n_words=words if args.words is None else args.words,
                             planner=PlannerConfig(max_candidates=args.planner_candidates))
        path = build(coll, args.out, config, steps=[x for x in args.steps.split(",") if x],
                     workers=args.workers, scheduler=args.scheduler, progress=not args.quiet,
                     model_timeout=args.model_timeout or None, command=["python -m cgdb_mj.build", *raw],
                     hand=args.hand)
    except CgdbInputError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    root = zarr.open_group(str(path), mode="r")
    print(json.dumps({"store": str(path), "steps": root.attrs["steps"]}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
