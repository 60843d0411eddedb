"""What the planner's dynamic check said about a candidate against what the candidate did on the
queried object, from an evaluate sweep's records alone (`ranking.verify_order`). Run:

    python benchmarks/check_study.py DIR [DIR ...] [--analysis dynamic_squeeze] [--out FILE.json]

prints, per sweep directory, for the candidates the sweep judged under ``--analysis``, the share
that succeeded on the object by what the check found: dropped the scan's hull, held the hull but
not every other neighbour, held on every model it was tried on, not checked; the first candidate
of the random order as the base rate; and the queries where the hull dropped every candidate it
tried, with their success within the first 1 / 2 / 4 cross-tested candidates.
"""

from __future__ import annotations

import argparse
import json
from collections import Counter
from pathlib import Path

from cgdb_mj.evaluate import _outcomes, load_sweep
from cgdb_mj.plan import SCAN
from cgdb_mj.provenance import write_result


def _verdict(gated: bool, row: list) -> str:
    if gated and not row[0]:
        return "dropped the hull"
    if all(x for x in row if x is not None):
        return "held everywhere"
    return "held the hull, not a neighbour" if gated else "dropped on a neighbour"


def study(path: Path, analysis: str) -> dict:
    records, _ = load_sweep(path)
    ok = [r for r in records if r["status"] == "ok" and r["candidates"]]
    held, judged = Counter(), Counter()
    hull_dropped_all = []
    for r in ok:
        v = r["verify"]
        gated = bool(v["models"]) and v["models"][0][0] == SCAN
        verdicts = {j: _verdict(gated, row) for j, row in zip(v["candidates"], v["held"])}
        outcome = dict(zip(r["evaluated"], r[analysis]))
        for j, x in outcome.items():
            if x is not None:
                kind = verdicts.get(j, "not checked")
                judged[kind] += 1
                held[kind] += bool(x)
        first = outcome.get(r["orders"]["random"][0])
        if first is not None:
            judged["random order's first"] += 1
            held["random order's first"] += bool(first)
        if v["held"] and all(k == "dropped the hull" for k in verdicts.values()):
            hull_dropped_all.append(r)
    within = {n: sum(any(_outcomes(r, analysis, n)["cross_test"]) for r in hull_dropped_all) for n in (1, 2, 4)}
    return {"queries": len(ok), "analysis": analysis,
            "held_share": {k: {"judged": judged[k], "held": held[k], "share": round(held[k] / judged[k], 3)} for k in judged},
            "hull_dropped_every_candidate_tried": {"queries": len(hull_dropped_all), "success_within": within}}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("dirs", nargs="+", type=Path)
    ap.add_argument("--analysis", default="dynamic_squeeze")
    ap.add_argument("--out", type=Path, default=None)
    args = ap.parse_args()
    out = {str(d): study(d, args.analysis) for d in args.dirs}
    print(json.dumps(out, indent=1))
    if args.out:
        write_result(args.out, out)


if __name__ == "__main__":
    main()
