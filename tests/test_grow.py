"""Growing a store (cgdb_mj.grow): models added to a finished store (after an interrupted append)
are stored as a build of them alone would store them, the models already there keep their bytes,
the grown store matches and verifies, and models come out again."""

from __future__ import annotations

import json
import re
import shutil
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import zarr

from cgdb_mj.build import build
from cgdb_mj.build import main as build_main
from cgdb_mj.collections import Collection, primitives
from cgdb_mj.database import BuildConfig, Database
from cgdb_mj.database import main as database_main
from cgdb_mj.errors import CgdbInputError
from cgdb_mj.grow import add_models, combine, merge_store, remove_hand, remove_models, unique_names
from cgdb_mj.integrity import walk
from cgdb_mj.planner import PlannerConfig

CONFIG = BuildConfig(scales=(1.0, 1.25), n_words=48, codebook_method="kmeans",
                     planner=PlannerConfig(max_candidates=20, max_grasps=3, min_wanted=1))
MODELS = primitives(1, seed=2)  # box, cylinder, sphere, cone, torus, mug, l_shape
OLD = Collection("primitives:old", MODELS.models[:3])
NEW = Collection("primitives:new", MODELS.models[3:5])


def arrays(path: Path) -> dict[str, np.ndarray]:
    root = zarr.open_group(str(path), mode="r")
    return {name: a[...] for name, a in walk(root) if isinstance(a, zarr.Array)}


def make_store(collection: Collection, out: Path, steps=("objects", "views", "codebook", "grasps", "dynamics")) -> Path:
    build(collection, out, CONFIG, steps=steps, workers=2, progress=False)
    if "grasps" in steps:
        build(collection, out, CONFIG, steps=("grasps", "dynamics"), hand="panda", workers=2, progress=False)
    return out


@pytest.fixture(scope="module")
def stores(tmp_path_factory):
    """(the store before, the same store grown by NEW, a build of NEW alone)."""
    tmp = tmp_path_factory.mktemp("grow")
    before = make_store(OLD, tmp / "before.zarr")
    grown = tmp / "grown.zarr"
    shutil.copytree(before, grown)
    # Grown from what a kill in the middle of an append leaves: the start recorded, some arrays
    # already longer. The append cuts them back and starts again (the tests below check the result).
    root = zarr.open_group(str(grown), mode="r+")
    lengths = {name: a.shape[0] for name, a in walk(root) if isinstance(a, zarr.Array) and a.ndim}
    root.attrs["adding"] = {"source": NEW.name, "lengths": lengths}
    for name in ("models/name", "grasps/epsilon", "mesh/vertex_offsets", "hands/panda/dynamics/paper_held"):
        a = root[name]
        a.resize((a.shape[0] + 7,) + a.shape[1:])
    summary = add_models(grown, NEW, workers=2, progress=False)
    assert "adding" not in zarr.open_group(str(grown), mode="r").attrs
    alone = make_store(NEW, tmp / "alone.zarr", steps=("objects", "views", "grasps", "dynamics"))
    return before, grown, alone, summary


def test_added_models_are_stored_as_a_build_of_them_alone(stores):
    before, grown, alone, summary = stores
    assert summary["models_added"] == 2 and summary["models"] == 5
    db, old, new = Database(grown), Database(before), Database(alone)
    assert db.names == old.names + new.names and db.hands == old.hands == ("barrett", "panda")
    for source, names in ((old, old.names), (new, new.names)):
        for name in names:
            np.testing.assert_array_equal(db.mesh(name).vertices, source.mesh(name).vertices)
            a, b = db.object_model(name, 1.25), source.object_model(name, 1.25)
            assert a.mass == b.mass and len(a.parts) == len(b.parts)
            for (va, fa), (vb, fb) in zip(a.parts, b.parts):
                np.testing.assert_array_equal(va, vb)
                np.testing.assert_array_equal(fa, fb)
            for i in (0, 1):
                np.testing.assert_array_equal(db.view_features(name)[i], source.view_features(name)[i])
            for hand in ("barrett", "panda"):
                for scale in CONFIG.scales:
                    ga, gb = db.grasps(name, scale, hand), source.grasps(name, scale, hand)
                    for k in ("T_object_palm", "dofs", "epsilon"):
                        np.testing.assert_array_equal(ga[k], gb[k], err_msg=f"{name} {hand} {k}")
                    da, dd = db.dynamic_results(name, scale, hand), source.dynamic_results(name, scale, hand)
                    np.testing.assert_array_equal(da["squeeze_held"], dd["squeeze_held"])
    assert db.steps["objects"]["models"] == 5
    assert db.steps["grasps:panda"]["grasps"] == db.grasp_counts("panda").sum() > 0
    assert Database(grown).verify()["arrays"] > 0  # every chunk read back and checksummed


def test_new_models_are_encoded_with_the_stores_codebook_and_matched(stores):
    from cgdb_mj.descriptors import caps, pack_bags
    from cgdb_mj.neighbours import nearest_models
    from cgdb_mj.sensor import nearby_directions, simulated_scan

    before, grown, _, _ = stores
    db = Database(grown)
    np.testing.assert_array_equal(db.codebook().words, Database(before).codebook().words)  # the codebook kept
    for i in (3, 4):
        np.testing.assert_array_equal(db.bags()[i], pack_bags(db.codebook().bags(*db.view_features(i))))
    omega = db.cap_omegas[2]
    np.testing.assert_array_equal(db.capsets(omega), caps(db.bags(), db.root["views/directions"][:], omega))
    scan = simulated_scan(db.object_model(NEW.models[0].name, 1.0), nearby_directions(3, 0.4, seed=1), seed=1,
                          params=db.config.views)
    assert NEW.models[0].name in nearest_models(db, scan, k=3).names


def test_the_models_already_there_keep_their_bytes(stores):
    # Every chunk file that held old rows only is the same file after the append.
    before, grown, _, _ = stores
    root = zarr.open_group(str(before), mode="r")
    compared = 0
    for name, a in walk(root):
        if not isinstance(a, zarr.Array) or not a.ndim:
            continue
        full = a.shape[0] // a.chunks[0]
        for f in (before / name / "c").rglob("*"):
            if f.is_file() and int(f.relative_to(before / name / "c").parts[0]) < full:
                assert f.read_bytes() == (grown / name / "c" / f.relative_to(before / name / "c")).read_bytes(), name
                compared += 1
    assert compared > 50
    old, new = arrays(before), arrays(grown)
    for name, a in old.items():
        if a.ndim and not name.endswith("offsets"):
            np.testing.assert_array_equal(new[name][: len(a)], a, err_msg=name)


def test_bad_additions_are_refused_and_leave_the_store_as_it_was(stores, tmp_path):
    before, _, _, _ = stores
    store = tmp_path / "s.zarr"
    shutil.copytree(before, store)
    content = arrays(store)
    attrs = dict(zarr.open_group(str(store), mode="r").attrs)
    # The same meshes again: their names collide, and prefixed they are still the store's meshes.
    with pytest.raises(CgdbInputError, match="already holds the mesh of 3 new models under another name"):
        add_models(store, OLD, workers=1, progress=False)
    for name, a in arrays(store).items():
        np.testing.assert_array_equal(a, content[name], err_msg=name)
    assert dict(zarr.open_group(str(store), mode="r").attrs) == attrs
    unfinished = make_store(NEW, tmp_path / "unfinished.zarr", steps=("objects",))
    with pytest.raises(CgdbInputError, match="no finished views step"):
        add_models(unfinished, OLD, workers=1, progress=False)
    with pytest.raises(CgdbInputError, match="no cgdb_mj database"):
        add_models(tmp_path / "nowhere.zarr", NEW)
    # Views of other directions (60 still): the new models' bags would not be comparable.
    turned = tmp_path / "turned.zarr"
    shutil.copytree(before, turned)
    root = zarr.open_group(str(turned), mode="r+")
    d = root["views/directions"][:]
    root["views/directions"][...] = d[:, [1, 2, 0]]
    with pytest.raises(CgdbInputError, match="another view geometry than this version's 60 viewpoints"):
        add_models(turned, NEW, workers=1, progress=False)


def test_a_labs_own_hand_in_the_store_gets_the_added_models_grasps_from_its_recorded_file(stores, tmp_path):
    """The store records a lab's hand by its description file; growing the store builds the new
    models' grasps of that hand from the file, as of the shipped hands."""
    from tests.test_hands import _jaw

    store = tmp_path / "lab.zarr"
    shutil.copytree(stores[0], store)
    build(OLD, store, CONFIG, steps=("grasps",), hand=str(_jaw(tmp_path)), workers=2, progress=False)
    add_models(store, Collection("primitives:one", MODELS.models[5:6]), workers=2, progress=False)
    db = Database(store)
    assert db.hands == ("barrett", "jaw", "panda") and db.names[-1] == MODELS.models[5].name
    assert db.grasp_counts("jaw").shape == (4, len(CONFIG.scales))
    db.verify()


def test_names_take_their_sources_prefix_where_they_collide():
    box = MODELS.models[0]
    theirs = replace(box, source="folder", path="/x/box.stl")
    assert [s.name for s in unique_names([theirs], [box.name], "x")] == [f"folder-{box.name}"]
    with pytest.raises(CgdbInputError, match="cannot be told apart"):
        unique_names([theirs], [box.name, f"folder-{box.name}"], "source folder:/x")
    # Two new models of one name: the second takes its prefix, as against the store's names.
    assert [s.name for s in unique_names([box, theirs], [], "x")] == [box.name, f"folder-{box.name}"]
    both = combine([OLD, Collection("folder:/x", (theirs,))])
    assert both.names() == [m.name for m in OLD.models] + [f"folder-{box.name}"]
    assert both.name == "primitives:old + folder:/x"


def test_remove_gives_back_the_store_before_the_addition(stores, tmp_path, capsys):
    before, grown, _, _ = stores
    store = tmp_path / "r.zarr"
    shutil.copytree(grown, store)
    assert database_main(["remove", str(store), *[m.name for m in NEW.models]]) == 0
    a, b = arrays(store), arrays(before)
    assert a.keys() == b.keys()
    for name in a:
        np.testing.assert_array_equal(a[name], b[name], err_msg=name)
    db = Database(store)
    assert db.verify() and db.steps["objects"]["models"] == 3 == len(db)
    assert db.steps["grasps"] == Database(before).steps["grasps"]
    # A model from the middle: every other model reads back as before, bags and grasps included.
    shutil.copytree(grown, tmp_path / "m.zarr")
    middle = OLD.models[1].name
    remove_models(tmp_path / "m.zarr", [middle])
    db, full = Database(tmp_path / "m.zarr"), Database(grown)
    assert db.names == tuple(n for n in full.names if n != middle)
    for i, name in enumerate(db.names):
        j = full.index(name)
        np.testing.assert_array_equal(db.bags()[i], full.bags()[j])
        np.testing.assert_array_equal(db.view_features(i)[0], full.view_features(j)[0])
        np.testing.assert_array_equal(db.object_model(i, 1.25).parts[0][0], full.object_model(j, 1.25).parts[0][0])
        for hand in db.hands:
            np.testing.assert_array_equal(db.grasps(i, 1.25, hand)["T_object_palm"], full.grasps(j, 1.25, hand)["T_object_palm"])
            assert db.grasps(i, 1.25, hand)["reason"] == full.grasps(j, 1.25, hand)["reason"]
            np.testing.assert_array_equal(db.dynamic_results(i, 1.25, hand)["paper_epsilon"],
                                          full.dynamic_results(j, 1.25, hand)["paper_epsilon"])
    assert db.verify()
    capsys.readouterr()
    assert database_main(["remove", str(store), "no_such_model"]) == 2
    assert "has no models 'no_such_model'" in capsys.readouterr().err


def test_info_lists_the_sources(stores, capsys):
    _, grown, _, _ = stores
    assert database_main(["info", str(grown)]) == 0
    info = json.loads(capsys.readouterr().out)["info"]
    assert info["sources"] == ["primitives:old", "primitives:new"] and info["models_by_kind"] == {"primitives": 5}


def test_the_command_line_adds_and_refuses(tmp_path, capsys):
    assert build_main(["--add", "primitives:1:2", "--source", "ycb", "--out", str(tmp_path / "x.zarr")]) == 2
    assert "one of the two" in capsys.readouterr().err
    assert build_main(["--add", "primitives:1:2", "--out", str(tmp_path / "none.zarr"), "--quiet"]) == 2
    assert "no cgdb_mj database" in capsys.readouterr().err


def test_dynamics_settings_differ_only_where_both_stores_record_them():
    from cgdb_mj.grow import _differences

    store = {"config": {"physics": {"mu": 0.5, "motor_kv": 2.0}, "time_limit": 3.0}, "mu": 0.5}
    # A setting recorded before it moved to the hand, one added since: the same analysis.
    assert _differences(store, {"config": {"physics": {"mu": 0.5}, "time_limit": 3.0, "disturbance_all": True},
                                "mu": 0.5}) == []
    assert _differences(store, {"config": {"physics": {"mu": 0.7}, "time_limit": 3.0}, "mu": 0.5}) == [
        "config.physics.mu: 0.5 in the store, 0.7 now"]


def test_a_hands_grasps_come_out_and_build_again_as_they_were(stores, tmp_path, capsys):
    """`database remove STORE --hand NAME` takes one hand's grasps and dynamics out, every other
    array unchanged; building that hand again gives back the store it was."""
    before = stores[0]
    store = tmp_path / "h.zarr"
    shutil.copytree(before, store)
    assert database_main(["remove", str(store), "--hand", "panda"]) == 0
    assert json.loads(capsys.readouterr().out)["hands"] == ["barrett"]
    db, full = Database(store), arrays(before)
    assert db.hands == ("barrett",) and not any(k.startswith("grasps:panda") or k.startswith("dynamics:panda")
                                                for k in list(db.steps) + list(db.provenance))
    left = arrays(store)
    assert set(left) == {k for k in full if not k.startswith("hands/panda/")}
    for name in left:
        np.testing.assert_array_equal(left[name], full[name], err_msg=name)
    assert db.verify()
    build(OLD, store, CONFIG, steps=("grasps", "dynamics"), hand="panda", workers=2, progress=False)
    again = arrays(store)
    assert again.keys() == full.keys()
    for name in full:
        np.testing.assert_array_equal(again[name], full[name], err_msg=name)
    for argv, message in ((["--hand", "barrett"], "the Barrett's grasps are .* own"),
                          (["--hand", "jaw"], "holds no grasps of a hand 'jaw' .it holds barrett, panda"),
                          ([OLD.models[0].name, "--hand", "panda"], "models or --hand NAME, not both")):
        assert database_main(["remove", str(store), *argv]) == 2
        err = capsys.readouterr().err
        assert re.search(message, err) and err.count("\n") == 1, err


def test_a_shrunk_store_no_longer_claims_the_builds_count_of_refused_closures(stores, tmp_path):
    """The grasps step of a hand whose grasps must hold counts the closures its check refused; the
    count is not kept per model, so a store grown or shrunk since drops it rather than keep a
    figure no longer true."""
    store = tmp_path / "s.zarr"
    shutil.copytree(stores[0], store)
    root = zarr.open_group(str(store), mode="r+")
    steps = dict(root.attrs["steps"])
    steps["grasps:panda"] = {**steps["grasps:panda"], "refused_by_held_check": 7}
    root.attrs["steps"] = steps
    with pytest.raises(CgdbInputError, match="would leave .* empty"):
        remove_models(store, list(Database(store).names))
    remove_models(store, [OLD.models[0].name])
    kept = Database(store).steps["grasps:panda"]
    assert "refused_by_held_check" not in kept and kept["model_scales"] == 2 * len(CONFIG.scales)


def test_removing_a_hand_drops_its_half_done_steps_work(stores, tmp_path):
    """A hand's dynamics interrupted, then its grasps removed: the staged dynamics of the old
    grasps must not be resumed onto the new ones."""
    from cgdb_mj.build import work_dir
    from cgdb_mj.grow import remove_hand

    store = tmp_path / "w.zarr"
    shutil.copytree(stores[0], store)
    staged = work_dir(store) / "staging" / "dynamics:panda"
    staged.mkdir(parents=True)
    (staged / "x.npz").write_bytes(b"")
    remove_hand(store, "panda")
    assert not staged.exists()


def test_a_store_built_apart_merges_as_its_models_added(stores, tmp_path, capsys):
    """`database merge STORE OTHER`: a store of the new models built apart, merged in, gives every
    array that adding those models gives (nothing planned again), and says where they came from."""
    before, grown, alone, _ = stores
    store = tmp_path / "merged.zarr"
    shutil.copytree(before, store)
    assert database_main(["merge", str(store), str(alone)]) == 0
    assert json.loads(capsys.readouterr().out)["models_added"] == len(NEW.models)
    a, b = arrays(grown), arrays(store)
    assert a.keys() == b.keys()
    for name in a:
        np.testing.assert_array_equal(b[name], a[name], err_msg=name)
    db = Database(store)
    assert db.verify() and db.source_names == ["primitives:old", "primitives:new"]
    assert db.steps["grasps:panda"] == Database(grown).steps["grasps:panda"]
    added = db.root.attrs["additions"][-1]
    assert added["from_store"] == str(alone.resolve()) and added["from_store_provenance"] == Database(alone).provenance


def test_a_store_without_dynamics_merges_once_they_are_taken_out(stores, tmp_path, capsys):
    """Dynamics are optional: a store built without them merges into one whose dynamics
    `remove --hand NAME --dynamics-only` took out (the Barrett's too), every grasp kept."""
    before, grown, alone, _ = stores
    store, other = tmp_path / "s.zarr", tmp_path / "o.zarr"
    shutil.copytree(before, store)
    shutil.copytree(alone, other)
    for hand in ("barrett", "panda"):
        assert database_main(["remove", str(other), "--hand", hand, "--dynamics-only"]) == 0
    assert json.loads(capsys.readouterr().out.splitlines()[-1])["hands"] == ["barrett", "panda"]
    with pytest.raises(CgdbInputError, match="has no finished dynamics step, which .* holds"):
        merge_store(store, other)
    grasps = {k: v for k, v in arrays(store).items() if "dynamics" not in k}
    for hand in ("barrett", "panda"):
        remove_hand(store, hand, dynamics_only=True)
    assert arrays(store).keys() == grasps.keys()
    assert not Database(store).has("dynamics") and Database(store).has("grasps")
    with pytest.raises(CgdbInputError, match="holds no dynamics of barrett"):
        remove_hand(store, "barrett", dynamics_only=True)
    merge_store(store, other)
    merged, full = arrays(store), arrays(grown)
    for name in merged:
        if name.startswith(("grasps/", "hands/panda/grasps/")):
            np.testing.assert_array_equal(merged[name], full[name], err_msg=name)
    assert Database(store).verify()


def test_a_store_that_does_not_fit_is_not_merged(stores, tmp_path, capsys):
    before, _, alone, _ = stores
    store = tmp_path / "s.zarr"
    shutil.copytree(before, store)
    content = arrays(store)
    other = tmp_path / "other.zarr"
    shutil.copytree(alone, other)
    root = zarr.open_group(str(other), mode="r+")
    config = dict(root.attrs["config"])
    root.attrs["config"] = {**config, "planner": {**config["planner"], "mu": 0.7}}
    with pytest.raises(CgdbInputError, match="another configuration than .*: planner.mu: 0.5 in the store, 0.7 in the other"):
        merge_store(store, other)
    root.attrs["config"] = {**config, "max_faces": 4000}  # how its meshes were made: its own
    again = tmp_path / "again.zarr"
    shutil.copytree(before, again)
    zarr.open_group(str(again), mode="r+").attrs["config"] = {**config, "max_faces": 4000}
    with pytest.raises(CgdbInputError, match="already holds 3 models of .* by name and source .*other mesh settings"):
        merge_store(store, again)
    steps = dict(root.attrs["steps"])
    root.attrs["steps"] = {**steps, "grasps:panda": {**steps["grasps:panda"], "give_up_after": 1000}}
    with pytest.raises(CgdbInputError, match="grasps of 'panda' were planned with another hand .*give_up_after: None"):
        merge_store(store, other)
    for setting in ("max_candidates", "held_checks"):
        root.attrs["steps"] = {**steps, "grasps:panda": {**steps["grasps:panda"], setting: 3000}}
        with pytest.raises(CgdbInputError, match=f"grasps of 'panda' were planned with another hand .*{setting}: None"):
            merge_store(store, other)
    # A lab's hand file edited since the store's grasps (its digest), and dynamics run otherwise.
    root.attrs["steps"] = {**steps, "grasps:panda": {**steps["grasps:panda"], "hand_sha1": "ab" * 20}}
    with pytest.raises(CgdbInputError, match="grasps of 'panda' were planned with another hand .*hand_sha1: None"):
        merge_store(store, other)
    root.attrs["steps"] = steps
    dynamics = dict(root["dynamics"].attrs)
    root["dynamics"].attrs["mu"] = dynamics["mu"] + 0.25
    with pytest.raises(CgdbInputError, match=f"dynamics of barrett ran with another configuration .*mu: {dynamics['mu']!r} in the store"):
        merge_store(store, other)
    root["dynamics"].attrs.put(dynamics)
    remove_hand(other, "panda")
    with pytest.raises(CgdbInputError, match=r"has no finished grasps:panda step, which .* holds"):
        merge_store(store, other)
    with pytest.raises(CgdbInputError, match="already holds the mesh of 3 new models"):
        merge_store(store, before)
    with pytest.raises(CgdbInputError, match="into itself"):
        merge_store(store, store)
    zarr.open_group(str(other), mode="r+").attrs["adding"] = {"source": "folder:x", "lengths": {}}
    with pytest.raises(CgdbInputError, match="other.zarr is in the middle of adding 'folder:x': run the"):
        merge_store(store, other)  # a killed addition is not taken for a store
    for name, a in arrays(store).items():
        np.testing.assert_array_equal(a, content[name], err_msg=name)
    assert database_main(["merge", str(store)]) == 2
    assert "merge takes STORE and one OTHER store" in capsys.readouterr().err


def test_a_merged_model_whose_name_the_store_has_takes_its_sources_prefix(stores, tmp_path):
    before = stores[0]
    cone_as_box = Collection("primitives:x", (replace(MODELS.models[3], name=MODELS.models[0].name),))
    other = make_store(cone_as_box, tmp_path / "x.zarr", steps=("objects", "views", "grasps", "dynamics"))
    root = zarr.open_group(str(other), mode="r+")
    steps = dict(root.attrs["steps"])  # as if its views had failed: the record follows the new name
    root.attrs["steps"] = {**steps, "views": {**steps["views"], "failed": {MODELS.models[0].name: "no features"}}}
    store = tmp_path / "s.zarr"
    shutil.copytree(before, store)
    ours = zarr.open_group(str(store), mode="r+")  # the store's own failures stay with the merged ones
    ours.attrs["steps"] = {**ours.attrs["steps"], "views": {**ours.attrs["steps"]["views"],
                                                            "failed": {MODELS.models[1].name: "no features"}}}
    merge_store(store, other)
    db = Database(store)
    renamed = f"primitives-{MODELS.models[0].name}"
    assert db.names == Database(before).names + (renamed,)
    np.testing.assert_array_equal(db.mesh(renamed).vertices, Database(other).mesh(0).vertices)
    assert db.steps["views"]["failed"] == {MODELS.models[1].name: "no features", renamed: "no features"}
    # The summary's mean is over every view of every model: stored features / (60 views x models).
    assert db.steps["views"]["features_per_view"] == db.root["views/features"].shape[0] / (60 * len(db))
    assert db.verify()
