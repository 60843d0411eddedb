"""cgdb_mj: data-driven grasping from partial sensor data, on MuJoCo.

The public names are imported lazily so that ``import cgdb_mj`` stays cheap (no MuJoCo model,
renderer or Dask at import time). None is named as a submodule: importing ``cgdb_mj.build`` makes
``cgdb_mj.build`` that module, so the build and alignment functions are ``cgdb_mj.build.build``
and ``cgdb_mj.align.align``.
"""

from __future__ import annotations

import importlib

__version__ = "0.1.0"  # the one place the version is set (pyproject.toml reads it)

_EXPORTS = {
    "CgdbInputError": "cgdb_mj.errors",
    # the hand, objects, scenes, static analysis and quality
    "BarrettHand": "cgdb_mj.hands.barrett",
    "Hand": "cgdb_mj.hands.base",
    "MjcfHand": "cgdb_mj.hands.mjcf",
    "HandDescription": "cgdb_mj.hands.mjcf",
    "DofSpec": "cgdb_mj.hands.mjcf",
    "MotorSpec": "cgdb_mj.hands.mjcf",
    "ObjectModel": "cgdb_mj.objects",
    "CoacdParams": "cgdb_mj.objects",
    "GraspScene": "cgdb_mj.scene",
    "GraspResult": "cgdb_mj.grasping",
    "static_grasp": "cgdb_mj.grasping",
    "approach_to_contact": "cgdb_mj.grasping",
    "sample_pregrasps": "cgdb_mj.grasping",
    "ferrari_canny": "cgdb_mj.quality",
    "epsilon": "cgdb_mj.quality",
    # dynamic analysis
    "PhysicsOptions": "cgdb_mj.scene",
    "DynamicsConfig": "cgdb_mj.dynamics",
    "DynamicResult": "cgdb_mj.dynamics",
    "dynamic_grasp": "cgdb_mj.dynamics",
    "disturbance_test": "cgdb_mj.dynamics",
    # the database
    "Database": "cgdb_mj.database",
    "BuildConfig": "cgdb_mj.database",
    "PlannerConfig": "cgdb_mj.planner",
    "PlannedGrasps": "cgdb_mj.planner",
    "plan_grasps": "cgdb_mj.planner",
    # views, features, codebook, descriptors
    "DepthRenderer": "cgdb_mj.views",
    "ViewParams": "cgdb_mj.views",
    "RendererUnavailable": "cgdb_mj.views",
    "viewpoints": "cgdb_mj.views",
    "render_views": "cgdb_mj.views",
    "backproject": "cgdb_mj.views",
    "camera_intrinsics": "cgdb_mj.views",
    "normalize_sensor_views": "cgdb_mj.sensor",
    "SiftParams": "cgdb_mj.features",
    "object_features": "cgdb_mj.features",
    "Codebook": "cgdb_mj.codebook",
    "build_codebook": "cgdb_mj.codebook",
    "pack_bags": "cgdb_mj.descriptors",
    "caps": "cgdb_mj.descriptors",
    "jaccard": "cgdb_mj.descriptors",
    "match": "cgdb_mj.descriptors",
    "CapIndex": "cgdb_mj.descriptors",
    "zernike_descriptor": "cgdb_mj.zernike",
    # a partial scan's neighbours
    "simulated_scan": "cgdb_mj.sensor",
    "nearby_directions": "cgdb_mj.sensor",
    "Neighbours": "cgdb_mj.neighbours",
    "nearest_models": "cgdb_mj.neighbours",
    "sensed_cap": "cgdb_mj.neighbours",
    "sensed_omega": "cgdb_mj.neighbours",
    "smallest_cap": "cgdb_mj.neighbours",
    "SensorViews": "cgdb_mj.sensor",
    "load_depth": "cgdb_mj.sensor",
    "transform_scan": "cgdb_mj.sensor",
    # planning from a partial scan
    "AlignParams": "cgdb_mj.align",
    "Alignment": "cgdb_mj.align",
    "ModelSurface": "cgdb_mj.align",
    "Candidate": "cgdb_mj.ranking",
    "TestModel": "cgdb_mj.ranking",
    "cross_test": "cgdb_mj.ranking",
    "cross_test_order": "cgdb_mj.ranking",
    "own_epsilon_order": "cgdb_mj.ranking",
    "random_order": "cgdb_mj.ranking",
    "verify_order": "cgdb_mj.ranking",
    "Plan": "cgdb_mj.plan",
    "PlannedGrasp": "cgdb_mj.plan",
    "plan_from_scan": "cgdb_mj.plan",
    "SimulationPool": "cgdb_mj.simulation_pool",
    "render_scene": "cgdb_mj.pictures",
}

__all__ = sorted(_EXPORTS)


def __getattr__(name: str):
    if name in _EXPORTS:
        value = getattr(importlib.import_module(_EXPORTS[name]), name)
        globals()[name] = value
        return value
    raise AttributeError(f"module 'cgdb_mj' has no attribute {name!r}")


def __dir__():
    return sorted(list(globals()) + __all__)
