"""Model sources: PSB layout and .cla classes, YCB, a folder of meshes, primitives, CLI syntax."""

from __future__ import annotations

import logging
import pickle
from pathlib import Path

import numpy as np
import pytest
import trimesh

from cgdb_mj.collections import (
    PRIMITIVE_CLASSES,
    Collection,
    ModelSpec,
    folder,
    parse_source,
    primitives,
    psb,
    read_cla,
    ycb,
    ycb_family,
)
from cgdb_mj.errors import CgdbInputError
from tests.conftest import PSB_ROOT, needs_psb

# --------------------------------------------------------------------------------------------
# PSB


@pytest.fixture(scope="module")
def psb_train() -> Collection:
    return psb(PSB_ROOT, "train")


@needs_psb
def test_psb_counts_and_missing(psb_train: Collection, caplog: pytest.LogCaptureFixture) -> None:
    assert psb_train.name == "psb:train"
    assert len(psb_train) == 644
    assert len(psb_train.missing) == 263
    assert len(set(psb_train.missing)) == 263
    listed = read_cla(PSB_ROOT / "benchmark" / "classification" / "v1" / "base" / "train.cla")
    assert len(listed) == 907
    found = {int(n[1:]) for n in psb_train.names()}
    assert found | {int(n[1:]) for n in psb_train.missing} == set(listed)
    assert not set(psb_train.names()) & set(psb_train.missing)
    ids = [int(n[1:]) for n in psb_train.names()]
    assert ids == sorted(ids)
    with caplog.at_level(logging.WARNING, logger="cgdb_mj.collections"):
        psb(PSB_ROOT)
    assert any("263" in r.getMessage() and "missing" in r.getMessage() for r in caplog.records)


@needs_psb
def test_psb_labels_and_load(psb_train: Collection) -> None:
    cla = PSB_ROOT / "benchmark" / "classification" / "v1"
    base = read_cla(cla / "base" / "train.cla")
    coarse_files = [cla / f"coarse{k}" / f"coarse{k}Train.cla" for k in (1, 2, 3)]
    n_coarse = sum(f.is_file() for f in coarse_files)
    for m in psb_train:
        assert m.source == "psb" and m.metric is False
        assert m.labels and m.labels[0] and m.labels[0] == base[int(m.name[1:])]
        assert m.path and Path(m.path).is_file()
        assert Path(m.path).parts[-3:] == (str(int(m.name[1:]) // 100), m.name, f"{m.name}.off")
    if n_coarse:
        # coarse2 leaves some models unclassified ("-1"), so not every model has every level.
        assert max(len(m.labels) for m in psb_train) == 1 + n_coarse
        assert all(len(m.labels) >= 2 for m in psb_train)
        assert "-1" not in {lab for m in psb_train for lab in m.labels}
    if coarse_files[2].is_file():
        assert all(m.labels[-1] in {"natural", "manmade"} for m in psb_train)
    labels = psb_train.labels()
    assert len(labels) == 644 and labels["m1298"] == "F117"

    mesh = psb_train["m1298"].load_mesh()
    assert isinstance(mesh, trimesh.Trimesh)
    assert len(mesh.faces) > 0 and mesh.vertices.shape[1] == 3


@needs_psb
def test_psb_errors(tmp_path: Path) -> None:
    with pytest.raises(CgdbInputError, match="split"):
        psb(PSB_ROOT, "validation")
    with pytest.raises(CgdbInputError, match="test.cla"):
        psb(PSB_ROOT, "test")  # only the train split is shipped
    with pytest.raises(CgdbInputError, match="does not exist"):
        psb(tmp_path / "nowhere")
    with pytest.raises(CgdbInputError, match="not a Princeton Shape Benchmark"):
        psb(tmp_path)
    with pytest.raises(CgdbInputError, match="unknown model 'm999999'"):
        psb(PSB_ROOT)["m999999"]


def _write_psb(root: Path) -> None:
    """A three-model PSB layout, one model missing on disk."""
    cla = root / "benchmark" / "classification" / "v1"
    (cla / "base").mkdir(parents=True)
    (cla / "base" / "test.cla").write_text(
        "PSB 1\n3 3\n\nthing 0 0\n\ncube thing 2\n5\n105\n\nball 0 1\n7\n"
    )
    (cla / "coarse1").mkdir()
    (cla / "coarse1" / "coarse1Test.cla").write_text(
        "PSB 1\n2 3\n\nsolid 0 2\n5\n7\n\n-1 0 1\n105\n"
    )
    for mid, mesh in ((5, trimesh.creation.box()), (105, trimesh.creation.box((1, 2, 3)))):
        d = root / "benchmark" / "db" / str(mid // 100) / f"m{mid}"
        d.mkdir(parents=True)
        mesh.export(d / f"m{mid}.off")


def test_psb_synthetic_layout(tmp_path: Path) -> None:
    _write_psb(tmp_path)
    c = psb(tmp_path, "test")
    assert c.name == "psb:test"
    assert c.names() == ["m5", "m105"]
    assert c.missing == ("m7",)
    assert c["m5"].labels == ("cube", "solid")
    assert c["m5"].label == "cube"  # the most specific (base) class, not a coarse level
    assert c["m105"].labels == ("cube",)  # "-1" at a coarse level means unclassified there
    assert np.allclose(c["m105"].load_mesh().extents, (1, 2, 3))
    # the benchmark/ folder itself is accepted as the root too
    assert psb(tmp_path / "benchmark", "test").names() == c.names()


def test_read_cla_rejects_garbage(tmp_path: Path) -> None:
    bad = tmp_path / "bad.cla"
    bad.write_text("hello\n")
    with pytest.raises(CgdbInputError, match="not a PSB .cla"):
        read_cla(bad)
    bad.write_text("PSB 1\n1 2\n\nx 0 2\n1\n")
    with pytest.raises(CgdbInputError, match="short of 1"):
        read_cla(bad)
    bad.write_text("PSB 1\n2 2\n\nx 0 2\n1\n\ny 0 1\n2\n")  # x's second id missing, y follows
    with pytest.raises(CgdbInputError, match="ids too few"):
        read_cla(bad)
    bad.write_text("PSB 1\n2 1\n\nx 0 0\n5\n")  # an id under a class that lists none
    with pytest.raises(CgdbInputError, match="outside a class"):
        read_cla(bad)


def test_read_cla_keeps_the_first_class_of_a_model_listed_twice(tmp_path: Path) -> None:
    twice = tmp_path / "twice.cla"
    twice.write_text("PSB 1\n2 1\n\nx 0 1\n5\n\ny 0 1\n5\n")
    assert read_cla(twice) == {5: "x"}


# --------------------------------------------------------------------------------------------
# A folder of meshes


def _make_folder(root: Path) -> None:
    (root / "sub").mkdir(parents=True)
    (root / ".hidden").mkdir()
    trimesh.creation.box((0.1, 0.2, 0.3)).export(root / "brick.stl")
    trimesh.creation.cylinder(radius=0.05, height=0.1).export(root / "can.obj")
    trimesh.creation.icosphere(2, radius=0.04).export(root / "sub" / "ball.off")
    trimesh.creation.box().export(root / ".hidden" / "skip.stl")
    scene = trimesh.Scene()
    scene.add_geometry(trimesh.creation.box((0.1, 0.1, 0.1)), node_name="a", geom_name="a")
    scene.add_geometry(
        trimesh.creation.box((0.1, 0.1, 0.1)),
        node_name="b",
        geom_name="b",
        transform=trimesh.transformations.translation_matrix((0.3, 0, 0)),
    )
    scene.export(root / "pair.glb")
    (root / "notes.txt").write_text("not a mesh")
    (root / "labels.csv").write_text(
        "name,label,comment\nbrick,box,x\ncan,cylinder,\nsub/ball,sphere,\nsub/ball,round,\n"
        "ghost,box,not on disk\n"
    )


def test_folder_names_labels_and_round_trip(
    tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    _make_folder(tmp_path)
    with caplog.at_level(logging.WARNING, logger="cgdb_mj.collections"):
        c = folder(tmp_path, labels=tmp_path / "labels.csv", metric=True)
    assert any("ghost" in r.getMessage() for r in caplog.records)
    assert c.name == f"folder:{tmp_path.resolve()}"
    assert c.names() == ["brick", "can", "pair", "sub/ball"]
    assert c["brick"].labels == ("box",)
    assert c["sub/ball"].labels == ("sphere", "round")
    assert c["pair"].labels == ()
    assert c.labels() == {"brick": "box", "can": "cylinder", "sub/ball": "sphere"}
    assert all(m.metric and m.source == "folder" for m in c)

    brick = c["brick"].load_mesh()
    assert np.allclose(brick.extents, (0.1, 0.2, 0.3))
    assert brick.is_watertight  # STL's per-triangle corners are merged back
    assert len(brick.vertices) == 8
    can = c["can"].load_mesh()
    assert np.allclose(can.extents, (0.1, 0.1, 0.1))
    assert np.allclose(c["sub/ball"].load_mesh().extents, 0.08, atol=1e-3)
    pair = c["pair"].load_mesh()  # a two-node scene is concatenated with its transforms
    assert len(pair.faces) == 24
    assert np.allclose(pair.extents, (0.4, 0.1, 0.1))

    unlabelled = folder(tmp_path)
    assert all(m.labels == () and not m.metric for m in unlabelled)


def test_folder_same_stem_different_suffix(tmp_path: Path) -> None:
    trimesh.creation.box().export(tmp_path / "a.stl")
    trimesh.creation.box().export(tmp_path / "a.obj")
    assert folder(tmp_path).names() == ["a.obj", "a.stl"]


def test_folder_labels_by_relative_file_path_and_without_repeats(tmp_path: Path) -> None:
    """A labels row may name a model by its file's relative path (``b.stl`` for the model ``b``);
    a repeated row adds no second copy of a label."""
    trimesh.creation.box().export(tmp_path / "b.stl")
    (tmp_path / "labels.csv").write_text("name,label\nb.stl,box\nb.stl,box\nb.stl,block\n")
    assert folder(tmp_path, labels=tmp_path / "labels.csv")["b"].labels == ("box", "block")


def test_folder_errors(tmp_path: Path) -> None:
    with pytest.raises(CgdbInputError, match="does not exist"):
        folder(tmp_path / "nowhere")
    (tmp_path / "empty").mkdir()
    (tmp_path / "empty" / "readme.txt").write_text("x")
    with pytest.raises(CgdbInputError, match=r"no mesh files \(.off, .obj"):
        folder(tmp_path / "empty")
    with pytest.raises(CgdbInputError, match="not a folder"):
        folder(tmp_path / "empty" / "readme.txt")
    trimesh.creation.box().export(tmp_path / "empty" / "b.stl")
    (tmp_path / "bad.csv").write_text("model,class\nb,box\n")
    with pytest.raises(CgdbInputError, match="name,label"):
        folder(tmp_path / "empty", labels=tmp_path / "bad.csv")
    with pytest.raises(CgdbInputError, match="labels file"):
        folder(tmp_path / "empty", labels=tmp_path / "none.csv")


def test_load_mesh_errors(tmp_path: Path) -> None:
    with pytest.raises(CgdbInputError, match="nope.off"):
        ModelSpec("x", "folder", (), False, str(tmp_path / "nope.off")).load_mesh()
    junk = tmp_path / "junk.off"
    junk.write_text("this is not an OFF file\n1 2\n")
    with pytest.raises(CgdbInputError, match="junk.off"):
        ModelSpec("x", "folder", (), False, str(junk)).load_mesh()
    with pytest.raises(CgdbInputError, match="source"):
        ModelSpec("x", "shapenet", (), False, None)
    points = tmp_path / "points.off"
    points.write_text("OFF\n3 0 0\n0 0 0\n1 0 0\n0 1 0\n")  # vertices, no faces
    with pytest.raises(CgdbInputError, match="no triangles"):
        ModelSpec("x", "folder", (), False, str(points)).load_mesh()


# --------------------------------------------------------------------------------------------
# YCB


def test_ycb() -> None:
    c = ycb()
    assert c.name == "ycb" and len(c) == 78
    assert c.names() == sorted(c.names())
    assert all(m.metric and m.source == "ycb" and Path(m.path).is_file() for m in c)
    labels = c.labels()
    cups = [n for n in c.names() if n.startswith("065-")]
    assert len(cups) == 10 and {labels[n] for n in cups} == {"cups"}
    duplo = [n for n in c.names() if n.startswith("073-")]
    assert len(duplo) == 7 and {labels[n] for n in duplo} == {"lego_duplo"}
    assert labels["025_mug"] == "mug"
    assert labels["072-c_toy_airplane"] == "toy_airplane"
    assert labels["043_phillips_screwdriver"] == "phillips_screwdriver"
    assert len(set(labels.values())) == 57
    mug = c["025_mug"].load_mesh()
    assert len(mug.faces) > 1000
    assert 0.05 < mug.extents.max() < 0.2  # metres


def test_ycb_family() -> None:
    assert ycb_family("065-a_cups") == "cups"
    assert ycb_family("002_master_chef_can") == "master_chef_can"
    assert ycb_family("019_pitcher_base") == "pitcher_base"
    assert ycb_family("070-b_colored_wood_blocks") == "colored_wood_blocks"
    assert ycb_family("099_widget_b") == "widget"


# --------------------------------------------------------------------------------------------
# Primitives


def test_primitives_deterministic_and_sized() -> None:
    a, b, other = primitives(2, seed=7), primitives(2, seed=7), primitives(2, seed=8)
    assert a == b and len(a) == 2 * len(PRIMITIVE_CLASSES)
    assert {m.labels[0] for m in a} == set(PRIMITIVE_CLASSES)
    assert a.names()[:2] == ["box_000", "box_001"]
    for ma, mb, mo in zip(a, b, other):
        assert ma.name == mo.name and ma.source == "primitives" and ma.metric and ma.path is None
        va, vb = ma.load_mesh().vertices, mb.load_mesh().vertices
        assert np.array_equal(va, vb)
        mesh = ma.load_mesh()
        assert np.array_equal(mesh.vertices, va)  # regeneration needs no randomness
        assert mesh.is_watertight
        assert np.all(mesh.extents > 0.03) and np.all(mesh.extents < 0.30), (ma.name, mesh.extents)
        assert np.allclose(mesh.bounds.mean(axis=0), 0, atol=1e-9)
        assert ma.params != mo.params
    va, vo = a["box_000"].load_mesh().vertices, other["box_000"].load_mesh().vertices
    assert not np.array_equal(va, vo)
    # Each shape has the size its params say (z the axis of revolution): a box its extents, a
    # cylinder or cone its diameter across x and y (32 sections: vertices on both axes) and its
    # height along z, an ellipsoid twice its semi-axes (the icosphere has a vertex on each axis).
    for m in a:
        p, ext = m.param_dict(), m.load_mesh().extents
        expected = {"box": lambda: (p["x"], p["y"], p["z"]),
                    "cylinder": lambda: (2 * p["radius"], 2 * p["radius"], p["height"]),
                    "cone": lambda: (2 * p["radius"], 2 * p["radius"], p["height"]),
                    "sphere": lambda: (2 * p["rx"], 2 * p["ry"], 2 * p["rz"])}.get(m.label)
        if expected:
            assert np.allclose(ext, expected(), atol=1e-9), (m.name, ext, p)
        if m.label == "mug":
            # The handle is a ring in the xz plane: what sticks out of the body (x > radius) is
            # no wider in y than the ring's tube.
            v = m.load_mesh().vertices
            body_x = v[:, 0].min() + p["radius"]  # the body's axis
            handle = v[v[:, 0] > body_x + p["radius"] + 1e-9]
            assert len(handle) and np.abs(handle[:, 1]).max() <= p["handle_thickness"] + 1e-9, m.name
    # one stream per class: more models per class extend, not reshuffle
    assert primitives(3, seed=7)["torus_001"] == a["torus_001"]


def test_primitives_pickle_and_errors() -> None:
    c = primitives(1)
    spec = c["mug_000"]
    again = pickle.loads(pickle.dumps(spec))
    assert again == spec and hash(again) == hash(spec)
    assert np.array_equal(again.load_mesh().vertices, spec.load_mesh().vertices)
    assert pickle.loads(pickle.dumps(c))["l_shape_000"] == c["l_shape_000"]
    with pytest.raises(CgdbInputError, match="n_per_class"):
        primitives(0)
    with pytest.raises(CgdbInputError, match="seed"):
        primitives(1, seed=-1)
    with pytest.raises(CgdbInputError, match="twice"):
        Collection("dup", (spec, spec))


# --------------------------------------------------------------------------------------------
# parse_source


def test_parse_source_forms(tmp_path: Path) -> None:
    p = parse_source("primitives")
    assert len(p) == 4 * len(PRIMITIVE_CLASSES)
    assert len(parse_source("primitives:2")) == 2 * len(PRIMITIVE_CLASSES)
    assert parse_source("primitives:2:5") == primitives(2, 5)
    assert len(parse_source("ycb")) == 78
    _make_folder(tmp_path / "models")
    f = parse_source(f"folder:{tmp_path / 'models'}")
    assert f["brick"].labels == ("box",)  # labels.csv inside the folder is picked up
    assert not any(m.metric for m in f)  # unit-less unless said otherwise
    fm = parse_source(f"folder:{tmp_path / 'models'}:metric")
    assert fm.names() == f.names() and all(m.metric for m in fm)
    _write_psb(tmp_path / "psb")
    t = parse_source(f"psb:{tmp_path / 'psb'}:test")
    assert t.name == "psb:test" and t.missing == ("m7",)


@needs_psb
def test_parse_source_psb() -> None:
    assert len(parse_source(f"psb:{PSB_ROOT}")) == 644
    assert len(parse_source(f"psb:{PSB_ROOT}:train")) == 644


def test_parse_source_errors(tmp_path: Path) -> None:
    with pytest.raises(CgdbInputError) as e:
        parse_source("shapenet:/data")
    msg = str(e.value)
    assert "shapenet" in msg and "\n" not in msg
    for form in ("psb:PATH", "ycb", "folder:PATH", "primitives[:N[:SEED]]"):
        assert form in msg
    for bad in ("psb", "folder:", "ycb:x", ""):
        with pytest.raises(CgdbInputError, match="unknown model source"):
            parse_source(bad)
    with pytest.raises(CgdbInputError, match="SEED"):
        parse_source("primitives:2:x")
    with pytest.raises(CgdbInputError, match=r"use primitives\[:N\[:SEED\]\]"):
        parse_source("primitives:2:5:9")
    # every model listed but none on disk: an empty collection is an error
    cla = tmp_path / "benchmark" / "classification" / "v1" / "base"
    cla.mkdir(parents=True)
    (cla / "train.cla").write_text("PSB 1\n1 1\n\nx 0 1\n3\n")
    (tmp_path / "benchmark" / "db").mkdir()
    with pytest.raises(CgdbInputError, match="no models"):
        parse_source(f"psb:{tmp_path}")
