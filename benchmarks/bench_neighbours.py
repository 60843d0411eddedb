"""Neighbours of simulated partial scans on a database (``cgdb_mj.neighbours``): how often a scanned
model is found first / among the 3 nearest, by the solid angle its CapSets are matched at, and the
seconds per scan.

Each scan: ``--views`` noisy depth images of a database model (scale 1.0) from random nearby
directions (``sensor.nearby_directions``, ``--spread``) through a 320 x 240, 45-degree camera at 4
bounding-sphere radii (``sensor.simulated_scan``), normalised to the database's view geometry. The
sensed Cap is matched against every model's CapSet at each stored Ω (through the store's
``CapIndex``, as `nearest_models` matches), at the Ω `nearest_models` picks (the smallest stored
Ω at least the sensed one) and at the stored Ω nearest the sensed one.

With ``--leave-out`` the scanned model is left out of the store it is matched against (the paper's
grasping protocol) and a hit is a neighbour of the scanned model's class (its most specific label):
how well a scan of an unseen object finds models of its kind. ``--limit N`` scans every
(len / N)-th model only.

    python benchmarks/bench_neighbours.py [--db assets/cgdb_models/ycb.zarr] [--seeds 2] [--views 3]
                                          [--leave-out] [--limit N] [--out FILE]
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np
from tqdm import tqdm

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from cgdb_mj.database import Database  # noqa: E402
from cgdb_mj.demo import DEFAULT_DATABASE  # noqa: E402
from cgdb_mj.neighbours import matching_omega, sensed_cap, sensed_omega  # noqa: E402
from cgdb_mj.provenance import write_result  # noqa: E402
from cgdb_mj.sensor import nearby_directions, simulated_scan  # noqa: E402


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--db", default=str(DEFAULT_DATABASE))
    ap.add_argument("--seeds", type=int, default=2, help="scans per model")
    ap.add_argument("--views", type=int, default=3, help="depth images per scan")
    ap.add_argument("--spread", type=float, default=0.4, help="direction spread (radians, about)")
    ap.add_argument("--leave-out", action="store_true", help="match against the store without the scanned model")
    ap.add_argument("--limit", type=int, default=0, help="scan only about this many models, evenly spaced")
    ap.add_argument("--out", type=Path, default=None,
                    help="write the report (JSON) to this file; nothing is written without it (the committed "
                         "benchmarks/results/neighbours.json is replaced only when named)")
    args = ap.parse_args()

    db = Database(args.db)
    codebook = db.codebook()
    omegas = db.cap_omegas
    indexes = {o: db.cap_index(o) for o in omegas}  # what nearest_models matches through
    rules = [f"{o / np.pi:.3g}pi" for o in omegas] + ["nearest_models (smallest stored >= sensed)", "nearest stored"]
    first = dict.fromkeys(rules, 0)
    top3 = dict.fromkeys(rules, 0)
    sensed, t_scan, t_cap, t_match = [], [], [], []
    scanned = db.names[:: max(1, len(db) // args.limit)] if args.limit else db.names
    jobs = [(name, seed) for seed in range(args.seeds) for name in scanned]
    kind = [labels[0] if labels else name for name, labels in zip(db.names, db.labels)]
    for name, seed in tqdm(jobs, desc="scans", unit="scan"):
        i = db.index(name)
        t = time.perf_counter()
        sensor = simulated_scan(db.object_model(name, 1.0), nearby_directions(args.views, args.spread, 1000 * seed + i),
                                seed=1000 * seed + i, params=db.config.views)
        t_scan.append(time.perf_counter() - t)
        t = time.perf_counter()
        cap = sensed_cap(sensor, codebook, db.config.sift)
        t_cap.append(time.perf_counter() - t)
        omega = sensed_omega(sensor)
        sensed.append(omega)
        above = matching_omega(omegas, omega)
        nearest = min(omegas, key=lambda o: abs(o - omega))
        for o, rule in zip(omegas, rules):
            t = time.perf_counter()
            found = indexes[o].match(cap, 3 + args.leave_out).models
            t_match.append(time.perf_counter() - t)
            if args.leave_out:
                found = [kind[j] for j in found if j != i][:3]
                hit = (kind[i] == found[0], kind[i] in found)
            else:
                hit = (i == found[0], i in found)
            for r in [rule] + ([rules[-2]] if o == above else []) + ([rules[-1]] if o == nearest else []):
                first[r] += hit[0]
                top3[r] += hit[1]
    n = len(jobs)
    report = {
        "db": args.db, "models": len(db), "leave_out": args.leave_out, "scans": n, "views_per_scan": args.views, "spread": args.spread,
        "sensed_omega_sr_p10_p50_p90": [float(x) for x in np.percentile(sensed, [10, 50, 90])],
        "found_first": {r: first[r] / n for r in rules}, "in_top3": {r: top3[r] / n for r in rules},
        "seconds_per_scan": {"simulated_scan": float(np.median(t_scan)), "sensed_cap": float(np.median(t_cap)),
                             "match_one_omega": float(np.median(t_match))},
    }
    print(f"{n} scans of {len(db)} models{' (scanned model left out, hit = its class)' if args.leave_out else ''}, {args.views} views each; sensed Ω p10/p50/p90 "
          + " / ".join(f"{x:.2f}" for x in report["sensed_omega_sr_p10_p50_p90"]) + " sr")
    for r in rules:
        print(f"  {r:45s} first {first[r] / n:.3f}   top 3 {top3[r] / n:.3f}")
    print("median seconds per scan: " + ", ".join(f"{k} {v:.4f}" for k, v in report["seconds_per_scan"].items()))
    if args.out is not None:
        write_result(args.out, report)


if __name__ == "__main__":
    main()
