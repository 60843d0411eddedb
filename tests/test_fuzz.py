"""Hostile input, as a user's scripts would give it: every public entry point either succeeds or
raises CgdbInputError, within a time bound. Seeded (hypothesis with derandomize=True): a failure
reproduces. The counts of inputs tried are stated in docs/reliability.md (``FUZZ_EXAMPLES``)."""

from __future__ import annotations

import math
import signal
import time
from contextlib import contextmanager

import numpy as np
import pytest
import trimesh
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from cgdb_mj.errors import CgdbInputError

FUZZ_EXAMPLES = {"meshes": 40, "static_grasp": 150, "grasp_steps": 60, "cli": 60, "retrieval": 40,
                 "planner_config": 60, "physics": 80, "quality": 60, "depth": 60, "store": 60}

odd_floats = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True, width=64),
    st.sampled_from([0.0, -0.0, 1e-300, -1e-9, 1e300, math.nan, math.inf, -math.inf, 1e-7, 1e6]),
)
anything = st.one_of(st.none(), st.booleans(), st.integers(-10**12, 10**12), odd_floats, st.text(max_size=8),
                     st.lists(odd_floats, max_size=5))


def fuzz(n: int):
    return settings(max_examples=n, derandomize=True, deadline=None, database=None,
                    suppress_health_check=list(HealthCheck))


@contextmanager
def time_bound(seconds: float):
    """Fail (instead of hanging the suite) if the body runs past ``seconds``."""
    def stop(signum, frame):
        raise TimeoutError(f"ran past its {seconds} s bound")
    previous = signal.signal(signal.SIGALRM, stop)
    signal.setitimer(signal.ITIMER_REAL, seconds)
    try:
        yield
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGALRM, previous)


def succeeds_or_refuses(fn, *args, seconds: float = 20.0, **kwargs):
    with time_bound(seconds):
        try:
            return fn(*args, **kwargs)
        except CgdbInputError as exc:
            message = str(exc).strip()
            assert message and "\n" not in message, message
            return exc


@pytest.fixture(scope="module")
def box():
    from cgdb_mj import ObjectModel

    return ObjectModel.from_mesh(trimesh.creation.box((0.06, 0.05, 0.04)), "box")


# --- meshes -----------------------------------------------------------------------------------

@st.composite
def hostile_meshes(draw):
    kind = draw(st.sampled_from(["random", "scaled_box", "flat", "degenerate", "bad_index", "nonfinite", "empty"]))
    rng = np.random.default_rng(draw(st.integers(0, 2**31 - 1)))
    if kind == "scaled_box":
        size = draw(st.sampled_from([1e-9, 1e-7, 1e-4, 1e-3, 0.05, 1.0, 12.0, 1e6]))
        return trimesh.creation.box((size, size * 0.8, size * 0.6))
    n = draw(st.integers(0, 12))
    v = rng.normal(size=(max(n, 1) * 3, 3)) * draw(st.sampled_from([1e-6, 0.01, 0.05, 1.0]))
    f = np.arange(len(v)).reshape(-1, 3)[:n]
    if kind == "flat":
        v[:, 2] = 0.0
    elif kind == "degenerate":
        v[:] = v[0]
    elif kind == "bad_index" and len(f):
        f[0, 0] = len(v) + 5
    elif kind == "nonfinite":
        v[0, 0] = np.nan
    elif kind == "empty":
        v, f = np.zeros((0, 3)), np.zeros((0, 3), int)
    return trimesh.Trimesh(v, f, process=False)


@given(mesh=hostile_meshes())
@fuzz(FUZZ_EXAMPLES["meshes"])
def test_repair_and_from_mesh_succeed_or_refuse(mesh):
    from cgdb_mj import ObjectModel
    from cgdb_mj.objects import repair_mesh

    # A coacd that never returns is the build's per-model time limit's business
    # (test_build_reliability); here soups stay small and coacd gets a short bound.
    r = succeeds_or_refuses(repair_mesh, mesh, "fuzz")
    if isinstance(r, tuple) and len(r[0].faces) <= 12:
        obj = succeeds_or_refuses(ObjectModel.from_mesh, mesh, "fuzz", use_cache=False, seconds=60)
        if isinstance(obj, ObjectModel):
            assert obj.mass > 0 and math.isfinite(obj.mass) and 1e-3 <= max(obj.extents) <= 10.0


# --- static_grasp -----------------------------------------------------------------------------

@st.composite
def hostile_poses(draw):
    kind = draw(st.sampled_from(["good", "scaled", "shape", "nonfinite", "flipped", "far", "junk"]))
    T = np.eye(4)
    T[:3, :3] = _rotation(draw(st.lists(st.floats(-4, 4), min_size=3, max_size=3)))
    T[:3, 3] = [0.0, 0.0, draw(st.floats(-0.2, 0.3))]
    if kind == "scaled":
        T[:3, :3] *= draw(st.sampled_from([0.5, 2.0, 1.0 + 1e-3]))
    elif kind == "shape":
        return T[None, :3] if draw(st.booleans()) else T[:3]
    elif kind == "nonfinite":
        T[draw(st.integers(0, 3)), draw(st.integers(0, 3))] = draw(st.sampled_from([np.nan, np.inf]))
    elif kind == "flipped":
        T[:3, 0] *= -1
    elif kind == "far":
        T[:3, 3] = draw(st.sampled_from([1e3, 1e9, -1e15]))
    elif kind == "junk":
        return draw(anything)
    return T


def _rotation(rotvec) -> np.ndarray:
    from scipy.spatial.transform import Rotation

    return Rotation.from_rotvec(rotvec).as_matrix()


@given(pose=hostile_poses(),
       dofs=st.one_of(st.lists(st.one_of(st.floats(-1, 4), odd_floats), min_size=0, max_size=6), anything),
       mu=st.one_of(st.just(0.5), odd_floats))
@fuzz(FUZZ_EXAMPLES["static_grasp"])
def test_static_grasp_succeeds_or_refuses(hand, box, pose, dofs, mu):
    from cgdb_mj import static_grasp

    r = succeeds_or_refuses(static_grasp, hand, box, pose, dofs, mu=mu, seconds=20)
    if not isinstance(r, CgdbInputError):
        assert math.isfinite(r.epsilon) and (r.epsilon > 0 or r.epsilon == -1.0)
        assert np.all(np.isfinite(r.dofs)) and np.all(r.dofs >= -1e-9) and np.all(r.dofs <= 3.2)


@given(step=st.one_of(st.just(0.1), odd_floats), tolerance=st.one_of(st.just(1e-3), odd_floats))
@fuzz(FUZZ_EXAMPLES["grasp_steps"])
def test_closing_steps_succeed_or_refuse_and_never_hang(hand, box, step, tolerance):
    from cgdb_mj import static_grasp
    from cgdb_mj.grasping import approach_to_contact

    T = np.eye(4)
    T[:3, :3] = np.diag([1.0, -1.0, -1.0])
    T[2, 3] = 0.09
    r = succeeds_or_refuses(static_grasp, hand, box, T, np.zeros(4), step=step, tolerance=tolerance, seconds=20)
    if not isinstance(r, CgdbInputError):
        assert np.all(r.dofs >= 0) and np.all(r.dofs <= 3.2)
    succeeds_or_refuses(approach_to_contact, hand, box, T, np.zeros(4), step=step, tolerance=tolerance, seconds=20)


# --- configuration and CLI arguments -----------------------------------------------------------

@given(key=st.sampled_from(["max_candidates", "max_grasps", "min_wanted", "mu", "plateau", "standoff_range",
                            "max_seconds", "give_up_after", "offset_sigma"]),
       value=anything)
@fuzz(FUZZ_EXAMPLES["planner_config"])
def test_planner_config_succeeds_or_refuses(key, value):
    from cgdb_mj.planner import PlannerConfig

    try:
        with time_bound(5):
            PlannerConfig(**{key: value})
    except CgdbInputError:
        pass
    except TypeError as exc:  # a comparison of a wrong type inside the dataclass: must not happen
        pytest.fail(f"PlannerConfig({key}={value!r}) raised TypeError: {exc}")


@given(which=st.sampled_from(["PhysicsOptions", "DynamicsConfig"]),
       key=st.sampled_from(["mu", "torsional", "rolling", "timestep", "integrator", "cone", "impratio", "noslip_iterations",
                            "multiccd", "iterations", "solref", "solimp", "time_limit", "check_every", "arm_time",
                            "stall_speed", "max_penetration", "disturbance_accel", "hold_angle", "disturbance_all"]),
       value=anything)
@fuzz(FUZZ_EXAMPLES["physics"])
def test_physics_and_dynamics_options_succeed_or_refuse(which, key, value):
    from dataclasses import fields

    from cgdb_mj.dynamics import DynamicsConfig
    from cgdb_mj.scene import PhysicsOptions

    cls = PhysicsOptions if which == "PhysicsOptions" else DynamicsConfig
    if key not in {f.name for f in fields(cls)}:
        return
    try:
        made = cls(**{key: value})
    except CgdbInputError:
        return
    except (TypeError, ValueError) as exc:  # an option that fails later, inside MuJoCo or a comparison
        pytest.fail(f"{which}({key}={value!r}) raised {type(exc).__name__}: {exc}")
    v = getattr(made, key)  # accepted: a value the simulation can use
    assert not isinstance(v, float) or math.isfinite(v)


@given(key=st.sampled_from(["mu", "max_radius", "center", "edges"]), value=anything)
@fuzz(FUZZ_EXAMPLES["quality"])
def test_quality_parameters_succeed_or_refuse(key, value):
    from cgdb_mj.quality import ferrari_canny

    rng = np.random.default_rng(0)
    p = rng.normal(size=(6, 3))
    args = {"points": p, "normals": -p, "center": np.zeros(3), "max_radius": 2.0, "mu": 0.5, "edges": 8, key: value}
    succeeds_or_refuses(ferrari_canny, **args, seconds=10)


cli_values = st.one_of(st.sampled_from(["0", "-1", "-5", "nan", "inf", "1e309", "", "abc", "3.5", "notanaddress",
                                        "tcp://", "::::", "2"]), st.text(max_size=6))


@given(flag=st.sampled_from(["--workers", "--limit", "--every", "--words", "--model-timeout", "--planner-candidates",
                             "--max-faces", "--steps", "--source", "--scheduler"]),
       value=cli_values)
@fuzz(FUZZ_EXAMPLES["cli"])
def test_build_cli_arguments_are_answered_in_one_line(tmp_path_factory, capsys, flag, value):
    from cgdb_mj.build import main

    out = tmp_path_factory.mktemp("cli") / "db.zarr"
    args = ["--source", "primitives:1:0", "--out", str(out), "--quiet", "--steps", "objects", "--limit", "1"]
    if flag == "--scheduler" and value.strip() and ":" in value and value.count(":") == 1 and value[-1].isdigit():
        value = "notanaddress"  # a well-formed address would wait 30 s for its scheduler
    args += [flag, value]
    with time_bound(120):
        try:
            rc = main(args)
        except SystemExit as exc:  # argparse: a bad type or a missing value, its usage line and exit 2
            rc = exc.code
    err = capsys.readouterr().err
    assert rc in (0, 2), (args, err)
    assert "Traceback" not in err


@given(flag=st.sampled_from(["--prior", "--words", "--workers", "--limit", "--codebook-features", "--omegas",
                             "--scheduler"]),
       value=cli_values)
@fuzz(FUZZ_EXAMPLES["retrieval"])
def test_retrieval_cli_arguments_are_refused_before_any_work(tmp_path_factory, capsys, flag, value):
    from cgdb_mj.retrieval import main

    base = tmp_path_factory.mktemp("ret")
    args = ["--psb", str(base / "no_psb"), "--out", str(base / "out"), flag, value]
    t = time.perf_counter()
    with time_bound(60):
        try:
            rc = main(args)
        except SystemExit as exc:
            rc = exc.code
    err = capsys.readouterr().err
    # No PSB at that path: every run ends in a one-line error, a bad setting before the PSB is read.
    assert rc == 2 and "Traceback" not in err, (args, err)
    assert time.perf_counter() - t < 40


# --- depth input ------------------------------------------------------------------------------

@given(focal=st.one_of(st.sampled_from([1.0, 10.0, 0.1, 1000.0]), odd_floats),
       centre=st.sampled_from([(0.0, 0.0), (1000.0, 0.0), (0.0, -500.0), (math.nan, 0.0)]),
       depth=st.sampled_from([1.0, 1000.0, 0.001, -1.0, math.nan, math.inf]),
       scene=st.sampled_from([1.0, 100.0, 0.01]))
@fuzz(FUZZ_EXAMPLES["depth"])
def test_depth_input_in_other_units_or_geometry_succeeds_or_refuses(mug_views, focal, centre, depth, scene):
    # Intrinsics scaled or shifted, depth in another unit, the whole scene scaled: a scan or one line.
    from cgdb_mj.sensor import normalize_sensor_views

    depths, K, poses = mug_views
    K = K.copy()
    K[0, 0] *= focal
    K[1, 1] *= focal
    K[:2, 2] += centre
    T = poses.copy()
    T[:, :3, 3] *= scene
    with np.errstate(all="ignore"):
        got = succeeds_or_refuses(normalize_sensor_views, [d * depth * scene for d in depths], K, T)
    if not isinstance(got, CgdbInputError):
        assert np.isfinite(got.points).all() and got.radius > 0


# --- the store's metadata -------------------------------------------------------------------------

@pytest.fixture(scope="module")
def store_copy(tmp_path_factory):
    import shutil

    from cgdb_mj.demo import DEFAULT_DATABASE

    out = tmp_path_factory.mktemp("store") / "ycb.zarr"
    shutil.copytree(DEFAULT_DATABASE, out)
    return out


STORE_METADATA = ["zarr.json", "grasps/zarr.json", "grasps/epsilon/zarr.json", "scales/mass/zarr.json",
                  "grasps/offsets/zarr.json", "views/directions/zarr.json", "hands/panda/grasps/dofs/zarr.json",
                  "objects/part_offsets/zarr.json"]


@given(which=st.sampled_from(STORE_METADATA),
       spoil=st.sampled_from(["not json", "empty", "data_type int64", "data_type float32", "data_type nonsense",
                              "shape longer", "shape empty", "no chunk_grid", "attributes dropped", "node_type group"]))
@fuzz(FUZZ_EXAMPLES["store"])
def test_a_store_with_damaged_metadata_opens_and_verifies_or_refuses(store_copy, which, spoil):
    # One metadata file damaged, as a disk or a careless edit would: opening and verifying the
    # store either succeed (the damage changed nothing that matters) or refuse in one line.
    import json

    from cgdb_mj.database import Database

    path = store_copy / which
    if not path.is_file():
        return
    original = path.read_text()
    doc = json.loads(original)
    text = {"not json": "{not json", "empty": ""}.get(spoil)
    if text is None:
        if spoil.startswith("data_type") and "data_type" in doc:
            doc["data_type"] = spoil.split()[1]
        elif spoil == "shape longer" and "shape" in doc:
            doc["shape"] = [doc["shape"][0] + 1, *doc["shape"][1:]]
        elif spoil == "shape empty" and "shape" in doc:
            doc["shape"] = []
        elif spoil == "no chunk_grid":
            doc.pop("chunk_grid", None)
        elif spoil == "attributes dropped":
            doc.pop("attributes", None)
        elif spoil == "node_type group":
            doc["node_type"] = "group"
        text = json.dumps(doc)
    path.write_text(text)
    try:
        got = succeeds_or_refuses(lambda: Database(store_copy).verify(), seconds=60.0)
    finally:
        path.write_text(original)
    if spoil.startswith("data_type int64") and which.endswith(("epsilon/zarr.json", "mass/zarr.json")):
        assert isinstance(got, CgdbInputError), (which, spoil)
