"""recode: a store copied with another codebook keeps everything else and can be resumed."""

import json
from dataclasses import replace

import numpy as np
import pytest
import zarr

from cgdb_mj.build import build, work_dir
from cgdb_mj.collections import primitives
from cgdb_mj.database import BuildConfig, Database
from cgdb_mj.descriptors import pack_bags
from cgdb_mj.errors import CgdbInputError
from cgdb_mj.planner import PlannerConfig
from cgdb_mj.recode import main, recode

CONFIG = BuildConfig(codebook_method="kmeans", n_words=64, planner=PlannerConfig(max_candidates=40))


@pytest.fixture(scope="module")
def store(tmp_path_factory):
    out = tmp_path_factory.mktemp("recode") / "prims.zarr"
    return build(primitives(1, seed=2), out, CONFIG, workers=2, progress=False)


def test_recoded_store_has_new_words_and_the_same_grasps(store, tmp_path):
    out = recode(store, tmp_path / "k32.zarr", n_words=32, command=["python -m cgdb_mj.recode", "..."])
    old, new = Database(store), Database(out)
    assert old.codebook().words.shape[0] == 64, "the source store is left as it was"
    assert new.codebook().words.shape == (32, 128) and new.config.n_words == 32
    for i in (0, len(new) - 1):
        expected = pack_bags(new.codebook().bags(*new.view_features(i)))
        np.testing.assert_array_equal(new.bags()[i], expected)
    for name in new.names:
        a, b = old.grasps(name), new.grasps(name)
        np.testing.assert_array_equal(a["T_object_palm"], b["T_object_palm"])
        np.testing.assert_array_equal(a["epsilon"], b["epsilon"])
    assert new.provenance["codebook"]["recoded_from"] == str(store.resolve())
    assert new.provenance["grasps"] == old.provenance["grasps"]
    assert new.verify()["arrays"] == old.verify()["arrays"]


def test_a_recode_takes_the_descriptor_space_given_and_keeps_the_settings_not_given(store, tmp_path, capsys):
    """Settings left None keep the store's (`recode`): --descriptor sift alone gives a raw-SIFT
    codebook of the store's size and method, recorded in the copy's configuration and steps."""
    out = tmp_path / "sift.zarr"
    assert main([str(store), "--out", str(out), "--descriptor", "sift"]) == 0
    line = json.loads(capsys.readouterr().out)
    assert line["config"] == {"n_words": CONFIG.n_words, "codebook_method": "kmeans", "codebook_descriptor": "sift"}
    new = Database(out)
    assert new.codebook().descriptor == "sift" and new.codebook().method == "kmeans"
    assert new.codebook().words.shape == (CONFIG.n_words, 128) and new.config.codebook_descriptor == "sift"
    assert new.steps["codebook"] == line["codebook"] == {"complete": True, "words": CONFIG.n_words}
    assert Database(store).codebook().descriptor == "rootsift"


def test_a_build_resumed_on_the_recoded_store_takes_its_new_settings(store, tmp_path):
    out = recode(store, tmp_path / "k32.zarr", n_words=32)
    stamp = zarr.open_group(str(out), mode="r")["codebook/words"][:]
    build(primitives(1, seed=2), out, replace(CONFIG, n_words=32), workers=1, progress=False)
    np.testing.assert_array_equal(zarr.open_group(str(out), mode="r")["codebook/words"][:], stamp)
    # Resumed with another codebook than the one it holds: the refusal names the setting.
    with pytest.raises(CgdbInputError, match=f"another source or configuration .*n_words: 32 there, {CONFIG.n_words} now"):
        build(primitives(1, seed=2), out, CONFIG, workers=1, progress=False)


def test_bad_recodes_are_one_line_errors_and_leave_nothing(store, tmp_path, capsys):
    assert main([str(store), "--out", str(store)]) == 2
    assert "exists" in capsys.readouterr().err
    with pytest.raises(CgdbInputError, match="n_words"):
        recode(store, tmp_path / "bad.zarr", n_words=0)
    assert not (tmp_path / "bad.zarr").exists()
    assert main([str(tmp_path / "nowhere.zarr"), "--out", str(tmp_path / "x.zarr")]) == 2
    assert "nowhere.zarr" in capsys.readouterr().err
    bare = build(primitives(1, seed=2), tmp_path / "bare.zarr", CONFIG, steps=["objects"], workers=1, progress=False)
    with pytest.raises(CgdbInputError, match="no views"):
        recode(bare, tmp_path / "y.zarr", n_words=8)
    assert main([str(store), "--out", str(store / "inner.zarr")]) == 2
    assert "inside" in capsys.readouterr().err
    # A build folder of that name: a build resumed on the copy would take its staged results.
    work_dir(tmp_path / "z.zarr").mkdir()
    with pytest.raises(CgdbInputError, match="an earlier build's work folder"):
        recode(store, tmp_path / "z.zarr", n_words=8)
    assert not (tmp_path / "z.zarr").exists()


def test_a_recode_that_fails_midway_leaves_no_store(store, tmp_path, monkeypatch):
    import cgdb_mj.build

    def fail(*args, **kwargs):
        raise MemoryError("the codebook did not fit")

    monkeypatch.setattr(cgdb_mj.build, "_build_codebook", fail)
    with pytest.raises(MemoryError):
        recode(store, tmp_path / "half.zarr", n_words=16)
    assert list(tmp_path.iterdir()) == []
    assert Database(store).codebook().words.shape[0] == 64
