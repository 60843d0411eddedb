"""The committed default database (assets/cgdb_models/ycb.zarr) is complete and self-consistent."""

from __future__ import annotations

from pathlib import Path

import numpy as np

import pytest

from cgdb_mj.database import Database
from cgdb_mj.demo import DEFAULT_DATABASE
from cgdb_mj.descriptors import match, pack_bags
from cgdb_mj.errors import CgdbInputError


def test_the_default_database_bags_are_its_codebooks_and_each_model_matches_itself():
    db = Database(DEFAULT_DATABASE)
    assert all(db.has(s) for s in ("objects", "views", "codebook", "grasps"))
    codebook = db.codebook()
    assert codebook.descriptor == "rootsift" and abs(codebook.n_words - 1500) <= 75
    bags = db.bags()
    for i in (0, len(db) // 2, len(db) - 1):
        np.testing.assert_array_equal(bags[i], pack_bags(codebook.bags(*db.view_features(i))))
    capsets = db.capsets(np.pi)
    index = db.cap_index(np.pi)
    assert index is db.cap_index(np.pi)  # built once
    for i in range(0, len(db), 7):
        m = match(capsets[i, 11], capsets, k=1)
        assert m.models[0] == i and m.distances[0] == 0.0
        # A single view's bag, as sparse as a sensed Cap: the index finds what the scan finds.
        view = bags[i, 11]
        np.testing.assert_array_equal(index.match(view, 5).models, match(view, capsets, 5).models)
    assert (db.grasp_counts() == 15).all()


# docs/database.md: the command that built it (--out aside: it was built elsewhere and moved in).
DEFAULT_DATABASE_COMMAND = ["python -m cgdb_mj.build", "--source", "ycb:graspable", "--max-faces", "4000",
                            "--steps", "objects,views,codebook,grasps,dynamics"]
# assets/cgdb_models/README.md: each further hand added to it by one command.
HAND_COMMAND = ["python -m cgdb_mj.build", "--source", "ycb:graspable", "--max-faces", "4000",
                "--hand", "HAND", "--steps", "grasps,dynamics", "--workers", "2"]


def test_the_default_database_is_ycb_graspable_decimated_to_4000_faces():
    from cgdb_mj.collections import YCB_LEFT_OUT, parse_source, ycb

    db = Database(DEFAULT_DATABASE)
    graspable = parse_source("ycb:graspable")
    assert graspable.name == "ycb:graspable" and db.root.attrs["collection"] == "ycb:graspable"
    assert db.names == tuple(graspable.names())
    assert set(ycb().names()) - set(db.names) == set(YCB_LEFT_OUT)
    assert db.config.max_faces == 4000
    assert all(len(db.mesh(name, 1.0).faces) <= 4000 for name in db.names[::5])
    # Each model comes out with its own mesh's content key and its own repairs.
    objects = [db.object_model(name, 1.0) for name in db.names[::7]]
    assert len({o.mesh_hash for o in objects}) == len(objects) and all(o.mesh_hash for o in objects)
    repairs = [str(db.root["models/repairs"][db.index(o.name)]) for o in objects]
    assert [o.repairs for o in objects] == [tuple(r.split("; ")) if r else () for r in repairs]
    # And the store says so itself: one documented command wrote every step (docs/database.md).
    per_hand = {f"{step}:{hand}" for hand in ("panda", "inspire") for step in ("grasps", "dynamics")}
    assert set(db.provenance) == set(db.steps) == {"objects", "views", "codebook", "grasps", "dynamics"} | per_hand
    assert db.hands == ("barrett", "inspire", "panda")
    for step, made in db.provenance.items():
        cmd = made["command"]
        out = cmd.index("--out")
        _, _, hand = step.partition(":")
        wanted = [hand if w == "HAND" else w for w in HAND_COMMAND] if hand else DEFAULT_DATABASE_COMMAND
        assert cmd[:out] + cmd[out + 2:] == wanted, step
        assert made["versions"]["cgdb_mj"] and made["versions"]["mujoco"], step


def test_the_default_databases_grasps_resimulate_to_their_stored_epsilon():
    from cgdb_mj import BarrettHand, static_grasp

    db = Database(DEFAULT_DATABASE)
    hand = BarrettHand()
    for i in range(0, len(db), 10):
        for scale in db.scales:
            obj = db.object_model(db.names[i], scale)
            g = db.grasps(i, scale)
            for j in (0, len(g["epsilon"]) - 1):  # the best grasp and the worst kept
                r = static_grasp(hand, obj, g["T_object_palm"][j], g["pregrasp_dofs"][j])
                assert r.form_closure, (db.names[i], scale, j)
                assert r.epsilon == pytest.approx(g["epsilon"][j], rel=1e-9), (db.names[i], scale, j)
                np.testing.assert_allclose(r.dofs, g["dofs"][j], atol=1e-12)
                assert r.n_contacts == g["n_contacts"][j]


def test_the_default_database_carries_every_stored_grasps_dynamic_quality():
    from cgdb_mj.masses import YCB_MASSES

    db = Database(DEFAULT_DATABASE)
    assert db.has("dynamics")
    total = int(db.grasp_counts().sum())
    g = db.root["dynamics"]
    for protocol in ("paper", "squeeze"):
        held, dirs = g[f"{protocol}_held"][:], g[f"{protocol}_directions"][:]
        assert len(held) == len(dirs) == total
        assert np.all((dirs >= 0) & (dirs <= 6)) and np.all(dirs[~held] == 0)
    # The squeeze protocol judges the grasps ε rated: most of them hold.
    assert g["squeeze_held"][:].mean() > 0.75
    # Published YCB masses where the table has them, scaled with the cube of the scale.
    i = db.index("002_master_chef_can")
    np.testing.assert_allclose(g["mass"][i], [YCB_MASSES["002_master_chef_can"] * s**3 for s in db.scales])
    assert str(g["mass_source"][i]) == "ycb_published"
    assert [db.dynamic_mass(i, s) for s in db.scales] == pytest.approx([YCB_MASSES["002_master_chef_can"] * s**3 for s in db.scales])
    assert sum(str(s) == "ycb_published" for s in g["mass_source"][:]) == sum(n in YCB_MASSES for n in db.names)
    r = db.dynamic_results("025_mug", 1.0)
    assert len(r["squeeze_held"]) == 15 and set(r) >= {"paper_reason", "squeeze_directions"}


def test_a_store_without_dynamics_gives_a_scaled_ycb_object_its_published_mass_times_the_cube(tmp_path):
    # The dynamics step is optional: without it the dynamic analysis takes the masses from the
    # published table, the real object's density at any scale (0.414 kg x 1.25^3 for the can).
    from cgdb_mj.masses import dynamic_object
    from tests.conftest import store_without_step

    db = Database(store_without_step(DEFAULT_DATABASE, tmp_path / "nodynamics.zarr", "dynamics"))
    assert not db.has("dynamics") and db.dynamic_mass("002_master_chef_can", 1.25) is None
    assert dynamic_object(db, "002_master_chef_can", 1.25).mass == pytest.approx(0.414 * 1.25**3)


def test_the_default_databases_inspire_grasps_all_hold_where_its_build_checked_them():
    """The Inspire's grasps must hold (`Hand.grasps_must_hold`): its stored grasps are those the
    squeeze protocol held in the build, and its dynamics step, run after, holds every one."""
    from cgdb_mj import hands

    db = Database(DEFAULT_DATABASE)
    assert hands.load("inspire").grasps_must_hold and not hands.load("panda").grasps_must_hold
    held = db.root["hands/inspire/dynamics/squeeze_held"][:]
    assert len(held) == db.grasp_counts("inspire").sum() > 0 and held.all()
    assert db.steps["grasps:inspire"]["refused_by_held_check"] > 0


def test_the_default_databases_grasps_were_planned_with_each_shipped_hands_search():
    """A hand's stored grasps are those its planner finds today: the store records the search
    settings (`Hand.give_up_after`, `.max_candidates`, `.held_checks`) of each hand that asks for
    more than the build's planner config, so a shipped hand changed without its grasps built again
    is noticed here (and by `build --add`)."""
    from cgdb_mj import hands
    from cgdb_mj.hands.base import SEARCH_SETTINGS
    from cgdb_mj.planner import raised_search
    from cgdb_mj.integrity import hand_step

    db = Database(DEFAULT_DATABASE)
    for name in db.hands:
        step = db.steps[hand_step("grasps", name)]
        recorded = {k: step[k] for k in SEARCH_SETTINGS if k in step}
        assert recorded == raised_search(hands.load(name), db.config.planner), name
    assert db.steps["grasps:inspire"]["give_up_after"] == 1000


CHUNKED = ("mesh/vertices", "mesh/faces", "parts/vertices", "parts/faces")


def _rechunked(tmp_path) -> Path:
    """The default database with its meshes and parts in small chunks: a large store's span many,
    and a model's rows may straddle two."""
    import shutil

    import zarr

    from cgdb_mj.integrity import write_array

    store = tmp_path / "ycb.zarr"
    shutil.copytree(DEFAULT_DATABASE, store)
    g = zarr.open_group(store, mode="r+")
    for key in CHUNKED:
        group, name = key.split("/")
        write_array(g[group], name, g[key][:], chunks=(997, 3))
    return store


def test_models_read_the_same_from_small_chunks_through_a_bounded_cache(tmp_path):
    small, whole = Database(_rechunked(tmp_path)), Database(DEFAULT_DATABASE)
    small.CHUNK_CACHE_BYTES = 200_000
    for name in whole.names[::5]:
        for scale in (1.0, 1.5):
            a, b = small.object_model(name, scale), whole.object_model(name, scale)
            assert np.array_equal(a.mesh.vertices, b.mesh.vertices) and np.array_equal(a.mesh.faces, b.mesh.faces)
            assert len(a.parts) == len(b.parts)
            assert all(np.array_equal(x, y) for p, q in zip(a.parts, b.parts) for x, y in zip(p, q))
            assert a.mass == b.mass and np.array_equal(a.center_of_mass, b.center_of_mass)
    # The cache counts what it keeps, stays within its bound, and what it hands out cannot be written into it.
    kept = sum(c.nbytes for c in small._chunks.values())
    assert kept == small._chunk_bytes
    assert kept <= small.CHUNK_CACHE_BYTES
    assert not next(iter(small._chunks.values())).flags.writeable


def test_a_model_read_again_is_served_from_the_kept_chunks_the_oldest_dropped_first(tmp_path):
    db = Database(_rechunked(tmp_path))
    db.CHUNK_CACHE_BYTES = 1_500_000  # more than the largest model needs, less than the reads below
    reads = []

    class Counted:
        """A stored array whose reads are counted (what `Database._rows` asks of zarr)."""

        def __init__(self, array):
            self.array, self.chunks = array, array.chunks

        def __getitem__(self, rows):
            reads.append(rows)
            return self.array[rows]

    for key in CHUNKED:
        db._memo[f"opened:{key}"] = Counted(db.root[key])
    for name in db.names[:-1]:
        db.object_model(name, 1.0)
    kept = sum(c.nbytes for c in db._chunks.values())
    assert kept == db._chunk_bytes and db.CHUNK_CACHE_BYTES - 50_000 < kept <= db.CHUNK_CACHE_BYTES  # full
    last = db.names[-1]
    db.object_model(last, 1.0)  # its chunks go in, the oldest out
    assert reads, "the cache must read a model it has not seen"
    reads.clear()
    db.object_model(last, 1.0)
    assert not reads, "a model just read must come from the kept chunks, not from zarr again"
    for name in db.names[:-2]:  # a model in use stays while all the others come and go
        db.object_model(name, 1.0)
        reads.clear()
        db.object_model(last, 1.0)
        assert not reads, "the least recently used chunks must go first, not a model read all along"
    db.object_model(db.names[-2], 1.0)  # read long ago, and not since: dropped
    assert reads
    db.drop_chunks()
    assert not db._chunks and db._chunk_bytes == 0


def test_a_models_grasps_at_a_scale_are_its_row_of_the_layout():
    """``grasps(model, scale)`` and ``dynamic_results`` read row ``model * n_scales + scale`` of
    the hand's CSR offsets (database.py's layout), for every hand: any other row is another
    model's grasps, or the same model's at another size."""
    db = Database(DEFAULT_DATABASE)
    n_scales = len(db.scales)
    for hand in db.hands:
        grasps, dynamics = ("grasps", "dynamics") if hand == "barrett" else (f"hands/{hand}/grasps", f"hands/{hand}/dynamics")
        offsets, epsilon = db.root[f"{grasps}/offsets"][:], db.root[f"{grasps}/epsilon"][:]
        for i, j in ((1, 0), (7, 3), (len(db) - 1, 2)):
            row = i * n_scales + j
            a, b = offsets[row], offsets[row + 1]
            got = db.grasps(db.names[i], db.scales[j], hand)
            assert db.grasp_counts(hand)[i, j] == b - a
            np.testing.assert_array_equal(got["epsilon"], epsilon[a:b], err_msg=f"{hand} {i} {j}")
            assert got["reason"] == str(db.root[f"{grasps}/reason"][row])
            np.testing.assert_array_equal(db.dynamic_results(i, db.scales[j], hand)["squeeze_epsilon"],
                                          db.root[f"{dynamics}/squeeze_epsilon"][a:b])


def test_a_hand_without_its_dynamics_step_says_how_to_add_it(tmp_path):
    """Another hand's grasps without their dynamics (an optional step) is a store to finish, not
    a damaged one: the error gives the build command."""
    from tests.conftest import store_without_step

    db = Database(store_without_step(DEFAULT_DATABASE, tmp_path / "s.zarr", "dynamics:panda"))
    assert db.grasp_counts("panda").sum() > 0  # its grasps still read
    with pytest.raises(CgdbInputError, match="has no dynamics for the hand 'panda': add them with "
                                             "`python -m cgdb_mj.build --hand panda --steps dynamics`"):
        db.dynamic_results(0, 1.0, "panda")
