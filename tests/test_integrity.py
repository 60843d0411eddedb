"""A damaged store gives one CgdbInputError naming the array, on open or on first read, never data."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import zarr

from cgdb_mj.database import Database, write_array
from cgdb_mj.demo import DEFAULT_DATABASE
from cgdb_mj.errors import CgdbInputError
from cgdb_mj.integrity import FORMAT, upgrade


@pytest.fixture
def store(tmp_path) -> Path:
    """A copy of the default database, to damage."""
    out = tmp_path / "ycb.zarr"
    shutil.copytree(DEFAULT_DATABASE, out)
    return out


def chunk(store: Path, array: str) -> Path:
    files = sorted(p for p in (store / array / "c").rglob("*") if p.is_file())
    assert files, array
    return files[0]


def test_the_default_database_is_checksummed_and_verifies():
    db = Database(DEFAULT_DATABASE)
    summary = db.verify()
    assert summary["arrays"] >= 50 and summary["chunks"] >= summary["arrays"] - 5
    root = zarr.open_group(str(DEFAULT_DATABASE), mode="r")
    assert root.attrs["format"] == FORMAT
    for _, arr in root["grasps"].arrays():
        assert "crc32c" in [c["name"] for c in arr.metadata.to_dict()["codecs"]]


@pytest.mark.parametrize("array", ["grasps/epsilon", "caps/2/packed", "mesh/vertices", "models/name"])
def test_a_deleted_chunk_is_an_error_on_open_never_a_fill_value(store, array):
    chunk(store, array).unlink()
    with pytest.raises(CgdbInputError, match=f"{array} has 1 of its 1 chunks missing"):
        Database(store)


@pytest.mark.parametrize("array, read", [
    ("grasps/epsilon", lambda db: db.grasps("025_mug")),
    ("mesh/vertices", lambda db: db.mesh("025_mug")),
    ("caps/2/packed", lambda db: db.capsets(np.pi)),
])
def test_a_truncated_or_flipped_chunk_is_an_error_on_first_read(store, array, read):
    path = chunk(store, array)
    data = bytearray(path.read_bytes())
    flipped = store.with_name("flipped.zarr")
    shutil.copytree(store, flipped)
    path.write_bytes(bytes(data[: len(data) // 2]))
    data[len(data) // 3] ^= 0x10
    chunk(flipped, array).write_bytes(bytes(data))
    for damaged in (store, flipped):
        db = Database(damaged)  # open reads neither
        with pytest.raises(CgdbInputError, match=f"array {array} cannot be read"):
            read(db)
        with pytest.raises(CgdbInputError, match=f"array {array}"):
            db.verify()


def test_a_deleted_array_and_corrupt_metadata_are_errors_on_open(store):
    shutil.rmtree(store / "models" / "labels")
    with pytest.raises(CgdbInputError, match="models/labels is missing"):
        Database(store)
    shutil.rmtree(store)
    shutil.copytree(DEFAULT_DATABASE, store)
    (store / "caps" / "2" / "packed" / "zarr.json").write_text('{"shape": [69, 60')
    with pytest.raises(CgdbInputError, match="caps/2/packed is missing or its metadata unreadable"):
        Database(store)
    (store / "zarr.json").write_text("{not json")
    with pytest.raises(CgdbInputError, match=r"root metadata \(zarr.json\) is unreadable"):
        Database(store)


def test_offsets_and_counts_that_disagree_are_errors_on_open(store):
    root = zarr.open_group(str(store), mode="a")
    vo = root["mesh/vertex_offsets"][:]
    write_array(root["mesh"], "vertex_offsets", np.concatenate([vo[:5], vo[6:7], vo[5:6], vo[7:]]))
    with pytest.raises(CgdbInputError, match="offsets mesh/vertex_offsets decrease at row 5"):
        Database(store)
    write_array(root["mesh"], "vertex_offsets", vo[:-1])
    with pytest.raises(CgdbInputError, match=r"mesh/vertex_offsets has shape \(69,\), the layout wants \(70,\)"):
        Database(store)
    write_array(root["mesh"], "vertex_offsets", vo)
    write_array(root["grasps"], "closures", root["grasps/closures"][:-1])
    with pytest.raises(CgdbInputError, match=r"grasps/closures has shape \(68, 4\), the layout wants \(69, 4\)"):
        Database(store)
    write_array(root["grasps"], "closures", np.zeros((69, 4), np.int64))
    Database(store)  # shapes agree: only the full check reads the values
    with pytest.raises(CgdbInputError, match="more grasps stored than closures"):
        Database(store).verify()
    off = root["grasps/offsets"][:]
    write_array(root["grasps"], "offsets", off + 1)
    with pytest.raises(CgdbInputError, match="offsets grasps/offsets do not start at 0"):
        Database(store).grasps(0)


def test_offsets_that_stop_short_or_leave_a_model_no_part_are_errors_on_open(store):
    """CSR offsets end at their values' length (the module docstring), and every model has a
    convex part to simulate."""
    root = zarr.open_group(str(store), mode="a")
    vo = root["mesh/vertex_offsets"][:]
    write_array(root["mesh"], "vertex_offsets", np.concatenate([vo[:-1], vo[-1:] - 1]))  # the last vertex left out
    with pytest.raises(CgdbInputError, match=rf"mesh/vertex_offsets end at {vo[-1] - 1}, not at the length of mesh/vertices \({vo[-1]}\)"):
        Database(store)
    write_array(root["mesh"], "vertex_offsets", vo)
    mo = root["parts/model_offsets"][:]
    write_array(root["parts"], "model_offsets", np.concatenate([[0], mo[:1], mo[2:]]))  # the first model's parts given to the second
    with pytest.raises(CgdbInputError, match="parts/model_offsets give a model no convex part"):
        Database(store)


@pytest.mark.parametrize("array", ["grasps/dofs", "hands/panda/grasps/T_object_palm", "dynamics/paper_held",
                                   "hands/inspire/dynamics/squeeze_epsilon"])
def test_a_per_grasp_array_a_row_short_is_an_error_on_open(store, array):
    # Its rows are the grasps (grasps/epsilon's length): one short, every later grasp would read its neighbour's row.
    root = zarr.open_group(str(store), mode="a")
    group, _, leaf = array.rpartition("/")
    data = root[array][:]
    write_array(root[group], leaf, data[:-1])
    want = rf"\({len(data)},\)" if data.ndim == 1 else rf"\({len(data)}, "  # a 1-tuple written as one
    with pytest.raises(CgdbInputError, match=rf"array {array} has shape \({len(data) - 1},.*the layout wants {want}"):
        Database(store)


def test_an_array_written_without_checksums_is_an_error_on_open(store):
    from zarr.codecs import ZstdCodec

    root = zarr.open_group(str(store), mode="a")
    eps = root["grasps/epsilon"][:]
    root["grasps"].create_array("epsilon", shape=eps.shape, dtype=eps.dtype, compressors=(ZstdCodec(),),
                                overwrite=True)[...] = eps
    with pytest.raises(CgdbInputError, match="array grasps/epsilon has no checksums"):
        Database(store)


def _face_index(root, value):
    faces = root["mesh/faces"][:]
    faces[0, 0] = value(root["mesh/vertex_offsets"][:])
    write_array(root["mesh"], "faces", faces)


def _edit(name, change):
    def apply(root):
        group, _, leaf = name.rpartition("/")
        data = root[name][:]
        change(data)
        write_array(root[group], leaf, data)
    return apply


@pytest.mark.parametrize("damage, message", [
    # Face indices are local to their model: the first model's vertex count is the next model's first vertex.
    (lambda root: _face_index(root, lambda vo: vo[1] - vo[0]), "mesh/faces holds vertex indices outside their mesh"),
    (lambda root: _face_index(root, lambda vo: -1), "mesh/faces holds vertex indices outside their mesh"),
    (_edit("grasps/standoff", lambda a: a.__setitem__(0, np.inf)), "grasps/standoff holds 1 values that are not finite"),
    (_edit("models/name", lambda a: a.__setitem__(1, a[0])), "models/name holds empty or repeated model names"),
    (_edit("scales/mass", lambda a: a.__setitem__((0, 0), 0.0)), "scales/mass holds values that are not > 0"),
    (_edit("hands/panda/grasps/epsilon", lambda a: a.__setitem__(0, 0.0)), "epsilon holds stored grasps that are not in form closure"),
    (_edit("bags/sizes", lambda a: a.__setitem__((0, 0), a[0, 0] + 1)), "bags/sizes disagrees with the bags of bags/packed"),
], ids=["face-past-its-mesh", "face-negative", "inf", "repeated-name", "zero-mass", "zero-epsilon", "bag-size"])
def test_verify_finds_values_the_layout_forbids(store, damage, message):
    """Shapes and offsets agree (the store opens), but the values break the layout's rules."""
    damage(zarr.open_group(str(store), mode="a"))
    db = Database(store)
    with pytest.raises(CgdbInputError, match=message):
        db.verify()


def test_an_older_store_is_refused_with_the_fix_and_upgrade_keeps_every_value(store):
    # The older format: the same arrays without checksums.
    root = zarr.open_group(str(store), mode="a")
    old = zarr.open_group(str(store.with_name("old.zarr")), mode="w")
    old.attrs.update({**dict(root.attrs), "format": "cgdb_mj.database/1"})
    for name, arr in root.members(max_depth=None):
        if isinstance(arr, zarr.Group):
            old.require_group(name).attrs.update(dict(arr.attrs))
        else:
            parent, _, leaf = name.rpartition("/")
            data = arr[...]
            new = (old.require_group(parent) if parent else old).create_array(
                leaf, shape=data.shape, dtype=str if data.dtype.kind in "OUT" else data.dtype, chunks=arr.chunks)
            if data.size:
                new[...] = data
    old_path = store.with_name("old.zarr")
    with pytest.raises(CgdbInputError, match="older format.*upgrade"):
        Database(old_path)
    arrays = sum(not isinstance(a, zarr.Group) for _, a in root.members(max_depth=None))
    assert arrays > 100  # the Barrett's arrays and two more hands'
    assert upgrade(old_path) == {"arrays": arrays, "identical": True}
    a, b = Database(old_path), Database(store)
    assert a.verify() == b.verify()
    for name, arr in root.members(max_depth=None):
        if not isinstance(arr, zarr.Group):
            np.testing.assert_array_equal(zarr.open_group(str(old_path), mode="r")[name][...], arr[...], err_msg=name)


def test_the_verify_command_names_the_damage(store):
    cmd = [sys.executable, "-m", "cgdb_mj.database", "verify", str(store)]
    ok = subprocess.run(cmd, capture_output=True, text=True, timeout=120)
    arrays = sum(not isinstance(a, zarr.Group) for _, a in zarr.open_group(str(store), mode="r").members(max_depth=None))
    assert ok.returncode == 0 and json.loads(ok.stdout)["verify"]["arrays"] == arrays
    path = chunk(store, "grasps/epsilon")
    data = bytearray(path.read_bytes())
    data[-6] ^= 1
    path.write_bytes(bytes(data))
    bad = subprocess.run(cmd, capture_output=True, text=True, timeout=120)
    assert bad.returncode == 2 and "grasps/epsilon" in bad.stderr and "Traceback" not in bad.stderr


@pytest.mark.parametrize("array, data_type", [("grasps/epsilon", "int64"), ("scales/mass", "int64"),
                                              ("hands/panda/grasps/dofs", "uint64"), ("models/metric", "float64"),
                                              ("dynamics/squeeze_held", "int8")])
def test_metadata_declaring_another_data_type_is_damage_not_data(store, array, data_type):
    # The bytes and checksums unchanged, only the declared type: read as it, float64 grasp
    # qualities become integers around 1e18 and the planner would rank on them.
    meta = store / array / "zarr.json"
    doc = json.loads(meta.read_text())
    doc["data_type"] = data_type
    meta.write_text(json.dumps(doc))
    with pytest.raises(CgdbInputError, match=f"array {array} declares data type '{data_type}'"):
        Database(store)


@pytest.mark.parametrize("array", ["grasps/epsilon", "parts/vertex_offsets", "mesh/vertices"])
def test_metadata_declaring_an_array_with_no_axis_is_damage(store, array):
    # Found by the fuzz: a shape of () raised IndexError from the layout check.
    meta = store / array / "zarr.json"
    doc = json.loads(meta.read_text())
    doc["shape"] = []
    meta.write_text(json.dumps(doc))
    with pytest.raises(CgdbInputError, match=rf"array {array} has shape \(\)"):
        Database(store)


def test_unreadable_group_metadata_is_damage(store):
    (store / "grasps" / "zarr.json").write_text("{not json")
    with pytest.raises(CgdbInputError, match="group grasps has unreadable metadata"):
        Database(store)


def test_every_array_of_the_default_database_has_the_kind_the_layout_gives():
    from cgdb_mj.integrity import _kind_of, expected_kind, walk

    root = zarr.open_group(str(DEFAULT_DATABASE), mode="r")
    kinds = {name: (expected_kind(name), _kind_of(json.loads((DEFAULT_DATABASE / name / "zarr.json").read_text())["data_type"]))
             for name, a in walk(root) if isinstance(a, zarr.Array)}
    assert len(kinds) == 121 and all(want == got for want, got in kinds.values()), kinds
    assert {want for want, _ in kinds.values()} == {"float", "integer", "bool", "string"}
