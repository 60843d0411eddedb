"""Shared fixtures: one hand, procedural objects, and a private coacd cache per test session."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest
import trimesh


@pytest.fixture(scope="session", autouse=True)
def _private_cache(tmp_path_factory):
    # Tests never read or fill the user's cache (and CI's shared/ is read-only).
    os.environ["CGDB_MJ_CACHE"] = str(tmp_path_factory.mktemp("cache"))
    yield


@pytest.fixture(scope="session")
def hand():
    from cgdb_mj import BarrettHand

    return BarrettHand()


def make_object(mesh: trimesh.Trimesh, name: str):
    from cgdb_mj import ObjectModel

    return ObjectModel.from_mesh(mesh, name)


@pytest.fixture(scope="module")
def box():
    """A 6 x 6 x 10 cm box about the origin: the objects' grasping tests close on."""
    return make_object(trimesh.creation.box((0.06, 0.06, 0.10)), "box")


def palm_above(height: float, roll: float = 0.0) -> np.ndarray:
    """T_object_palm with the palm at z = height looking down (approach -z of the object frame)."""
    c, s = np.cos(roll), np.sin(roll)
    T = np.eye(4)
    T[:3, :3] = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]]) @ np.diag([1.0, -1.0, -1.0])
    T[2, 3] = height
    return T


PSB_ROOT = Path(os.environ.get("CGDB_MJ_PSB") or Path(__file__).resolve().parents[2] / "shared" / "psb")
# Where the PSB must be there (CI, beside ../shared/psb: CGDB_MJ_REQUIRE_PSB=1) its tests run and
# fail without it; elsewhere they are skipped, and `pytest -rs` (the default options) says why.
needs_psb = pytest.mark.skipif(
    not (PSB_ROOT / "benchmark" / "classification" / "v1" / "base" / "train.cla").is_file()
    and os.environ.get("CGDB_MJ_REQUIRE_PSB") != "1",
    reason=f"Princeton Shape Benchmark not found at {PSB_ROOT} (set CGDB_MJ_PSB)",
)


def store_without_step(store, copy: Path, step: str) -> Path:
    """A copy of ``store`` at ``copy`` whose attrs no longer record the build ``step`` as done."""
    import shutil

    import zarr

    shutil.copytree(store, copy)
    root = zarr.open_group(str(copy), mode="r+")
    steps = dict(root.attrs["steps"])
    steps.pop(step)
    root.attrs["steps"] = steps
    return copy


@pytest.fixture(scope="module")
def mug_views():
    """Two depth images of the mug from nearby viewpoints (the simulated sensor's camera), its
    intrinsics and the camera poses (object frame): input for the depth checks."""
    from cgdb_mj.database import Database
    from cgdb_mj.demo import DEFAULT_DATABASE
    from cgdb_mj.sensor import SENSOR
    from cgdb_mj.views import DepthRenderer, look_at

    obj = Database(DEFAULT_DATABASE).object_model("025_mug", 1.0)
    poses = np.stack([look_at(obj.center_of_mass + 0.45 * np.asarray(d) / np.linalg.norm(d), obj.center_of_mass)
                      for d in ([1.0, 0.2, 0.5], [0.9, 0.5, 0.6])])
    with DepthRenderer(obj, params=SENSOR) as r:
        return [r.render(T) for T in poses], SENSOR.K.copy(), poses


def table_figures(rows: list[str]) -> list[list[str]]:
    """The figure cells (bold kept) of the README headline table's markdown rows, the set and
    planner columns dropped."""
    return [[c.strip() for c in row.strip().strip("|").split("|")][2:] for row in rows]
