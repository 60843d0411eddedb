"""Static grasps per second per core (closure + ε) on the YCB mug, and where the time goes.

200 random approach poses: a random approach direction towards the centre of mass, a random roll
and spread, fingers open; the palm first approaches to contact (GraspIt!'s approachToContact, not
timed in the throughput), then `static_grasp` closes and evaluates; each hand in turn, in one run
with one same-run reference. Run:

    python benchmarks/bench_closure.py [--n 200] [--object 025_mug] [--seed 0] [--hand barrett panda] [--json FILE]
"""

from __future__ import annotations

import argparse
import cProfile
import pstats
import time

import numpy as np

from cgdb_mj import ObjectModel, hands, static_grasp
from cgdb_mj.collections import ycb
from cgdb_mj.grasping import collision_seconds, sample_pregrasps
from cgdb_mj.provenance import write_result


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=200)
    ap.add_argument("--object", default="025_mug")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--hand", nargs="+", default=["barrett"], choices=hands.names(), help="hands, in turn")
    ap.add_argument("--json", default=None, help="write the figures here")
    args = ap.parse_args()

    t = time.perf_counter()
    obj = ObjectModel.from_mesh(ycb()[args.object].load_mesh(), args.object)
    print(f"object {args.object}: {obj.n_parts} convex parts, load {time.perf_counter() - t:.2f} s (coacd cached after the first run)")
    reference = collision_seconds(hands.load("barrett"))
    out = {"object": args.object, "n": args.n, "seed": args.seed, "mj_collision_us": reference * 1e6, "hands": {}}
    for name in args.hand:
        print(f"--- {name}")
        out["hands"][name] = bench(hands.load(name), obj, args, reference)
    if args.json:
        write_result(args.json, out)


def bench(hand, obj, args, reference: float) -> dict:
    """Throughput and time shares of ``hand``'s static grasps on ``obj``."""
    poses = sample_pregrasps(hand, obj, args.n, args.seed)
    static_grasp(hand, obj, *poses[0])  # builds the scene once, outside the timing

    t = time.perf_counter()
    results = [static_grasp(hand, obj, T, d) for T, d in poses]
    dt = time.perf_counter() - t
    closure = np.mean([r.form_closure for r in results])
    contacts = np.mean([r.n_contacts for r in results])
    print(f"static grasps: {len(results)} in {dt:.3f} s = {len(results) / dt:.0f} grasps/s on one core "
          f"(same-run reference: mj_collision {reference * 1e6:.1f} µs, Barrett on the reference box)")
    print(f"form closure {closure:.0%}, mean contacts {contacts:.1f}, mean ε of closures "
          f"{np.mean([r.epsilon for r in results if r.form_closure] or [0]):.4f}")

    prof = cProfile.Profile()
    prof.enable()
    for T, d in poses:
        static_grasp(hand, obj, T, d)
    prof.disable()
    stats = pstats.Stats(prof).stats
    total = sum(v[2] for v in stats.values())

    def self_time(func: str) -> float:
        return sum(v[2] for (_, _, f), v in stats.items() if func in f)

    # scipy's ConvexHull is compiled code cProfile cannot see into: count the whole `_hull` call.
    qhull = sum(v[3] for (file, _, f), v in stats.items() if f == "_hull" and file.endswith("quality.py"))
    share = {
        "MuJoCo collision (mj_collision)": self_time("mj_collision"),
        "MuJoCo kinematics (mj_kinematics)": self_time("mj_kinematics"),
        "qhull (ε's inner hulls)": qhull,
    }
    print("time shares (cProfile):")
    for k, v in share.items():
        print(f"  {k:36s} {v / total:6.1%}")
    print(f"  {'Python and numpy (the rest)':36s} {1 - sum(share.values()) / total:6.1%}")
    return {"seconds": dt, "grasps_per_second": len(results) / dt, "form_closure": float(closure),
            "mean_contacts": float(contacts), "time_shares": {k: v / total for k, v in share.items()}}


if __name__ == "__main__":
    main()
