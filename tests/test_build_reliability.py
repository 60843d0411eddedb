"""The build: a model that hangs is rejected for its time limit, a foreign work folder is never
deleted, Dask is checked before anything is written, each step records what wrote it."""

from __future__ import annotations

import json
import subprocess
import time
from pathlib import Path

import numpy as np
import pytest
import trimesh

from cgdb_mj.build import WORK_MARKER, build, main, work_dir
from cgdb_mj.collections import folder, primitives
from cgdb_mj.database import Database
from cgdb_mj.errors import CgdbInputError


def triangle_soup(n: int = 100, seed: int = 0) -> trimesh.Trimesh:
    """``n`` random, unconnected triangles in a 10 cm cube: coacd runs on it for many minutes."""
    v = np.random.default_rng(seed).random((3 * n, 3)) * 0.1
    return trimesh.Trimesh(v, np.arange(3 * n).reshape(n, 3), process=False)


# A build that never gives up on the hung model would loop: the test fails at 3 min instead.
@pytest.mark.timeout(180)
def test_a_model_that_hangs_coacd_is_rejected_for_its_time_limit_and_the_build_goes_on(tmp_path):
    src = tmp_path / "meshes"
    src.mkdir()
    triangle_soup().export(src / "soup.stl")
    trimesh.creation.box((0.05, 0.04, 0.03)).export(src / "box.stl")
    (src / "labels.csv").write_text("name,label\nsoup,junk\nbox,box\n")
    t = time.perf_counter()
    out = build(folder(str(src)), tmp_path / "db.zarr", steps=["objects"], workers=2, progress=False,
                model_timeout=8.0)
    assert time.perf_counter() - t < 90
    db = Database(out)
    assert db.names == ("box",)
    assert "exceeded the per-model time limit of 8 s in the objects step" in db.rejected["soup"]
    assert not (work_dir(out) / "running").exists()
    prov = db.root.attrs["provenance"]["objects"]
    assert prov["model_timeout"] == 8.0 and prov["versions"]["coacd"] and prov["versions"]["zarr"]
    # Run from a git checkout (an editable install, as here and in CI), the step names the commit.
    import cgdb_mj

    repo = Path(cgdb_mj.__file__).resolve().parent.parent
    if (repo / ".git").exists():
        head = subprocess.run(["git", "-C", str(repo), "rev-parse", "HEAD"], capture_output=True, text=True).stdout.strip()
        assert prov["versions"]["cgdb_mj_commit"].split("+")[0] == head


def test_a_foreign_work_folder_is_never_deleted(tmp_path):
    out = tmp_path / "db.zarr"
    work = work_dir(out)
    work.mkdir()
    (work / "notes.txt").write_text("mine")
    with pytest.raises(CgdbInputError, match="not a cgdb_mj build's work folder"):
        build(primitives(1, seed=0), out, steps=["objects"], workers=1, progress=False)
    assert (work / "notes.txt").read_text() == "mine" and not out.exists()
    # A folder without the marker is taken for an older build's only when it holds nothing but
    # what a build writes there: a log.jsonl beside one's own files does not make it a build's.
    (work / "log.jsonl").write_text("")
    with pytest.raises(CgdbInputError, match="not a cgdb_mj build's work folder"):
        build(primitives(1, seed=0), out, steps=["objects"], workers=1, progress=False)
    assert (work / "notes.txt").read_text() == "mine" and not out.exists()


def test_a_build_marks_its_work_folder_and_records_its_command(tmp_path, capsys):
    out = tmp_path / "db.zarr"
    assert main(["--source", "primitives:1:0", "--out", str(out), "--steps", "objects", "--workers", "2",
                 "--quiet", "--limit", "2", "--model-timeout", "0"]) == 0
    assert (work_dir(out) / WORK_MARKER).is_file()
    prov = Database(out).root.attrs["provenance"]["objects"]
    assert prov["command"][:3] == ["python -m cgdb_mj.build", "--source", "primitives:1:0"]
    assert prov["model_timeout"] is None  # --model-timeout 0: no limit
    # `python -m cgdb_mj.database info` shows it to whoever finds the store.
    from cgdb_mj.database import main as database_main

    capsys.readouterr()
    assert database_main(["info", str(out)]) == 0
    info = json.loads(capsys.readouterr().out)["info"]
    assert info["models"] == 2 and info["provenance"]["objects"]["command"] == prov["command"]
    # The store deleted, its own work folder is cleared for a new build at the same path.
    import shutil

    shutil.rmtree(out)
    (work_dir(out) / "log.jsonl").write_text("")
    assert main(["--source", "primitives:1:0", "--out", str(out), "--steps", "objects", "--workers", "2",
                 "--quiet", "--limit", "2"]) == 0


@pytest.mark.parametrize("args, message", [
    (["--model-timeout", "-1"], "--model-timeout -1"),
    (["--model-timeout", "nan"], "--model-timeout nan"),
    (["--workers", "0"], "--workers 0"),
])
def test_bad_build_options_are_one_line_errors_before_anything_is_written(tmp_path, capsys, args, message):
    out = tmp_path / "db.zarr"
    assert main(["--source", "primitives:1:0", "--out", str(out), "--quiet", *args]) == 2
    err = capsys.readouterr().err.strip()
    assert message in err and "\n" not in err and not out.exists()


@pytest.mark.parametrize("kwargs, message", [
    (dict(model_timeout=0), "model_timeout=0: give a number of seconds > 0"),
    (dict(model_timeout=-5.0), "model_timeout=-5.0"),
    (dict(workers=0), "workers=0: give at least 1"),
    (dict(workers=2.0), "workers=2.0"),
    (dict(models=0), "is empty: nothing to build"),
])
def test_bad_build_arguments_are_refused_before_anything_is_written(tmp_path, kwargs, message):
    from cgdb_mj.collections import Collection

    coll = primitives(1, seed=0)
    if kwargs.pop("models", None) == 0:
        coll = Collection("nothing", [], coll.missing)
    out = tmp_path / "db.zarr"
    with pytest.raises(CgdbInputError, match=message):
        build(coll, out, steps=["objects"], progress=False, **kwargs)
    assert not out.exists() and not work_dir(out).exists()


def test_a_missing_dask_is_found_before_the_store_is_created(tmp_path, monkeypatch):
    import sys

    monkeypatch.setitem(sys.modules, "distributed", None)  # as if Dask were not installed
    out = tmp_path / "db.zarr"
    with pytest.raises(CgdbInputError, match="needs Dask distributed"):
        build(primitives(1, seed=0), out, scheduler="tcp://127.0.0.1:1", progress=False)
    assert not out.exists() and not work_dir(out).exists()
