"""The database build: scales, repair or rejection, resume after a real kill, Dask = process pool."""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import trimesh
import zarr

from cgdb_mj.build import build, build_object, main, open_store, run_step, work_dir
from cgdb_mj.collections import folder, primitives
from cgdb_mj.database import BuildConfig, Database
from cgdb_mj.errors import CgdbInputError
from cgdb_mj.scales import approximate_radius


def store_content(path: Path) -> dict:
    """Every array and the attrs of a store, for comparing two builds."""
    root = zarr.open_group(str(path), mode="r")
    # The command that wrote each step may differ (a function call or the CLI): not content.
    out = {"attrs": {k: v for k, v in root.attrs.items() if k != "provenance"}}
    for name, arr in root.arrays():
        out[name] = arr[...]
    for gname, group in root.groups():
        for name, arr in group.arrays():
            out[f"{gname}/{name}"] = arr[...]
    return out


def assert_same_store(a: Path, b: Path) -> None:
    ca, cb = store_content(a), store_content(b)
    assert ca.keys() == cb.keys()
    for k in ca:
        if k == "attrs":
            assert ca[k] == cb[k]
        else:
            np.testing.assert_array_equal(ca[k], cb[k], err_msg=k)


@pytest.fixture(scope="module")
def small_store(tmp_path_factory):
    out = tmp_path_factory.mktemp("db") / "prims.zarr"
    build(primitives(2, seed=3), out, steps=["objects"], workers=2, progress=False)
    return out


def test_store_holds_models_at_four_scales(small_store):
    db = Database(small_store)
    assert len(db) == 14 and db.scales == (0.75, 1.0, 1.25, 1.5)
    assert db.labels[db.index("torus_001")] == ("torus",)
    r = db.scalar("approx_radius")
    np.testing.assert_allclose(r[:, 2] / r[:, 1], 1.25)
    np.testing.assert_allclose(r[:, 0] / r[:, 1], 0.75)
    # The stored object at a scale is the real thing: its radius and mass follow the scale.
    small, big = db.object_model("mug_000", 1.0), db.object_model("mug_000", 1.5)
    assert approximate_radius(big.mesh) == pytest.approx(1.5 * approximate_radius(small.mesh))
    assert big.mass == pytest.approx(1.5**3 * small.mass)
    assert big.n_parts == small.n_parts >= 2
    np.testing.assert_allclose(db.scalar("mass")[db.index("mug_000"), 3], big.mass, rtol=1e-9)


def test_unknown_model_and_scale_are_clear_errors(small_store):
    from cgdb_mj import CgdbInputError

    db = Database(small_store)
    with pytest.raises(CgdbInputError, match="unknown model 'teapot'"):
        db.object_model("teapot")
    with pytest.raises(CgdbInputError, match="scale 2.0 is not stored"):
        db.object_model("box_000", 2.0)
    # A row is 0 <= i < len: -1 is no model (Python's last), len(db) is past the end.
    for i in (-1, len(db)):
        with pytest.raises(CgdbInputError, match=f"model index {i} out of range: the store has {len(db)} models"):
            db.object_model(i)


def test_unitless_models_reach_the_reference_radius(tmp_path):
    mesh = trimesh.creation.box((3.0, 2.0, 1.0))  # unit-less, far from graspable size
    mesh.export(tmp_path / "brick.off")
    out = build(folder(tmp_path), tmp_path / "db.zarr", steps=["objects"], workers=1, progress=False)
    db = Database(out)
    assert approximate_radius(db.mesh("brick", 1.0)) == pytest.approx(0.06, rel=1e-6)


def test_the_approximate_radius_is_the_area_weighted_mean_plus_two_deviations():
    """The CGDB's size measure (`scales`): two small triangles, areas 3:1, centred 1 cm and 3 cm
    either side of their area-weighted centroid: mean 1.5 cm, deviation sqrt(0.75) cm; and the
    YCB mug's 6.4 cm (the module docstring's figure)."""
    def triangle(x: float, size: float) -> np.ndarray:
        a = np.deg2rad([90.0, 210.0, 330.0])
        return np.column_stack([x + size * np.cos(a), size * np.sin(a), np.zeros(3)])

    two = trimesh.Trimesh(np.vstack([triangle(0.01, 1e-4 * np.sqrt(3.0)), triangle(-0.03, 1e-4)]), [[0, 1, 2], [3, 4, 5]],
                          process=False)
    assert approximate_radius(two) == pytest.approx(0.015 + 2.0 * np.sqrt(0.75) * 0.01, rel=1e-9)
    from cgdb_mj.demo import DEFAULT_DATABASE

    assert approximate_radius(Database(DEFAULT_DATABASE).mesh("025_mug", 1.0)) == pytest.approx(0.064, abs=5e-4)


def test_broken_meshes_are_repaired_or_rejected_with_a_reason(tmp_path):
    src = tmp_path / "models"
    src.mkdir()
    box = trimesh.creation.box((0.05, 0.07, 0.09))
    faces = box.faces.copy()
    faces[:3] = faces[:3, ::-1]  # flipped faces
    trimesh.Trimesh(box.vertices, faces[1:], process=False).export(src / "open_flipped.obj")  # and open
    flat = trimesh.Trimesh([[0, 0, 0], [1, 0, 0], [0, 1, 0], [1, 1, 0]], [[0, 1, 2], [1, 3, 2]], process=False)
    flat.export(src / "flat.stl")
    (src / "junk.off").write_text("OFF\n3 1 0\n0 0 0\n")
    db = Database(build(folder(src, metric=True), tmp_path / "db.zarr", steps=["objects"], workers=1, progress=False))
    assert db.names == ("open_flipped",)
    repairs = str(zarr.open_group(str(db.path))["models/repairs"][0])
    assert "winding" in repairs and "filled holes" in repairs
    obj = db.object_model("open_flipped")
    assert obj.mass == pytest.approx(0.05 * 0.07 * 0.09 * 1000, rel=0.02)
    assert "; ".join(obj.repairs) == repairs  # what was mended comes back with the object
    rejected = db.rejected
    assert set(rejected) == {"flat", "junk"}
    assert "flat" in rejected["flat"] and "junk.off" in rejected["junk"]


def logged_keys(out: Path) -> list[str]:
    """The models in a build's log, a line each (a line a kill cut short is no model)."""
    keys = []
    for line in (work_dir(out) / "log.jsonl").read_text().splitlines():
        try:
            keys.append(json.loads(line)["key"])
        except json.JSONDecodeError:
            continue
    return keys


def _staged(out: Path, step: str = "objects") -> int:
    d = work_dir(out) / "staging" / step
    return len(list(d.glob("*.npz"))) if d.exists() else 0


def test_killed_build_resumes_to_the_same_store(tmp_path):
    env = {**os.environ, "CGDB_MJ_CACHE": str(tmp_path / "cold_cache")}
    out = tmp_path / "killed.zarr"
    cmd = [sys.executable, "-m", "cgdb_mj.build", "--source", "primitives:3:7", "--out", str(out), "--workers", "2", "--quiet",
           "--steps", "objects"]
    proc = subprocess.Popen(cmd, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
    deadline = time.time() + 120
    while _staged(out) < 4 and proc.poll() is None and time.time() < deadline:
        time.sleep(0.05)
    assert proc.poll() is None, "the build finished before it could be killed"
    os.killpg(proc.pid, signal.SIGKILL)  # the writer and its workers, mid-build
    proc.wait()
    done = _staged(out)
    assert 4 <= done < 21
    assert not (zarr.open_group(str(out), mode="r").attrs["steps"].get("objects"))

    resumed = subprocess.run(cmd, env=env, capture_output=True, text=True)
    assert resumed.returncode == 0, resumed.stderr
    keys = logged_keys(out)
    # Nothing finished before the kill was computed again, and every model was computed and logged once.
    assert len(set(keys)) == len(keys) == 21
    assert not (work_dir(out) / "staging" / "objects").exists()

    fresh = tmp_path / "fresh.zarr"
    cmd_fresh = [str(fresh) if c == str(out) else c for c in cmd]
    assert subprocess.run(cmd_fresh, env=env).returncode == 0
    assert_same_store(out, fresh)


def test_resume_computes_only_what_is_missing(tmp_path):
    coll = primitives(1, seed=5)
    out = tmp_path / "db.zarr"
    open_store(out, coll, BuildConfig())
    work_dir(out).mkdir()
    # A build that staged three models, then stopped.
    run_step(out, "objects", [(s.name, (s, BuildConfig())) for s in coll.models[:3]], build_object,
             workers=1, scheduler=None, progress=False)
    # Killed after staging the third model, as its log line was being written.
    log = work_dir(out) / "log.jsonl"
    lines = log.read_text().splitlines(keepends=True)
    log.write_text("".join(lines[:2]) + lines[2][:15])
    build(coll, out, steps=["objects"], workers=1, progress=False)
    assert sorted(logged_keys(out)) == sorted(s.name for s in coll)  # each model computed and logged once
    build(coll, out, steps=["objects"], workers=1, progress=False)  # already complete: nothing recomputed
    assert len(logged_keys(out)) == len(coll)
    assert len(Database(out)) == len(coll)


def _dies_on_two(i: int) -> dict:
    """A build task whose worker dies on item 2, as a crash in native code would kill it."""
    if i == 2:
        os._exit(1)
    return {"name": str(i), "status": "ok", "seconds": {}, "value": np.array([i])}


def test_a_worker_that_dies_rejects_its_own_model_and_no_other(tmp_path):
    out = tmp_path / "db.zarr"
    work_dir(out).mkdir()
    records = run_step(out, "crash", [(str(i), (i,)) for i in range(6)], _dies_on_two, workers=2, scheduler=None,
                       progress=False)
    assert [r["status"] for r in records] == ["ok", "ok", "rejected", "ok", "ok", "ok"]
    assert "worker died" in records[2]["reason"]
    assert [int(r["value"][0]) for r in records if r["status"] == "ok"] == [0, 1, 3, 4, 5]
    keys = [json.loads(line)["key"] for line in (work_dir(out) / "log.jsonl").read_text().splitlines()]
    assert sorted(keys) == [str(i) for i in range(6)]


def test_a_store_refuses_other_specs_of_the_same_names_and_never_overwrites_a_folder(tmp_path):
    out = tmp_path / "db.zarr"
    build(primitives(1, seed=5), out, steps=["objects"], workers=1, progress=False)
    with pytest.raises(CgdbInputError, match="other model specs"):
        build(primitives(1, seed=6), out, steps=["objects"], workers=1, progress=False)  # same names, other shapes
    theirs = tmp_path / "theirs"
    (theirs / "sub").mkdir(parents=True)
    (theirs / "thesis.txt").write_text("precious")
    with pytest.raises(CgdbInputError, match="not a cgdb_mj store"):
        build(primitives(1, seed=5), theirs, steps=["objects"], workers=1, progress=False)
    assert (theirs / "thesis.txt").read_text() == "precious" and (theirs / "sub").is_dir()
    # A new store at a path whose store was deleted does not take the old build's staged models.
    stale = tmp_path / "again.zarr"
    (work_dir(stale) / "staging" / "objects").mkdir(parents=True)
    (work_dir(stale) / "staging" / "objects" / "old.npz").write_bytes(b"an earlier build's")
    open_store(stale, primitives(1, seed=5), BuildConfig())
    assert not work_dir(stale).exists()


def test_a_build_resumed_on_a_store_of_the_older_format_names_the_upgrade(tmp_path):
    from cgdb_mj.database import OLD_FORMATS

    coll = primitives(1, seed=5)
    out = tmp_path / "db.zarr"
    open_store(out, coll, BuildConfig())
    zarr.open_group(str(out), mode="a").attrs["format"] = OLD_FORMATS[0]
    with pytest.raises(CgdbInputError, match="older format .*cgdb_mj.database upgrade STORE"):
        open_store(out, coll, BuildConfig())


def test_a_step_builds_the_steps_it_needs_once_and_counts_the_models_the_source_lacks(tmp_path):
    """``steps=["codebook"]`` renders the views first; asked again of a finished store, no step is
    computed again (the build log gains no line); the objects step records the models the source
    declares but does not have."""
    from cgdb_mj.collections import Collection

    src = primitives(1, seed=5)
    coll = Collection(src.name, src.models[:2], ("lost_000",))
    config = BuildConfig(scales=(1.0,), n_words=8, codebook_method="kmeans")
    out = build(coll, tmp_path / "db.zarr", config, steps=["codebook"], workers=1, progress=False)
    db = Database(out)
    assert db.has("views") and db.has("codebook") and not db.has("grasps")
    assert db.steps["objects"]["missing_from_source"] == 1
    log = (work_dir(out) / "log.jsonl").read_text()
    assert sorted(logged_keys(out)) == sorted(2 * [s.name for s in coll])  # objects and views, once each
    build(coll, out, config, steps=["codebook"], workers=1, progress=False)
    assert (work_dir(out) / "log.jsonl").read_text() == log


def test_the_dynamics_summary_counts_grasps_held_and_held_in_all_six_directions():
    from cgdb_mj.build import held_shares

    held = np.array([True, True, True, False])
    assert held_shares(held, np.array([6, 5, 6, 0], np.int8)) == {"held": 0.75, "all_6_directions": 0.5}
    assert held_shares(held[:0], np.zeros(0, np.int8)) == {"held": 0.0, "all_6_directions": 0.0}


def test_a_collection_none_of_which_can_be_built_and_bad_settings_are_refused(tmp_path):
    src = tmp_path / "models"
    src.mkdir()
    (src / "junk.off").write_text("OFF\n3 1 0\n0 0 0\n")
    with pytest.raises(CgdbInputError, match="no model of .* could be made simulable: junk: "):
        build(folder(src, metric=True), tmp_path / "db.zarr", steps=["objects"], workers=1, progress=False)
    # The docstring's bounds: scales distinct, finite and > 0; max_faces an int >= 4 (a tetrahedron).
    for bad in (dict(scales=()), dict(scales=(1.0, -1.0)), dict(scales=(0.0, 1.0)), dict(scales=(1.0, 1.25, 1.0)),
                dict(max_faces=0), dict(max_faces=3), dict(density=0.0),
                dict(n_words=0), dict(codebook_method="som"), dict(codebook_descriptor="orb")):
        with pytest.raises(CgdbInputError, match="BuildConfig"):
            BuildConfig(**bad)


def test_an_older_store_copied_without_its_work_folder_takes_more_steps(tmp_path, small_store):
    moved = tmp_path / "moved.zarr"
    shutil.copytree(small_store, moved)
    assert not work_dir(moved).exists()
    # Written before descriptor_min_octave existed: its default then is the value it was built with.
    root = zarr.open_group(str(moved), mode="r+")
    config = root.attrs["config"]
    del config["sift"]["descriptor_min_octave"]
    root.attrs["config"] = config
    build(primitives(2, seed=3), moved, steps=["views"], workers=1, progress=False)
    assert Database(moved).has("views") and (work_dir(moved) / "log.jsonl").exists()


def test_dask_cluster_build_equals_process_pool_build(tmp_path, small_store):
    distributed = pytest.importorskip("distributed")
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None) as cluster:
        out = build(primitives(2, seed=3), tmp_path / "dask.zarr", steps=["objects"],
                    scheduler=cluster.scheduler_address, progress=False)
    assert_same_store(out, small_store)


@pytest.mark.parametrize(
    "args, message",
    [
        (["--source", "shapenet:/x", "--out", "o.zarr"], "unknown model source"),
        (["--source", "folder:/does/not/exist", "--out", "o.zarr"], "does not exist"),
        (["--source", "psb:/does/not/exist", "--out", "o.zarr"], "does not exist"),
        (["--source", "primitives:1", "--out", "o.zarr", "--hand", "robotiq"], "unknown hand 'robotiq'"),
    ],
)
def test_bad_sources_give_one_line_errors(tmp_path, capsys, monkeypatch, args, message):
    monkeypatch.chdir(tmp_path)
    assert main(args) == 2
    err = capsys.readouterr().err.strip()
    assert message in err.lower() and "\n" not in err


def test_empty_folder_is_a_one_line_error(tmp_path, capsys):
    (tmp_path / "empty").mkdir()
    assert main(["--source", f"folder:{tmp_path / 'empty'}", "--out", str(tmp_path / "o.zarr")]) == 2
    err = capsys.readouterr().err.strip()
    assert "no mesh files" in err and "\n" not in err


def test_full_build_with_views_codebook_and_grasps_resumes_after_a_kill(tmp_path):
    env = {**os.environ, "CGDB_MJ_CACHE": str(tmp_path / "cache")}
    base = [sys.executable, "-m", "cgdb_mj.build", "--source", "primitives:1:2", "--workers", "2", "--quiet",
            "--codebook-method", "kmeans", "--words", "64", "--planner-candidates", "30"]
    out = tmp_path / "killed.zarr"
    proc = subprocess.Popen(base + ["--out", str(out)], env=env, stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL, start_new_session=True)
    deadline = time.time() + 240
    while _staged(out, "grasps") < 3 and proc.poll() is None and time.time() < deadline:
        time.sleep(0.05)
    assert proc.poll() is None, "the build finished before it could be killed"
    os.killpg(proc.pid, signal.SIGKILL)  # in the middle of the grasp step
    proc.wait()
    assert 3 <= _staged(out, "grasps") < 28
    assert subprocess.run(base + ["--out", str(out)], env=env).returncode == 0
    fresh = tmp_path / "fresh.zarr"
    assert subprocess.run(base + ["--out", str(fresh)], env=env).returncode == 0
    assert_same_store(out, fresh)

    db = Database(out)
    assert all(db.has(s) for s in ("objects", "views", "codebook", "grasps"))
    assert db.codebook().n_words == 64 and db.bags().shape[:2] == (7, 60)
    # The stored bags are the stored codebook's (RootSIFT by default) quantisation of the stored features.
    from cgdb_mj.descriptors import pack_bags

    assert db.codebook().descriptor == "rootsift"
    np.testing.assert_array_equal(db.bags()[2], pack_bags(db.codebook().bags(*db.view_features(2))))
    capsets = db.capsets(np.pi)
    assert capsets.shape[:2] == (7, 60)
    from cgdb_mj.descriptors import caps

    np.testing.assert_array_equal(capsets, caps(db.bags(), db.root["views/directions"][:], np.pi))
    # Every non-empty bag is inside its own Cap_π.
    np.testing.assert_array_equal(capsets & db.bags(), db.bags())
    counts = db.grasp_counts()
    assert counts.shape == (7, 4) and (counts <= 15).all()
    assert db.root.attrs["steps"]["grasps"]["grasps"] == counts.sum() > 0  # the step's summary is the store's
    assert db.root.attrs["steps"]["grasps"]["model_scales"] == 28
    for model in range(7):
        for scale in db.scales:
            g = db.grasps(model, scale)
            # A model-scale without grasps says why; every kept grasp closes.
            assert len(g["epsilon"]) or g["reason"], (db.names[model], scale)
            assert np.all(g["epsilon"] > 0)
    g = db.grasps("box_000", 1.0)
    assert len(g["epsilon"]) == counts[db.index("box_000"), 1]
    assert np.all(g["epsilon"] > 0) and np.all(np.diff(g["epsilon"]) <= 0)
    # A stored pre-grasp, re-simulated on the stored object, gives the stored ε again.
    from cgdb_mj import BarrettHand, static_grasp

    r = static_grasp(BarrettHand(), db.object_model("box_000", 1.0), g["T_object_palm"][0], g["pregrasp_dofs"][0])
    assert r.epsilon == pytest.approx(g["epsilon"][0], rel=1e-9)


def test_max_faces_decimates_what_the_store_keeps(tmp_path):
    # How the default database was kept small: --max-faces 4000 (here 200 of a 1280-face sphere).
    src = tmp_path / "models"
    src.mkdir()
    trimesh.creation.icosphere(subdivisions=3, radius=0.04).export(src / "ball.stl")
    trimesh.creation.box((0.05, 0.06, 0.07)).export(src / "brick.stl")  # 12 faces: left as it is
    out = tmp_path / "db.zarr"
    assert main(["--source", f"folder:{src}:metric", "--out", str(out), "--steps", "objects", "--max-faces", "200",
                 "--workers", "1", "--quiet"]) == 0
    db = Database(out)
    assert db.config.max_faces == 200
    ball = db.mesh("ball", 1.0)
    assert 150 <= len(ball.faces) <= 200 and ball.is_watertight
    assert approximate_radius(ball) == pytest.approx(0.04, rel=0.05)  # decimated, not shrunk
    assert len(db.mesh("brick", 1.0).faces) == 12


def test_dynamics_step_records_every_stored_grasps_dynamic_result(tmp_path):
    from cgdb_mj.collections import Collection
    from cgdb_mj.planner import PlannerConfig

    coll = primitives(1, seed=2)
    coll = Collection(coll.name, coll.models[:1], coll.missing)  # one box
    config = BuildConfig(scales=(1.0,), planner=PlannerConfig(max_candidates=40, max_grasps=5, min_wanted=1))
    out = build(coll, tmp_path / "dyn.zarr", config, steps=["objects", "grasps"], workers=1, progress=False)
    assert not Database(out).has("dynamics")
    with pytest.raises(CgdbInputError, match="steps dynamics"):
        Database(out).dynamic_results(0)
    build(coll, out, config, steps=["dynamics"], workers=1, progress=False)
    db = Database(out)
    assert db.has("dynamics") and db.steps["dynamics"]["grasps"] == db.grasp_counts().sum() > 0
    r = db.dynamic_results(0, 1.0)
    n = len(db.grasps(0, 1.0)["epsilon"])
    for protocol in ("paper", "squeeze"):
        held, dirs, reason = r[f"{protocol}_held"], r[f"{protocol}_directions"], r[f"{protocol}_reason"]
        assert len(held) == len(dirs) == len(reason) == n
        assert np.all((dirs >= 0) & (dirs <= 6)) and np.all(dirs[~held] == 0)
        assert all((why == "") == h for why, h in zip(reason, held))
    # A primitive has no published mass: the density's, and the store says so.
    assert db.dynamic_mass(0, 1.0) == pytest.approx(db.object_model(0, 1.0).mass)
    assert str(db.root["dynamics/mass_source"][0]) == "density"


def test_every_kth_model_of_a_source_is_built_before_the_limit_applies(tmp_path):
    from cgdb_mj.collections import parse_source

    names = [m.name for m in parse_source("primitives:1:0").models]
    out = tmp_path / "every.zarr"
    args = ["--source", "primitives:1:0", "--quiet", "--steps", "objects", "--every", "3", "--limit", "2"]
    assert main([*args, "--out", str(out)]) == 0
    assert Database(out).names == (names[0], names[3])
    assert Database(out).source_names == ["primitives (1 in 3)"]
    # The store records the sample as its source, and a resume without the same --every is refused.
    assert main([*args[:-4], "--limit", "2", "--out", str(out)]) == 2


def test_the_command_lines_default_codebook_follows_the_source_size(tmp_path):
    from cgdb_mj.build import LARGE_STORE, default_codebook

    assert default_codebook(LARGE_STORE - 1) == (1500, "affinity_propagation")
    assert default_codebook(LARGE_STORE) == (8000, "kmeans")
    # What the command records for a small source, and a size given on the command line wins.
    small = ["--source", "primitives:1:0", "--quiet", "--steps", "objects", "--limit", "1"]
    assert main([*small, "--out", str(tmp_path / "a.zarr")]) == 0
    config = Database(tmp_path / "a.zarr").config
    assert (config.n_words, config.codebook_method) == (1500, "affinity_propagation")
    assert main([*small, "--out", str(tmp_path / "b.zarr"), "--words", "64"]) == 0
    config = Database(tmp_path / "b.zarr").config
    assert (config.n_words, config.codebook_method) == (64, "affinity_propagation")
