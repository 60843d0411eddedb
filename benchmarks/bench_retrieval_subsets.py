"""How much an incomplete PSB split costs the retrieval statistics: a finished retrieval run's
statistics on seeded random subsets of its models.

The PSB train split here lacks 263 of its 907 models, so classes have fewer relevant models than
the paper's complete test split. Dropping a further share of the models at random and scoring
what is left (leave-one-out, the same distance matrices, ``retrieval.psb_statistics``) shows how
fast NN and P@1st fall with missing models. Run on the directory of a finished
``python -m cgdb_mj.retrieval`` run (its ``retrieval.json`` and ``distances/``):

    python benchmarks/bench_retrieval_subsets.py DIR [--keep 0.71 0.5] [--seeds 10] [--out FILE]
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from cgdb_mj.provenance import write_result
from cgdb_mj.retrieval import psb_statistics


def subset_statistics(distances: np.ndarray, labels: np.ndarray, keep: float, seeds: int) -> dict:
    """Mean (over ``seeds`` seeded draws) NN and P@1st, over queries and by class, of a random
    ``keep`` share of the models."""
    n = len(labels)
    rows = []
    for seed in range(seeds):
        kept = np.sort(np.random.default_rng(seed).choice(n, max(2, round(keep * n)), replace=False))
        s = psb_statistics(distances[np.ix_(kept, kept)], labels[kept])
        rows.append((s.nearest_neighbor, s.precision_at_first_recall, s.precision_at_first_recall_by_class))
    nn, p1, p1c = np.mean(rows, axis=0)
    return {"keep": keep, "nearest_neighbor": nn, "precision_at_first_recall": p1,
            "precision_at_first_recall_by_class": p1c}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0],
                                 formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    ap.add_argument("run", type=Path, help="a finished retrieval run's directory")
    ap.add_argument("--keep", type=float, nargs="+", default=[0.71, 0.5], help="shares of the models kept")
    ap.add_argument("--seeds", type=int, default=10, help="random subsets drawn per share")
    ap.add_argument("--out", type=Path, default=None, help="write the figures as JSON here")
    args = ap.parse_args(argv)
    if not (args.run / "retrieval.json").is_file():
        ap.error(f"{args.run} holds no retrieval.json: give the directory of a finished python -m cgdb_mj.retrieval run")
    report = json.loads((args.run / "retrieval.json").read_text())
    missing = [d["descriptor"] for d in report["descriptors"]
               if not (args.run / "distances" / f"{d['descriptor']}.npy").is_file()]
    if missing:
        # The committed result folders keep only retrieval.json and retrieval.png (the matrices are
        # 1.6 MB a descriptor): the run itself has to be repeated to score subsets of it.
        ap.error(f"{args.run / 'distances'} lacks the distance matrices of {', '.join(missing)}; rerun the "
                 f"retrieval command that wrote {args.run} (python -m cgdb_mj.retrieval ... --out {args.run}) to get them")
    labels = np.asarray(report["labels"])
    result = []
    print(f"{report['models']} models; NN / P@1st / P@1st by class, all models then each kept share "
          f"(mean of {args.seeds} seeds)")
    for d in report["descriptors"]:
        distances = np.load(args.run / "distances" / f"{d['descriptor']}.npy")
        rows = [subset_statistics(distances, labels, keep, args.seeds) for keep in args.keep]
        result.append({"descriptor": d["descriptor"], "all": {k: d[k] for k in (
            "nearest_neighbor", "precision_at_first_recall", "precision_at_first_recall_by_class")}, "subsets": rows})
        cells = [f"{r['nearest_neighbor']:.3f} / {r['precision_at_first_recall']:.3f} / "
                 f"{r['precision_at_first_recall_by_class']:.3f}" for r in rows]
        print(f"{d['descriptor']:24s} {d['nearest_neighbor']:.3f} / {d['precision_at_first_recall']:.3f} / "
              f"{d['precision_at_first_recall_by_class']:.3f}   " + "   ".join(
                  f"keep {k:g}: {c}" for k, c in zip(args.keep, cells)))
    if args.out is not None:
        write_result(args.out, {"run": str(args.run), "seeds": args.seeds, "descriptors": result})
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
