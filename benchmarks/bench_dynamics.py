"""Dynamic grasp analysis on stored grasps of the default database: held shares, disturbance, speed.

A seeded sample of stored grasps (all form closure by construction) is analysed with both protocols
("paper": the fingers close on the free object; "squeeze": closed statically, then freed with the
motors on), each held grasp then takes the 6-direction disturbance test. Printed: share held, share
holding all 6 directions, static closure x dynamic outcome, median / 95th-percentile penetration and
object displacement, analyses per second on one core, beside a same-run reference (one mj_step and
one mj_collision on the settled scenes), since machines differ.

    python benchmarks/bench_dynamics.py [--n 300] [--seed 0] [--store assets/cgdb_models/ycb.zarr] [--hand barrett panda] [--out FILE]

Several ``--hand`` run one after the other on their own stored grasps, in one run, beside one
same-run reference (`grasping.collision_seconds`, the Barrett's scene of a box).

``--study`` instead compares physics options on a smaller sample (creep of a settled grasp with no
load over 1 s, penetration, speed): the measurements behind the choices in cgdb_mj.dynamics.

    python benchmarks/bench_dynamics.py --study [--n 40] [--out FILE]
"""

from __future__ import annotations

import argparse
import json
import math
import platform
import time
from collections import Counter
from dataclasses import asdict, replace

import mujoco
import numpy as np

from cgdb_mj import Database, hands
from cgdb_mj.dynamics import _STATE, DynamicsConfig, disturbance_test, dynamic_grasp, dynamic_scene
from cgdb_mj.grasping import collision_seconds, static_scene
from cgdb_mj.hands.barrett import PROXIMAL_OFFSET, distal_angle
from cgdb_mj.masses import dynamic_object
from cgdb_mj.scene import PhysicsOptions
from cgdb_mj.provenance import write_result

DEFAULT_STORE = "assets/cgdb_models/ycb.zarr"


def sample_grasps(db: Database, n: int, seed: int, per_object: int = 5, hand: str = "barrett") -> list[tuple[str, float, int]]:
    """``n`` stored grasps of ``hand`` (model, scale, row): ``per_object`` random grasps from each of
    ``n / per_object`` random (model, scale) pairs, seeded; as the build does, the grasps of one
    object share its scenes (their build is timed apart)."""
    counts = db.grasp_counts(hand)
    pairs = [(i, j) for i in range(len(db)) for j in range(len(db.scales)) if counts[i, j] >= per_object]
    rng = np.random.default_rng(seed)
    chosen = rng.choice(len(pairs), size=min(len(pairs), math.ceil(n / per_object)), replace=False)
    out = []
    for p in sorted(chosen):
        i, j = pairs[p]
        out += [(db.names[i], db.scales[j], int(k)) for k in sorted(rng.choice(counts[i, j], per_object, replace=False))]
    return out[:n]


def reference_costs(hand, objects, results, config) -> dict:
    """Median seconds of one mj_step and one mj_collision on settled dynamic scenes of this run."""
    step, coll = [], []
    for (obj, r) in zip(objects, results):
        if r.settled_state is None:
            continue
        sc = dynamic_scene(hand, obj, replace(config.physics, mu=r.mu))
        m, d = sc.model, sc.data
        mujoco.mj_setState(m, d, r.settled_state, _STATE)
        t = time.perf_counter()
        mujoco.mj_step(m, d, nstep=50)
        step.append((time.perf_counter() - t) / 50)
        t = time.perf_counter()
        for _ in range(50):
            mujoco.mj_collision(m, d)
        coll.append((time.perf_counter() - t) / 50)
    return {"mj_step_s": float(np.median(step)), "mj_collision_s": float(np.median(coll))}


def run_protocol(hand, db, picks, protocol, config, objects) -> dict:
    results, disturbed = [], []
    t_close = t_dist = 0.0
    for (name, scale, k) in picks:
        obj = objects[(name, scale)]
        g = db.grasps(name, scale, hand=hand.name)
        t = time.perf_counter()
        r = dynamic_grasp(hand, obj, g["T_object_palm"][k], g["pregrasp_dofs"][k], protocol=protocol, config=config)
        t_close += time.perf_counter() - t
        t = time.perf_counter()
        disturbed.append(disturbance_test(hand, obj, r, config=config))
        t_dist += time.perf_counter() - t
        results.append(r)
    n = len(results)
    held = np.array([r.held for r in results])
    dirs = np.array([x.directions_held for x in disturbed])
    pen = np.array([r.max_penetration for r in results if r.valid])
    disp = np.array([r.displacement for r in results if r.valid])
    rot = np.degrees([r.rotation for r in results if r.valid])
    steps = sum(r.steps for r in results)
    # How far a coupled finger's distal joint is from proximal/3 + offset once settled, under load.
    lag = [abs(q[j + 1] - distal_angle(q[j] - PROXIMAL_OFFSET)) for r in results if r.valid
           for q in [r.joint_angles] for f, j in enumerate((1, 4, 6)) if not r.breakaway[f]] if hand.name == "barrett" else [0.0]
    ref = reference_costs(hand, [objects[(p[0], p[1])] for p in picks][:60], results[:60], config)
    # The disturbance test's early exit against stepping every direction's whole second.
    full = replace(config, disturbance_early_exit=False)
    pairs = [(objects[(p[0], p[1])], r, x) for p, r, x in zip(picks, results, disturbed) if r.held][:40]
    agree = [disturbance_test(hand, obj, r, config=full).directions_held == x.directions_held for obj, r, x in pairs]
    return {
        "protocol": protocol, "n": n,
        "held": float(held.mean()), "all_6_directions": float(np.mean(dirs == 6)),
        "directions_held_histogram": {int(k): int(v) for k, v in sorted(Counter(dirs.tolist()).items())},
        # Every stored grasp is a static closure (ε > 0); its rows split them by whether the static
        # closure had fingers passing through each other (static analysis does not collide them).
        "outcome_table": {
            "static closure, fingers clear": dict(Counter(r.reason or "held" for r in results
                                                          if r.start_self_penetration <= 1e-3)),
            "static closure, fingers overlapping > 1 mm at the start": dict(Counter(
                r.reason or "held" for r in results if r.start_self_penetration > 1e-3))},
        "penetration_mm": {"median": float(np.median(pen) * 1e3), "p95": float(np.percentile(pen, 95) * 1e3),
                           "max": float(pen.max() * 1e3)},
        "displacement_mm": {"median": float(np.median(disp) * 1e3), "p95": float(np.percentile(disp, 95) * 1e3)},
        "rotation_deg": {"median": float(np.median(rot)), "p95": float(np.percentile(rot, 95))},
        "coupling_lag_deg": {"median": float(np.degrees(np.median(lag))), "max": float(np.degrees(np.max(lag)))},
        "start_self_penetration_over_1mm": float(np.mean([r.start_self_penetration > 1e-3 for r in results])),
        "settle_time_s_median": float(np.median([r.settle_time for r in results])),
        "steps_total": int(steps),
        "seconds_close_settle": t_close, "seconds_disturbance": t_dist,
        "analyses_per_s": n / t_close, "analyses_with_disturbance_per_s": n / (t_close + t_dist),
        "steps_per_s_in_analysis": steps / t_close,
        "reference": ref, "reference_steps_per_s": 1.0 / ref["mj_step_s"],
        "early_exit_agrees_with_full_second": f"{sum(agree)}/{len(agree)}",
    }


def creep(hand, obj, r, config, seconds=1.0) -> tuple[float, float]:
    """Object drift (mm/s, deg/s) of a settled grasp stepped ``seconds`` more with no load."""
    sc = dynamic_scene(hand, obj, replace(config.physics, mu=r.mu))
    m, d = sc.model, sc.data
    from cgdb_mj.dynamics import _restore

    _restore(sc, r)
    mujoco.mj_setState(m, d, r.settled_state, _STATE)
    mujoco.mj_forward(m, d)
    x0, q0 = d.xipos[sc.object_body].copy(), d.xquat[sc.object_body].copy()
    mujoco.mj_step(m, d, nstep=int(round(seconds / m.opt.timestep)))
    dx = np.linalg.norm(d.xipos[sc.object_body] - x0)
    da = 2 * math.acos(min(1.0, abs(float(np.dot(q0, d.xquat[sc.object_body])))))
    return dx * 1e3 / seconds, math.degrees(da) / seconds


def study(hand, db, picks, objects) -> dict:
    base = PhysicsOptions()
    variants = {
        "chosen": base,
        "prototype (euler, pyramidal, impratio 1, no noslip, no multiccd, default solref/solimp)": replace(
            base, integrator="euler", cone="pyramidal", impratio=1.0, noslip_iterations=0, multiccd=False,
            solref=(0.02, 1.0), solimp=(0.9, 0.95, 0.001, 0.5, 2.0), eq_solref=(0.02, 1.0),
            eq_solimp=(0.9, 0.95, 0.001, 0.5, 2.0)),
        "chosen, no noslip": replace(base, noslip_iterations=0),
        "chosen, no multiccd": replace(base, multiccd=False),
        "chosen, impratio 1": replace(base, impratio=1.0),
        "chosen, default solref/solimp": replace(base, solref=(0.02, 1.0), solimp=(0.9, 0.95, 0.001, 0.5, 2.0),
                                                 eq_solref=(0.02, 1.0), eq_solimp=(0.9, 0.95, 0.001, 0.5, 2.0)),
        "chosen, timestep 4 ms (solref 0.008)": replace(base, timestep=0.004, solref=(0.008, 1.0), eq_solref=(0.008, 1.0)),
    }
    out = {}
    for label, phys in variants.items():
        config = DynamicsConfig(physics=phys)
        rows, t0, steps = [], time.perf_counter(), 0
        results = []
        for (name, scale, k) in picks:
            obj = objects[(name, scale)]
            g = db.grasps(name, scale, hand=hand.name)
            r = dynamic_grasp(hand, obj, g["T_object_palm"][k], g["pregrasp_dofs"][k], protocol="squeeze", config=config)
            steps += r.steps
            results.append((obj, r))
        dt = time.perf_counter() - t0
        for obj, r in results:
            if r.held:
                rows.append(creep(hand, obj, r, config))
        c = np.array(rows) if rows else np.zeros((1, 2))
        pen = np.array([r.max_penetration for _, r in results if r.valid]) * 1e3
        out[label] = {"held": float(np.mean([r.held for _, r in results])),
                      "creep_mm_per_s_median": float(np.median(c[:, 0])), "creep_mm_per_s_p95": float(np.percentile(c[:, 0], 95)),
                      "creep_deg_per_s_median": float(np.median(c[:, 1])), "creep_deg_per_s_p95": float(np.percentile(c[:, 1], 95)),
                      "penetration_mm_median": float(np.median(pen)), "penetration_mm_p95": float(np.percentile(pen, 95)),
                      "penetration_mm_max": float(pen.max()), "analyses_per_s": len(picks) / dt, "steps_per_s": steps / dt}
        print(json.dumps({label: out[label]}))
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=None, help="grasps in the sample (default 300; 40 with --study)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--store", default=DEFAULT_STORE)
    ap.add_argument("--hand", nargs="+", default=["barrett"], choices=hands.names(), help="hands, one after the other")
    ap.add_argument("--study", action="store_true", help="compare physics options instead (the first hand)")
    ap.add_argument("--out", default=None, help="write the figures as JSON to this file (default: nothing written)")
    args = ap.parse_args()
    n = args.n or (40 if args.study else 300)
    db = Database(args.store)
    reference = collision_seconds(hands.load("barrett"))
    report = {"command": "python benchmarks/bench_dynamics.py " + " ".join(
        f"--{k} {v}" if not isinstance(v, bool) else f"--{k}" for k, v in
        (("n", n), ("seed", args.seed), ("store", args.store), ("hand", " ".join(args.hand)), ("study", args.study))
        if v is not False),
        "machine": platform.processor() or platform.machine(), "mujoco": mujoco.__version__,
        "config": json.loads(json.dumps(asdict(DynamicsConfig()), default=str)),
        "mj_collision_reference_us": reference * 1e6, "hands": {}}
    print(f"same-run reference: mj_collision {reference * 1e6:.1f} us (Barrett, reference box)")
    for name in args.hand:
        hand = hands.load(name)
        report["hands"][name] = bench_hand(hand, db, n, args)
        if args.study:
            break
    if args.out:
        write_result(args.out, report)


def bench_hand(hand, db: Database, n: int, args) -> dict:
    """The figures of one hand's stored grasps (module docstring), printed and returned."""
    picks = sample_grasps(db, n, args.seed, hand=hand.name)
    objects = {(p[0], p[1]): dynamic_object(db, p[0], p[1]) for p in picks}
    # Each object's scenes are built once, as in the build step, and timed apart.
    t = time.perf_counter()
    for obj in objects.values():
        dynamic_scene(hand, obj, DynamicsConfig().physics)
        static_scene(hand, obj)
    scene_build = (time.perf_counter() - t) / len(objects)
    report = {"objects": len(objects), "scene_build_s_per_object": scene_build}
    print(f"--- {hand.name}: {len(picks)} grasps of {len(objects)} (model, scale) pairs; scenes built in "
          f"{scene_build:.3f} s per object")
    if args.study:
        report["study"] = study(hand, db, picks, objects)
        return report
    for protocol in ("squeeze", "paper"):
        rep = run_protocol(hand, db, picks, protocol, DynamicsConfig(), objects)
        report[protocol] = rep
        print(f"{protocol}: {rep['n']} grasps, held {rep['held']:.1%}, all 6 directions {rep['all_6_directions']:.1%}"
              f" {rep['directions_held_histogram']}")
        for row, cells in rep["outcome_table"].items():
            print(f"  {row}: {cells}")
        print(f"  coupling lag (coupled fingers, settled) deg median {rep['coupling_lag_deg']['median']:.3f} max"
              f" {rep['coupling_lag_deg']['max']:.3f}; settle time median {rep['settle_time_s_median']:.2f} s;"
              f" fingers overlapping > 1 mm at the start in {rep['start_self_penetration_over_1mm']:.1%}")
        print(f"  disturbance early exit agrees with the full second on {rep['early_exit_agrees_with_full_second']} held grasps")
        print(f"  penetration mm median {rep['penetration_mm']['median']:.2f} p95 {rep['penetration_mm']['p95']:.2f}"
              f" max {rep['penetration_mm']['max']:.2f}; displacement mm median {rep['displacement_mm']['median']:.2f}"
              f" p95 {rep['displacement_mm']['p95']:.2f}; rotation deg median {rep['rotation_deg']['median']:.2f}"
              f" p95 {rep['rotation_deg']['p95']:.2f}")
        print(f"  {rep['analyses_per_s']:.1f} analyses/s (close + settle), {rep['analyses_with_disturbance_per_s']:.1f}/s"
              f" with the 6-direction test, one core; {rep['steps_per_s_in_analysis']:.0f} steps/s in the analysis vs"
              f" reference mj_step {rep['reference']['mj_step_s'] * 1e6:.0f} us ({rep['reference_steps_per_s']:.0f}/s),"
              f" mj_collision {rep['reference']['mj_collision_s'] * 1e6:.0f} us")
    return report


if __name__ == "__main__":
    main()
