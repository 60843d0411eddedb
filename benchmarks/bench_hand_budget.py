"""Would a longer search give a hand its 5 grasps where the store's build fell short? The
model-scales of a store where ``--hand`` kept fewer than 5 grasps but found form closures, planned
again as the build plans them (its planner config and seed, the build's held check for a hand whose
grasps must hold) with a candidate budget of ``--candidates`` and ``--checks`` held checks. The
search is deterministic, so its first candidates are the build's: what it finds is what a rebuild
with the hand's ``max_candidates`` and ``held_checks`` set so would store there.

    python benchmarks/bench_hand_budget.py [--store assets/cgdb_models/ycb.zarr] [--hand inspire]
        [--candidates 3000] [--checks 120] [--workers 2] [--json FILE]

Prints each model-scale's grasps, closures, refusals and candidates, how many reach 5, and the
coverage a rebuild would give (model-scales the hand spans with 5 grasps), beside a same-run
mj_collision reference.
"""

from __future__ import annotations

import argparse
from concurrent.futures import ProcessPoolExecutor
from dataclasses import replace
from multiprocessing import get_context

from cgdb_mj import Database, hands
from cgdb_mj.build import plan_model
from cgdb_mj.grasping import collision_seconds
from cgdb_mj.integrity import hand_group
from cgdb_mj.provenance import write_result


def replan(store: str, hand_name: str, name: str, scale: float, candidates: int, checks: int) -> dict:
    """One model-scale planned again as the build plans it (`build.plan_model`), with the longer
    search (runs in a worker)."""
    config = Database(store).config
    config = replace(config, planner=replace(config.planner, max_candidates=candidates))
    r = plan_model(store, name, scale, config, hand_name, max_checks=checks)
    return {"model": name, "scale": scale, "grasps": len(r["epsilon"]), "candidates": r["candidates"],
            "closures": r["closures"], "refused": r["refused"], "reason": r["reason"],
            "seconds": round(r["seconds"]["plan"], 1)}


def short_model_scales(db: Database, hand: str) -> tuple[list[tuple[str, float]], int, int]:
    """The model-scales with closures but fewer than 5 stored grasps of ``hand``; the number the
    hand spans (its planner searched them) and of those with 5."""
    g = db.root[hand_group("grasps", hand)]
    n = db.grasp_counts(hand).ravel()
    closures, candidates = g["closures"][:].ravel(), g["candidates"][:].ravel()
    scales = db.scales
    spanned = candidates > 0
    short = [(db.names[i // len(scales)], float(scales[i % len(scales)])) for i in range(len(n))
             if n[i] < 5 and closures[i] > 0]
    return short, int(spanned.sum()), int((spanned & (n >= 5)).sum())


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--store", default="assets/cgdb_models/ycb.zarr")
    ap.add_argument("--hand", default="inspire")
    ap.add_argument("--candidates", type=int, default=3000)
    ap.add_argument("--checks", type=int, default=120)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--json", default=None)
    args = ap.parse_args()
    db = Database(args.store)
    short, spanned, with5 = short_model_scales(db, args.hand)
    print(f"{len(short)} model-scales with closures but fewer than 5 grasps; {with5} of {spanned} spanned have 5", flush=True)
    rows = []
    with ProcessPoolExecutor(args.workers, mp_context=get_context("spawn")) as pool:
        futures = [pool.submit(replan, args.store, args.hand, name, scale, args.candidates, args.checks)
                   for name, scale in short]
        for fut in futures:
            rows.append(fut.result())
            r = rows[-1]
            print(f"{r['model']}@{r['scale']}: {r['grasps']} grasps, {r['closures']} closures ({r['refused']} refused) "
                  f"in {r['candidates']} candidates, {r['seconds']} s", flush=True)
    reached = sum(r["grasps"] >= 5 for r in rows)
    ref = collision_seconds(hands.load(args.hand)) * 1e6
    print(f"{reached} of {len(rows)} reach 5 with {args.candidates} candidates and {args.checks} checks: coverage "
          f"{with5} → {with5 + reached} of {spanned} ({(with5 + reached) / spanned:.3f}); mj_collision {ref:.1f} µs")
    if args.json:
        write_result(args.json, {"store": args.store, "hand": args.hand, "candidates": args.candidates,
                                 "checks": args.checks, "spanned": spanned, "with_5_stored": with5, "rows": rows,
                                 "reached_5": reached, "coverage_after": (with5 + reached) / spanned,
                                 "reference_mj_collision_us": ref})


if __name__ == "__main__":
    main()
