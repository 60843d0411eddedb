"""Below the stages: where a warm plan's time goes inside its two largest costs, for whoever takes
the plan-latency work further (issue 34). Two measurements on one core:

- **A dynamic step.** Stored grasps of the default database analysed as the planner's dynamic
  check does (the squeeze protocol, the disturbance test to its first failure), with MuJoCo's own
  timers on (``mjcb_time``): microseconds per step in each of MuJoCo's stages, beside the wall
  time per step of the whole analysis (the rest: the squeeze's static closing, the ε of the final
  contacts, the Python settle loop and the hand's controller).
- **The ε hulls.** Scans as `bench_plan` makes them (its directions and seeds, each scan in
  `sensor.random_frame`) planned twice, the second pass counted: each Qhull call of
  `quality.epsilon` by its options and outcome (Q0 first, Qx where Q0 fails, QJ last), with its time
  and its number of points, and the hulls' share of the counted pass.

    python benchmarks/plan_time_breakdown.py [--grasps 30] [--scans 20] [--out FILE]
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import mujoco
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
import cgdb_mj.quality as quality  # noqa: E402
from cgdb_mj.database import Database  # noqa: E402
from cgdb_mj.demo import DEFAULT_DATABASE  # noqa: E402
from cgdb_mj.dynamics import UNTIL_FAILURE, dynamic_grasp, dynamic_scene  # noqa: E402
from cgdb_mj.grasping import collision_seconds  # noqa: E402
from cgdb_mj.hands.barrett import BarrettHand  # noqa: E402
from cgdb_mj.masses import dynamic_object  # noqa: E402
from cgdb_mj.plan import plan_from_scan  # noqa: E402
from cgdb_mj.provenance import write_result  # noqa: E402
from cgdb_mj.sensor import nearby_directions, random_frame, simulated_scan, transform_scan  # noqa: E402


def step_timers(db: Database, hand, n_grasps: int) -> dict:
    """MuJoCo's stage timers per step (µs) over the first stored grasp of ``n_grasps`` models, and
    the analysis' wall time per step (closing, settling and the disturbance test alike), each grasp
    analysed a second time, its scenes compiled."""
    t0 = time.perf_counter()
    mujoco.set_mjcb_time(lambda: (time.perf_counter() - t0) * 1e6)
    totals: dict[str, float] = {}
    steps, wall, held = 0, 0.0, 0
    names = db.names[:n_grasps]
    try:
        for name in names:
            obj = dynamic_object(db, name, 1.0)
            g = db.grasps(name, 1.0)
            data = dynamic_scene(hand, obj, UNTIL_FAILURE.physics).data
            # Once untimed, so that the scenes (the squeeze's static one too) are compiled: a warm plan's.
            dynamic_grasp(hand, obj, g["T_object_palm"][0], g["pregrasp_dofs"][0], protocol="squeeze",
                          config=UNTIL_FAILURE, disturb=True)
            t = time.perf_counter()  # the closing starts with mj_resetData, which zeroes the timers
            r = dynamic_grasp(hand, obj, g["T_object_palm"][0], g["pregrasp_dofs"][0], protocol="squeeze",
                              config=UNTIL_FAILURE, disturb=True)
            wall += time.perf_counter() - t
            held += r.held_against_all
            # MuJoCo counts every step, the disturbance test's too (a result counts its closing's only).
            steps += data.timer[mujoco.mjtTimer.mjTIMER_STEP].number
            for k, timer in enumerate(data.timer):
                stage = mujoco.mjtTimer(k).name.removeprefix("mjTIMER_").lower()
                totals[stage] = totals.get(stage, 0.0) + timer.duration
    finally:
        mujoco.set_mjcb_time(None)
    return {"grasps": len(names), "held_against_all": held, "steps": steps,
            "us_per_step": {k: round(v / max(steps, 1), 2) for k, v in totals.items() if v},
            "wall_us_per_step": round(wall / max(steps, 1) * 1e6, 2)}


def hull_calls(db: Database, hand, n_scans: int) -> dict:
    """Each ConvexHull call of `quality` in a warm pass of ``n_scans`` plans, by options and outcome."""
    scans = []
    for j in range(n_scans):
        name = db.names[j % len(db)]
        obj = db.object_model(name, 1.0)
        scan = simulated_scan(obj, nearby_directions(3, 0.4, j), seed=j, params=db.config.views)
        scans.append((name, transform_scan(scan, random_frame(j))))
    for name, scan in scans:  # cold: the store's models loaded and compiled
        plan_from_scan(scan, db, hand, k=3, exclude=name)
    calls: dict[str, list[tuple[float, int]]] = {}
    hull = quality.ConvexHull

    def counted(points, qhull_options=None):
        t = time.perf_counter()
        try:
            out = hull(points, qhull_options=qhull_options)
        except quality.QhullError:
            calls.setdefault(f"{qhull_options} failed", []).append((time.perf_counter() - t, len(points)))
            raise
        calls.setdefault(f"{qhull_options} ok", []).append((time.perf_counter() - t, len(points)))
        return out

    quality.ConvexHull = counted
    try:
        t = time.perf_counter()
        for name, scan in scans:
            plan_from_scan(scan, db, hand, k=3, exclude=name)
        total = time.perf_counter() - t
    finally:
        quality.ConvexHull = hull
    rows = {}
    for key, v in calls.items():
        a = np.array(v)
        rows[key] = {"calls": len(a), "seconds": round(float(a[:, 0].sum()), 3),
                     "mean_us": round(float(a[:, 0].mean()) * 1e6, 1), "median_points": int(np.median(a[:, 1]))}
    hull_seconds = sum(r["seconds"] for r in rows.values())
    fallback = sum(r["seconds"] for k, r in rows.items() if not k.startswith("Q0 ok"))
    return {"scans": n_scans, "warm_seconds_per_plan": round(total / n_scans, 3), "calls": rows,
            "hull_share_of_plan": round(hull_seconds / total, 3),
            "fallback_share_of_hulls": round(fallback / hull_seconds, 3) if hull_seconds else 0.0}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--grasps", type=int, default=30, help="models whose first stored grasp is analysed dynamically")
    ap.add_argument("--scans", type=int, default=20, help="scans planned, counted on the second pass")
    ap.add_argument("--out", help="write the report here (JSON)")
    args = ap.parse_args()
    db, hand = Database(DEFAULT_DATABASE), BarrettHand()
    ref = collision_seconds(hand, db.object_model("025_mug", 1.0))
    report = {"dynamic_step": step_timers(db, hand, args.grasps), "epsilon_hulls": hull_calls(db, hand, args.scans),
              "mj_collision_us": round(ref * 1e6, 1)}
    d, e = report["dynamic_step"], report["epsilon_hulls"]
    print(f"dynamic analysis, {d['grasps']} grasps ({d['held_against_all']} held against all 6), {d['steps']} steps: "
          f"{d['wall_us_per_step']} µs wall per step; MuJoCo's timers, µs per step:")
    for k, v in d["us_per_step"].items():
        print(f"  {k:<16} {v:7.2f}")
    print(f"ε hulls in a warm pass of {e['scans']} plans ({e['warm_seconds_per_plan']} s a plan): "
          f"{e['hull_share_of_plan']:.0%} of it, fallbacks {e['fallback_share_of_hulls']:.0%} of the hulls' time")
    for k, r in e["calls"].items():
        print(f"  {k:<10} {r['calls']:6d} calls  {r['seconds']:7.3f} s  mean {r['mean_us']:7.1f} µs  "
              f"median {r['median_points']} points")
    print(f"reference: one mj_collision call on the mug scene {report['mj_collision_us']} µs")
    if args.out:
        write_result(args.out, report)


if __name__ == "__main__":
    main()
