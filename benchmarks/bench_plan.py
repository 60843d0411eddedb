"""Full plans from simulated partial scans of the default database (`plan.plan_from_scan`): time per
stage, and how often the top-ranked candidates close on the true object.

Each scan: 3 noisy depth images of a scale-1.0 model from random nearby directions
(`sensor.simulated_scan`), re-expressed in a random sensor frame; the scanned model left out of
matching (the paper's protocol). Its plan (k = 3 neighbours, 2 scales each, alignment, transfer,
cross-test) ranks the candidates; the first n of each order are closed statically on the true
object (`grasping.static_grasp`), for the cross-test order, the own-ε order and a seeded random
order of the same candidates, and an oracle (any candidate closes). A same-run reference, the
cost of one `mj_collision` call on the mug scene, is printed beside the times, and the cost of the
dynamic check's simulations on the scan's hull and on the neighbours, held or not.

    python benchmarks/bench_plan.py [--scans 100] [--seed 0] [--passes 2] [--paper] [--workers 1] [--out FILE]
"""

from __future__ import annotations

import argparse
import resource
import sys
import time
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation
from tqdm import tqdm

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from cgdb_mj.simulation_pool import SimulationPool  # noqa: E402
from cgdb_mj.database import Database  # noqa: E402
from cgdb_mj.demo import DEFAULT_DATABASE  # noqa: E402
from cgdb_mj.errors import CgdbInputError  # noqa: E402
from cgdb_mj.grasping import collision_seconds, static_grasp  # noqa: E402
from cgdb_mj.hands.barrett import BarrettHand  # noqa: E402
from cgdb_mj.plan import SCAN, plan_from_scan  # noqa: E402
from cgdb_mj.ranking import dynamic_simulate, own_epsilon_order, random_order  # noqa: E402
from cgdb_mj.sensor import nearby_directions, simulated_scan, transform_scan  # noqa: E402
from cgdb_mj.provenance import write_result  # noqa: E402

TOP = 5


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0], formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    ap.add_argument("--db", default=str(DEFAULT_DATABASE))
    ap.add_argument("--scans", type=int, default=100, help="scans, spread evenly over the models")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--passes", type=int, default=2,
                    help="plan the scans this many times; the first is cold, the last warm (models in memory)")
    ap.add_argument("--paper", action="store_true", help="time the paper's planner (reach, clearance, verify 0) beside")
    ap.add_argument("--workers", type=int, default=1,
                    help="simulate in this many worker processes (cgdb_mj.simulation_pool); 1: in this one")
    ap.add_argument("--out", type=Path, default=None, help="write the report here (JSON)")
    args = ap.parse_args()
    if args.passes < 1 or args.workers < 1 or args.scans < 1:
        ap.error("--passes, --workers and --scans take at least 1")

    db = Database(args.db)
    hand = BarrettHand()
    ref = collision_seconds(hand, db.object_model("025_mug", 1.0))
    orders = ("cross_test", "own_epsilon", "random")
    success = {o: np.zeros(TOP) for o in orders}
    oracle, n_ok, failed = 0, 0, []
    check = dynamic_simulate(hand, mu=db.config.planner.mu)  # the planner's default, timed
    sims: dict[str, list[float]] = {}

    def timed(c, m):
        t = time.perf_counter()
        held, eps = check(c, m)
        dt = time.perf_counter() - t
        sims.setdefault("scan" if m.name == SCAN else "neighbour", []).append(dt)
        sims.setdefault("held" if held else "dropped", []).append(dt)
        return held, eps

    scans = []
    for j in range(args.scans):
        name = db.names[j % len(db)]
        seed = args.seed * 100_000 + j
        obj = db.object_model(name, 1.0)
        scan = simulated_scan(obj, nearby_directions(3, 0.4, seed), seed=seed, params=db.config.views)
        T = np.eye(4)
        T[:3, :3] = Rotation.random(random_state=seed).as_matrix()
        T[:3, 3] = np.random.default_rng(seed).normal(size=3)
        scans.append((name, seed, obj, T, transform_scan(scan, T)))

    pool = SimulationPool(db, hand, args.workers) if args.workers > 1 else None
    passes: list[dict[str, list[float]]] = [{} for _ in range(args.passes)]
    paper: list[dict[str, list[float]]] = [{} for _ in range(args.passes)]
    first_orders: dict[int, np.ndarray] = {}
    changed = 0
    for p in range(args.passes):
        for j, (name, seed, obj, T, scan) in enumerate(tqdm(scans, desc=f"plans, pass {p + 1}", unit="scan")):
            try:
                plan = plan_from_scan(scan, db, hand, k=3, exclude=name, pool=pool,
                                      verify_simulate=timed if pool is None else None)
            except CgdbInputError as exc:
                if p == 0:
                    failed.append((name, str(exc)))
                continue
            for key, v in plan.seconds.items():
                passes[p].setdefault(key, []).append(v)
            if args.paper:
                for key, v in plan_from_scan(scan, db, hand, k=3, exclude=name, reach=0, clearance=0,
                                             verify=0, pool=pool).seconds.items():
                    paper[p].setdefault(key, []).append(v)
            if p:
                changed += not np.array_equal(plan.order, first_orders[j])
                continue
            first_orders[j] = plan.order
            cands = plan.transferred
            if not cands:
                failed.append((name, "no candidates"))
                continue
            n_ok += 1
            T_inv = np.linalg.inv(T)
            closes = {}

            def closed(i: int) -> bool:
                if i not in closes:
                    c = cands[i]
                    closes[i] = static_grasp(hand, obj, T_inv @ c.T_sensor_palm, c.pregrasp_dofs).form_closure
                return closes[i]

            for o, order in (("cross_test", plan.order), ("own_epsilon", own_epsilon_order(cands)),
                             ("random", random_order(len(cands), seed))):
                hits = np.array([closed(int(i)) for i in order[:TOP]] + [False] * (TOP - min(TOP, len(order))))
                success[o] += np.cumsum(hits) > 0
            oracle += any(closed(i) for i in range(len(cands)))

    if pool is not None:
        pool.close()

    def medians(stage: dict[str, list[float]]) -> dict[str, float]:
        return {k: float(np.median(v)) for k, v in stage.items()}

    stage = passes[0]
    report = {
        "db": args.db, "scans": args.scans, "planned": n_ok, "failed": failed,
        "top_n_success": {o: (success[o] / max(n_ok, 1)).tolist() for o in orders},
        "oracle": oracle / max(n_ok, 1),
        "seconds_median": medians(stage),
        "seconds_p90": {k: float(np.percentile(v, 90)) for k, v in stage.items()},
        # Later passes plan the same scans again with the store's models already in the
        # planner's memory: a robot planning on one store, past its first sight of each model.
        "seconds_median_warm": medians(passes[-1]) if args.passes > 1 else None,
        "paper_seconds_median": medians(paper[0]) if args.paper else None,
        "paper_seconds_median_warm": medians(paper[-1]) if args.paper and args.passes > 1 else None,
        "orders_changed_between_passes": changed,
        "simulation_workers": args.workers,
        "max_rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024,  # this process, not a pool's workers
        "verify_simulation_seconds_median": {k: float(np.median(v)) for k, v in sims.items()},
        "verify_simulations": {k: len(v) for k, v in sims.items()},
        "mj_collision_seconds": ref,
    }
    print(f"{n_ok} of {args.scans} scans planned (scanned model left out); share whose top-n candidate closes on the true object:")
    for o in orders:
        print(f"  {o:12s} " + "  ".join(f"top{n + 1} {x:.3f}" for n, x in enumerate(report["top_n_success"][o])))
    print(f"  oracle (any candidate) {report['oracle']:.3f}")
    for label, key in (("", "seconds_median"), (", warm", "seconds_median_warm"), (", paper's planner", "paper_seconds_median"),
                       (", paper's planner, warm", "paper_seconds_median_warm")):
        if report[key]:
            print(f"median seconds per plan{label}: " + ", ".join(f"{k} {v:.3f}" for k, v in report[key].items()))
    print(f"orders that changed between passes: {changed}; max resident {report['max_rss_mb']:.0f} MB")
    print("the dynamic check's simulations, median seconds: " + ", ".join(
        f"{k} {np.median(v):.3f} ({len(v)})" for k, v in sims.items()))
    print(f"reference: one mj_collision call on the mug scene {ref * 1e6:.1f} µs")
    if args.out:
        write_result(args.out, report)


if __name__ == "__main__":
    main()
