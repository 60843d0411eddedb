"""Two evaluate sweeps of the same models, compared query by query (e.g. one store with two
codebooks): per analysis the success within the first n cross-tested candidates of each, their
difference with a 95% interval from a seeded bootstrap over models (the 6 queries of a model stay
together), and how often the nearest neighbour shares the query's most specific class label.
``--order-a`` / ``--order-b`` compare another order of a sweep (own_epsilon, random, scan_hull),
e.g. a sweep's planner against its own scan-hull baseline (DIR_A and DIR_B the same folder). Run:

    python benchmarks/compare_sweeps.py DIR_A DIR_B [--n 1 2 4] [--order-a ORDER] [--order-b ORDER] [--out FILE]
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from cgdb_mj.database import Database
from cgdb_mj.evaluate import ANALYSES, MARKER, _outcomes, load_sweep
from cgdb_mj.provenance import write_result

BOOTSTRAP = 2000


def _successes(records: list[dict], analysis: str, n: int, order: str = "cross_test") -> dict[tuple[str, int], bool]:
    """Per (model, view set): a success among the first ``n`` candidates of ``order``. A failed
    query counts as a miss here (the report leaves it out), so that both sweeps count the same
    queries."""
    return {(r["model"], r["view_set"]): r["status"] == "ok" and any(_outcomes(r, analysis, n)[order])
            for r in records}


def _same_class(records: list[dict], labels: dict[str, str]) -> float:
    """Share of planned queries whose nearest neighbour has the query's most specific label
    (queries whose model or neighbour has no label left out)."""
    hits = [labels[r["neighbours"][0]] == labels[r["model"]] for r in records
            if r["status"] == "ok" and r["neighbours"] and labels.get(r["neighbours"][0]) and labels.get(r["model"])]
    return float(np.mean(hits)) if hits else float("nan")


def compare(a: Path, b: Path, ns: list[int], seed: int = 0, order_a: str = "cross_test", order_b: str = "cross_test") -> dict:
    """The comparison of sweep folders ``a`` and ``b`` (their orders ``order_a``, ``order_b``) on the
    queries both hold, at each n of ``ns`` (dynamic analyses only up to the sweeps' ``top``:
    beyond it nothing was simulated)."""
    ra, ca = load_sweep(a)
    rb, cb = load_sweep(b)
    if min(ns) < 1:
        raise SystemExit("--n: give positive numbers of candidates")
    keys = sorted({(r["model"], r["view_set"]) for r in ra} & {(r["model"], r["view_set"]) for r in rb})
    models = sorted({m for m, _ in keys})
    if not models:
        raise SystemExit(f"{a} and {b} share no model")
    index = {m: i for i, m in enumerate(models)}
    of_model = np.array([index[m] for m, _ in keys])
    per = np.bincount(of_model, minlength=len(models)).astype(float)
    rng = np.random.default_rng(seed)
    draws = rng.integers(0, len(models), size=(BOOTSTRAP, len(models)))
    out: dict = {"a": str(a), "b": str(b), "order_a": order_a, "order_b": order_b, "models": len(models), "queries": len(keys), "n": ns, "success": {},
                 "queries_only_in_a": len(ra) - len(keys), "queries_only_in_b": len(rb) - len(keys)}
    analyses = [x for x in ANALYSES if (ca.dynamic and cb.dynamic) or x == "static"]
    for analysis in analyses:
        rows = {}
        for n in ns:
            if analysis != "static" and n > min(ca.top, cb.top):
                continue
            sa, sb = _successes(ra, analysis, n, order_a), _successes(rb, analysis, n, order_b)
            # Per model: its share of successful queries, so the bootstrap resamples whole models.
            pa = np.bincount(of_model, [sa[k] for k in keys], len(models)) / per
            pb = np.bincount(of_model, [sb[k] for k in keys], len(models)) / per
            diff = (pb - pa)[draws].mean(axis=1)
            rows[f"top {n}"] = {"a": round(float(pa.mean()), 3), "b": round(float(pb.mean()), 3),
                                "b - a": round(float((pb - pa).mean()), 3),
                                "95% interval": [round(float(x), 3) for x in np.percentile(diff, [2.5, 97.5])]}
        out["success"][analysis] = rows
    shared = set(keys)
    for name, folder, recs in (("a", a, ra), ("b", b, rb)):
        settings = json.loads((folder / MARKER).read_text())
        store = Path(settings["store"])
        if settings.get("objects"):
            out[f"nearest_same_class_{name}"] = "not measured: the queries are objects outside the store"
        elif not store.exists():
            out[f"nearest_same_class_{name}"] = f"not measured: {store} is not on this machine"
        else:
            db = Database(store)
            labels = {n: lab[0] if lab else "" for n, lab in zip(db.names, db.labels)}
            out[f"nearest_same_class_{name}"] = round(_same_class([r for r in recs if (r["model"], r["view_set"]) in shared], labels), 3)
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("a", type=Path)
    ap.add_argument("b", type=Path)
    ap.add_argument("--n", type=int, nargs="+", default=[1, 2, 4])
    ap.add_argument("--order-a", default="cross_test")
    ap.add_argument("--order-b", default="cross_test")
    ap.add_argument("--out", type=Path, default=None)
    args = ap.parse_args()
    res = compare(args.a, args.b, args.n, order_a=args.order_a, order_b=args.order_b)
    print(f"{res['models']} models, {res['queries']} queries in both (only in a: {res['queries_only_in_a']}, "
          f"only in b: {res['queries_only_in_b']}); a = {args.a}, b = {args.b}")
    for analysis, rows in res["success"].items():
        print(f"  {analysis:20s} " + "   ".join(
            f"{k}: {v['a']:.3f} → {v['b']:.3f} ({v['b - a']:+.3f}, {v['95% interval'][0]:+.3f}…{v['95% interval'][1]:+.3f})"
            for k, v in rows.items()))
    for k in ("nearest_same_class_a", "nearest_same_class_b"):
        print(f"  {k}: {res[k]}")
    if args.out:
        write_result(args.out, res)


if __name__ == "__main__":
    main()
