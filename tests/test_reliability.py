"""Issue 18's defects, one test each: hangs, lost files, silent garbage (the store's own are in
test_integrity.py, the build's in test_build_reliability.py)."""

from __future__ import annotations

import re
import subprocess
import sys

import numpy as np
import pytest
import trimesh

from cgdb_mj.errors import CgdbInputError

from .conftest import make_object, palm_above


@pytest.fixture(scope="module")
def box():
    return make_object(trimesh.creation.box((0.06, 0.05, 0.04)), "box")


@pytest.mark.parametrize("kw, message", [
    ({"step": 0.0}, "step=0.0"), ({"tolerance": 0.0}, "tolerance=0.0"), ({"step": -0.1}, "step=-0.1"),
    ({"mu": float("nan")}, "mu=nan"), ({"step": 1e-9}, "below"), ({"tolerance": 1.0}, "tolerance=1.0"),
])
def test_static_grasp_refuses_steps_that_never_end_and_a_nan_friction(hand, box, kw, message):
    from cgdb_mj import static_grasp

    with pytest.raises(CgdbInputError, match=message):
        static_grasp(hand, box, palm_above(0.09), np.zeros(4), **kw)


def test_approach_refuses_a_zero_step(hand, box):
    from cgdb_mj.grasping import approach_to_contact

    with pytest.raises(CgdbInputError, match="step=0"):
        approach_to_contact(hand, box, palm_above(0.2), np.zeros(4), step=0)


def test_the_planner_archive_grows_with_its_closures_not_its_budget():
    from cgdb_mj.planner import PlannerConfig, _Archive

    archive = _Archive(PlannerConfig(max_candidates=300_000).max_candidates)
    held = sum(a.nbytes for a in vars(archive).values() if isinstance(a, np.ndarray))
    assert held < 1 << 20  # was two 300,000² boolean matrices: 180 GB


def test_from_mesh_names_the_size_of_a_mesh_in_other_units():
    from cgdb_mj import ObjectModel

    for size in (1e6, 1e-7):
        with pytest.raises(CgdbInputError, match=re.escape(f"{size:.3g} m across")):
            ObjectModel.from_mesh(trimesh.creation.box((size, size, size)), "box")


def test_a_folder_source_can_say_its_meshes_are_metric(tmp_path):
    from cgdb_mj.collections import parse_source

    trimesh.creation.box((0.2, 0.1, 0.1)).export(tmp_path / "crate.stl")
    assert parse_source(f"folder:{tmp_path}:metric")["crate"].metric
    assert not parse_source(f"folder:{tmp_path}")["crate"].metric


def test_the_demo_names_an_unknown_object_in_one_line():
    r = subprocess.run([sys.executable, "-m", "cgdb_mj", "--object", "mug"], capture_output=True, text=True,
                       timeout=120)
    assert r.returncode == 2 and "Traceback" not in r.stderr and "025_mug" in r.stderr


@pytest.mark.parametrize("workers, scheduler, message", [
    (0, None, "workers=0"), (1, "notanaddress", "notanaddress"), (1, "::::", "::::")])
def test_the_executor_refuses_zero_workers_and_a_malformed_address(workers, scheduler, message):
    from cgdb_mj.parallel import executor

    with pytest.raises(CgdbInputError, match=message):
        executor(workers, scheduler)


@pytest.mark.parametrize("kw, message", [
    ({"prior": -5}, "prior=-5"), ({"workers": 0}, "workers"), ({"n_words": 0}, "n_words"),
    ({"scheduler": "notanaddress"}, "notanaddress"), ({"codebook_features": 0}, "codebook_features")])
def test_retrieval_refuses_bad_settings_before_describing_any_model(tmp_path, kw, message):
    from cgdb_mj.retrieval import run

    # The PSB path does not exist: a setting checked first is refused before the PSB is read.
    with pytest.raises(CgdbInputError, match=message):
        run(str(tmp_path / "no_psb"), "train", str(tmp_path / "out"), **kw)


def test_retrieval_never_writes_into_a_folder_it_did_not_write(tmp_path):
    from cgdb_mj.retrieval import OUT_MARKER, _keep_only_distances, run

    out = tmp_path / "results"
    (out / "distances").mkdir(parents=True)
    (out / "notes.md").write_text("mine")
    (out / "distances" / "mine.npy").write_bytes(b"x")
    with pytest.raises(CgdbInputError, match="did not write"):
        run(str(tmp_path / "no_psb"), "train", str(out))
    assert not (out / OUT_MARKER).exists() and (out / "notes.md").read_text() == "mine"
    # In its own folder, its clean-up removes only the matrices it writes.
    (out / OUT_MARKER).write_text("")
    np.save(out / "distances" / "D2.npy", np.zeros((2, 2)))
    np.save(out / "distances" / "CapSet_0pi.npy", np.zeros((2, 2)))
    _keep_only_distances(out, {"D2"})
    assert sorted(p.name for p in (out / "distances").iterdir()) == ["D2.npy", "mine.npy"]


def test_bench_neighbours_writes_no_file_unless_told(tmp_path):
    from pathlib import Path

    src = (Path(__file__).parents[1] / "benchmarks" / "bench_neighbours.py").read_text()
    assert 'default=None' in src.split('"--out"')[1].split("\n")[0]


def test_a_model_whose_views_failed_never_matches_at_distance_0():
    from cgdb_mj.descriptors import CapIndex, match

    rng = np.random.default_rng(0)
    capsets = (rng.random((5, 60, 4)) < 0.3).astype(np.uint64) * np.uint64(0xF0F0)
    capsets[2] = 0  # the views step failed for model 2: empty bags
    empty = np.zeros(4, np.uint64)
    for m in (match(empty, capsets, 5), CapIndex(capsets).match(empty, 5)):
        assert m.distances.min() == 1.0


def overlap_share(parts, n: int = 20_000, seed: int = 0) -> float:
    """The share of the convex parts' summed volume that lies in more than one part (Monte Carlo
    over their bounding box): what the mass counts twice."""
    hulls = [trimesh.convex.convex_hull(v) for v, _ in parts]
    lo = np.min([h.bounds[0] for h in hulls], axis=0)
    hi = np.max([h.bounds[1] for h in hulls], axis=0)
    p = np.random.default_rng(seed).uniform(lo, hi, (n, 3))
    inside = np.zeros(n, int)
    for h in hulls:
        normals, origins = h.face_normals, h.triangles[:, 0]
        inside += np.all(np.einsum("fj,nj->nf", normals, p) - np.einsum("fj,fj->f", normals, origins) <= 0, axis=1)
    return float((inside - 1).clip(0).sum() / inside.sum())


def test_coacd_parts_overlap_and_the_mass_counts_the_overlap_twice():
    """Measured, documented in docs/reliability.md: the default database's convex parts overlap,
    so the mass counts a few per cent of the volume twice; the mass is the parts' summed volume
    times the density. ε does not depend on the mass (quality.py: contacts, centre of mass, max
    radius only)."""
    from cgdb_mj.database import Database
    from cgdb_mj.demo import DEFAULT_DATABASE

    db = Database(DEFAULT_DATABASE)
    for name in ("025_mug", "024_bowl", "029_plate"):
        obj = db.object_model(name)
        share = overlap_share(obj.parts)
        print(name, f"overlap {share:.3f} of the parts' volume")
        assert 0 <= share < 0.2, (name, share)
        volume = sum(trimesh.convex.convex_hull(v).volume for v, _ in obj.parts)
        assert obj.mass == pytest.approx(volume * db.config.density, rel=1e-3)


# --- The third round (issue 33): options validated, parameters refused, --out checked first -----

@pytest.mark.parametrize("kw, message", [
    ({"timestep": 0}, "timestep must be a finite number > 0"), ({"timestep": float("nan")}, "timestep"),
    ({"timestep": -0.002}, "timestep"), ({"mu": "x"}, "mu must be"), ({"solref": (0.004,)}, "solref must be 2"),
    ({"integrator": "verlet"}, "integrator='verlet'"), ({"iterations": 0}, "iterations must be"),
])
def test_physics_options_are_validated(kw, message):
    from cgdb_mj.scene import PhysicsOptions

    with pytest.raises(CgdbInputError, match=message):
        PhysicsOptions(**kw)


@pytest.mark.parametrize("kw, message", [
    ({"arm_time": "x"}, "arm_time must be"), ({"disturbance_accel": None}, "disturbance_accel must be"),
    ({"check_every": True}, "check_every"), ({"disturbance_all": "yes"}, "disturbance_all must be True or False"),
    ({"physics": None}, "physics must be a PhysicsOptions"),
])
def test_dynamics_config_is_validated(kw, message):
    from cgdb_mj.dynamics import DynamicsConfig

    with pytest.raises(CgdbInputError, match=message):
        DynamicsConfig(**kw)


@pytest.mark.parametrize("kw, message", [
    ({"mu": float("nan")}, "mu=nan"), ({"mu": float("inf")}, "mu=inf"), ({"max_radius": float("nan")}, "max_radius=nan"),
    ({"center": [float("nan")] * 3}, "center"),
])
def test_the_quality_measures_refuse_bad_parameters_instead_of_answering_no_closure(kw, message):
    from cgdb_mj.quality import epsilon, ferrari_canny

    rng = np.random.default_rng(0)
    p = rng.normal(size=(6, 3))
    args = {"points": p, "normals": -p, "center": np.zeros(3), "max_radius": 2.0, "mu": 0.5, **kw}
    for measure in (epsilon, ferrari_canny):
        with pytest.raises(CgdbInputError, match=message):
            measure(**args)


def test_a_bad_density_is_refused_before_coacd_runs():
    from cgdb_mj.cache import cache_dir
    from cgdb_mj.objects import ObjectModel

    def cached() -> set:
        return {p for p in cache_dir().rglob("*") if p.is_file()}

    before = cached()
    with pytest.raises(CgdbInputError, match="density must be a positive finite number"):
        ObjectModel.from_mesh(trimesh.creation.icosphere(3, 0.0517), "ball", density="heavy")
    assert cached() == before  # coacd never ran: it would have cached this new mesh's parts


def test_a_grasps_page_refuses_a_friction_that_is_no_number():
    from cgdb_mj.database import Database
    from cgdb_mj.demo import DEFAULT_DATABASE
    from cgdb_mj.view3d import grasps_view

    with pytest.raises(CgdbInputError, match="mu='x'"):
        grasps_view(Database(DEFAULT_DATABASE), "025_mug", mu="x")


def test_commands_check_their_out_and_numbers_before_any_work(tmp_path, capsys):
    from cgdb_mj.build import main as build_main
    from cgdb_mj.evaluate import main as evaluate_main
    from cgdb_mj.plan import main as plan_main

    a_file = tmp_path / "a_file"
    a_file.write_text("mine")
    theirs = tmp_path / "theirs"
    theirs.mkdir()
    (theirs / "plan.json").write_text("mine")
    np.save(tmp_path / "d.npy", np.zeros((8, 8), np.float32))
    np.save(tmp_path / "poses.npy", np.eye(4)[None])
    plan = ["--depth", str(tmp_path / "d.npy"), "--intrinsics", "10,10,4,4", "--poses", str(tmp_path / "poses.npy")]
    cases = [
        (evaluate_main, ["--out", str(a_file), "--limit", "1"], "is a file"),
        (evaluate_main, ["--seed", "-1", "--out", str(tmp_path / "e"), "--limit", "1"], "--seed -1"),
        (plan_main, [*plan, "--out", str(a_file)], "is a file"),
        (plan_main, [*plan, "--out", str(theirs)], "did not write"),
        (plan_main, [*plan, "--top", "-1", "--out", str(tmp_path / "p")], "--top -1"),
        (build_main, ["--source", "primitives:1", "--out", str(a_file), "--quiet"], "is not a cgdb_mj store"),
    ]
    for main, argv, message in cases:
        assert main(argv) == 2, argv
        assert message in capsys.readouterr().err, argv
    assert a_file.read_text() == "mine" and (theirs / "plan.json").read_text() == "mine"
    assert not (tmp_path / "e").exists() and not (tmp_path / "p").exists()


def _scaled_scene(poses, factor):
    out = poses.copy()
    out[:, :3, 3] *= factor
    return out


@pytest.mark.parametrize("spoil, message", [
    (lambda d, K, T: ([x * 1000 for x in d], K, T), "m across, no object a hand grasps: depth in millimetres"),
    (lambda d, K, T: ([x * 0.01 for x in d], K, _scaled_scene(T, 0.01)), "mm across, too small to grasp"),
    (lambda d, K, T: (d, K + np.array([[0, 0, 1000.0], [0, 0, 0], [0, 0, 0]]), T),
     r"principal point \(1159.5, 119.5\) px lies outside the 320x240 images"),
    (lambda d, K, T: ([d[0], d[1][:200]], K, T), "images of 2 sizes"),
    # Focal lengths 10x too large: each image's cloud is squeezed onto its own camera's axis.
    (lambda d, K, T: (d, K * np.array([[10, 1, 1], [1, 10, 1], [1, 1, 1]]), T),
     r"the images disagree on where the object is: a median \d+% of one image's points"),
])
def test_depth_input_in_the_wrong_units_or_geometry_is_named(mug_views, spoil, message):
    from cgdb_mj.sensor import normalize_sensor_views

    with pytest.raises(CgdbInputError, match=message):
        normalize_sensor_views(*spoil(*mug_views))


def test_images_of_one_object_agree_where_it_is(mug_views):
    from cgdb_mj.sensor import backproject, views_agreement

    depths, K, poses = mug_views
    a = views_agreement(depths, [backproject(d, K, T) for d, T in zip(depths, poses)], K, poses)
    assert a.shape == (2, 2) and a.min() > 0.95


def test_a_stray_background_pixel_is_left_out_and_named(mug_views):
    from cgdb_mj.sensor import normalize_sensor_views

    depths, K, poses = mug_views
    clean = normalize_sensor_views(depths, K, poses)
    spoiled = [d.copy() for d in depths]
    spoiled[0][0, 0] = 1000.0  # one background pixel not set to 0
    with pytest.warns(UserWarning, match="1 of .* points lie 1.21e\\+03 m from the rest of the object"):
        views = normalize_sensor_views(spoiled, K, poses)
    assert views.radius == clean.radius and len(views.points) == len(clean.points)
    np.testing.assert_array_equal(views.depth, clean.depth)


def test_a_scene_left_in_the_images_is_refused_not_cleaned(mug_views):
    # Stray pixels are a few (at most 1%); a background patch of 3% of them is a scene that was not
    # segmented: no points are quietly dropped, the size of what was seen is named.
    from cgdb_mj.sensor import normalize_sensor_views

    depths, K, poses = mug_views
    spoiled = [d.copy() for d in depths]
    n = sum(np.count_nonzero(d) for d in depths)
    rows = int(np.ceil(0.03 * n / depths[0].shape[1]))
    spoiled[0][:rows] = 1000.0  # the top rows: background left at the far plane
    with pytest.raises(CgdbInputError, match="m across, no object a hand grasps"):
        normalize_sensor_views(spoiled, K, poses)
