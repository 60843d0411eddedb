"""What each hand's stored grasps cover in a store: counts, shortfalls and dynamic held shares.

Reads a finished store (no simulation): per hand, the number of stored grasps, the share of
model-scales with at least 5 (the planner's minimum), the planner's reasons for the rest grouped
("too large for the hand", "no form closure", "only k distinct"), the same share over the
model-scales the hand can span (parts rule of `planner._size_problem`), and the share of stored
grasps held under each dynamic protocol and holding all 6 disturbance directions.

    python benchmarks/bench_hand_grasps.py [--store assets/cgdb_models/ycb.zarr] [--json FILE]
"""

from __future__ import annotations

import argparse
from collections import Counter

import numpy as np

from cgdb_mj import Database
from cgdb_mj.database import DYNAMIC_PROTOCOLS, hand_step
from cgdb_mj.provenance import write_result

DEFAULT_STORE = "assets/cgdb_models/ycb.zarr"
MIN_GRASPS = 5


def reason_kind(reason: str) -> str:
    """The planner's shortfall reason without its numbers: its first words."""
    if not reason:
        return "enough"
    for kind in ("too large for the hand", "too small for the hand", "no form closure", "only"):
        if reason.startswith(kind):
            return "only k distinct" if kind == "only" else kind
    return reason.split(":")[0]


def hand_figures(db: Database, hand: str) -> dict:
    """Coverage and dynamic figures of ``hand``'s stored grasps in ``db``."""
    counts = db.grasp_counts(hand)
    reasons = Counter()
    spanned = []
    held = {p: [] for p in DYNAMIC_PROTOCOLS}
    all_six = {p: [] for p in DYNAMIC_PROTOCOLS}
    has_dynamics = db.has(hand_step("dynamics", hand))
    for i, model in enumerate(db.names):
        for j, scale in enumerate(db.scales):
            reason = db.grasps(model, scale, hand)["reason"]
            kind = reason_kind(reason)
            reasons[kind] += 1
            if kind != "too large for the hand":
                spanned.append(counts[i, j] >= MIN_GRASPS)
            if has_dynamics and counts[i, j]:
                d = db.dynamic_results(model, scale, hand)
                for p in DYNAMIC_PROTOCOLS:
                    held[p].append(d[f"{p}_held"])
                    all_six[p].append(d[f"{p}_directions"] == 6)
    n = counts.size
    out = {"hand": hand, "grasps": int(counts.sum()), "model_scales": int(n),
           "share_with_5": float(np.mean(counts >= MIN_GRASPS)),
           "spanned_model_scales": len(spanned), "share_with_5_of_spanned": float(np.mean(spanned)),
           "reasons": dict(sorted(reasons.items()))}
    if has_dynamics:
        for p in DYNAMIC_PROTOCOLS:
            out[f"{p}_held"] = float(np.concatenate(held[p]).mean())
            out[f"{p}_all_6_directions"] = float(np.concatenate(all_six[p]).mean())
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--store", default=DEFAULT_STORE)
    ap.add_argument("--json", help="write the figures here")
    args = ap.parse_args()
    db = Database(args.store)
    rows = [hand_figures(db, hand) for hand in db.hands]
    print(f"{'hand':8s} {'grasps':>7s} {'>=5':>6s} {'>=5 spanned':>12s} {'paper held':>11s} {'squeeze held':>13s}  reasons")
    for r in rows:
        print(f"{r['hand']:8s} {r['grasps']:7d} {r['share_with_5']:6.3f} {r['share_with_5_of_spanned']:12.3f} "
              f"{r.get('paper_held', float('nan')):11.3f} {r.get('squeeze_held', float('nan')):13.3f}  {r['reasons']}")
    if args.json:
        write_result(args.json, {"store": args.store, "hands": rows})


if __name__ == "__main__":
    main()
