"""How much a hand's planner coverage depends on its patience: model-scales of a store where the
stored grasps' planner found no form closure, planned again with a larger ``give_up_after``.

    python benchmarks/bench_give_up.py [--store assets/cgdb_models/ycb.zarr] [--hand inspire]
        [--give-up 1000] [--cases NAME@SCALE ...] [--json FILE]

Prints, per model-scale, the grasps, closures and candidates of the new search and its seconds
(one core), beside a same-run mj_collision reference.
"""

from __future__ import annotations

import argparse
import time

from cgdb_mj import Database, hands
from cgdb_mj.grasping import collision_seconds
from cgdb_mj.planner import PlannerConfig, plan_grasps
from cgdb_mj.provenance import write_result

CASES = ("050_medium_clamp@1.0", "077_rubiks_cube@0.75", "004_sugar_box@1.25", "003_cracker_box@0.75",
         "010_potted_meat_can@0.75", "009_gelatin_box@0.75", "008_pudding_box@0.75", "038_padlock@1.5",
         "065-j_cups@1.0", "002_master_chef_can@1.0", "024_bowl@0.75", "029_plate@1.0", "019_pitcher_base@0.75",
         "013_apple@1.25")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--store", default="assets/cgdb_models/ycb.zarr")
    ap.add_argument("--hand", default="inspire")
    ap.add_argument("--give-up", type=int, default=1000)
    ap.add_argument("--cases", nargs="*", default=list(CASES), metavar="NAME@SCALE")
    ap.add_argument("--json", default=None)
    args = ap.parse_args()
    db, hand = Database(args.store), hands.load(args.hand)
    hand.give_up_after = 0  # the hand's own patience (the Inspire's 1000) would override --give-up
    rows = []
    for case in args.cases:
        name, scale = case.rsplit("@", 1)
        stored = db.grasps(name, float(scale), hand=hand.name)["reason"]
        t = time.perf_counter()
        p = plan_grasps(hand, db.object_model(name, float(scale)), PlannerConfig(give_up_after=args.give_up))
        rows.append({"case": case, "stored_reason": stored, "grasps": p.n_grasps, "closures": p.closures,
                     "candidates": p.candidates, "seconds": round(time.perf_counter() - t, 1)})
        print(f"{case}: {p.n_grasps} grasps, {p.closures} closures in {p.candidates} candidates, "
              f"{rows[-1]['seconds']} s (stored: {stored or 'enough'})", flush=True)
    ref = collision_seconds(hand) * 1e6
    with5 = sum(r["grasps"] >= 5 for r in rows)
    print(f"{with5} of {len(rows)} with >= 5 grasps at give_up_after={args.give_up}; mj_collision {ref:.1f} µs")
    if args.json:
        write_result(args.json, {"store": args.store, "hand": hand.name, "give_up_after": args.give_up, "rows": rows,
                                 "with_5": with5, "reference_mj_collision_us": ref})


if __name__ == "__main__":
    main()
