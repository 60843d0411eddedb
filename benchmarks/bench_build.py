"""Build figures on the PSB train split: seconds per model by stage, convex parts per model,
rejections with reasons, and the wall time of the whole split at four scales.

    python benchmarks/bench_build.py [--psb ../shared/psb] [--sample 100] [--workers 2] [--out DIR] [--limit N] [--json FILE]

It builds the whole split into DIR/psb_train.zarr with a fresh coacd cache (so coacd really
runs), then reads the build log: stage times and parts over a seeded 100-model sample,
rejections over the whole split.
"""

from __future__ import annotations

import argparse
import json
import os
import tempfile
import time
from collections import Counter
from pathlib import Path

import numpy as np


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--psb", default=str(Path(__file__).resolve().parents[2] / "shared" / "psb"))
    ap.add_argument("--sample", type=int, default=100)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--out", default=None, help="where to build (default: a temporary directory)")
    ap.add_argument("--limit", type=int, default=None, help="only the first N models (a quick look)")
    ap.add_argument("--json", default=None, help="write the figures here")
    args = ap.parse_args()
    out_dir = Path(args.out or tempfile.mkdtemp(prefix="bench_build_"))
    os.environ["CGDB_MJ_CACHE"] = str(out_dir / "cache")  # before the workers start: a cold cache

    from cgdb_mj.build import build, work_dir
    from cgdb_mj.collections import Collection, psb

    coll = psb(args.psb, "train")
    if args.limit:
        coll = Collection(coll.name, coll.models[: args.limit], coll.missing)
    store = out_dir / "psb_train.zarr"
    t = time.perf_counter()
    build(coll, store, steps=["objects"], workers=args.workers)
    wall = time.perf_counter() - t

    rows = [json.loads(line) for line in open(work_dir(store) / "log.jsonl")]
    ok = [r for r in rows if r["status"] == "ok"]
    rng = np.random.default_rng(0)
    sample = [ok[i] for i in sorted(rng.choice(len(ok), min(args.sample, len(ok)), replace=False))]
    print(f"whole split: {len(rows)} models in {wall / 60:.1f} min wall on {args.workers} workers "
          f"({wall / len(rows):.2f} s per model), four scales each")
    print(f"stage seconds per model over a {len(sample)}-model sample (mean / median / max):")
    for stage in ("load", "repair", "coacd", "mass", "write"):
        x = np.array([r["seconds"].get(stage, 0.0) for r in sample])
        print(f"  {stage:7s} {x.mean():7.3f} {np.median(x):7.3f} {x.max():7.2f}")
    total = np.array([sum(r["seconds"].values()) for r in sample])
    print(f"  {'total':7s} {total.mean():7.3f} {np.median(total):7.3f} {total.max():7.2f}")
    parts = np.array([r["parts"] for r in sample])
    print(f"convex parts per model: mean {parts.mean():.1f}, median {np.median(parts):.0f}, max {parts.max()}")

    from cgdb_mj.database import Database

    db = Database(store)
    reasons = Counter()
    for why in db.rejected.values():
        reasons[why.split(":", 1)[-1].strip()[:70] if why.startswith("build error") else why.split(": ", 1)[-1][:70]] += 1
    print(f"rejected: {len(db.rejected)} of {len(rows)} ({len(db.rejected) / len(rows):.1%}); "
          f"{len(coll.missing)} more listed in the .cla but missing on disk")
    for why, n in reasons.most_common():
        print(f"  {n:4d}  {why}")
    if args.json:
        stages = {stage: float(np.median([r["seconds"].get(stage, 0.0) for r in sample]))
                  for stage in ("load", "repair", "coacd", "mass", "write")}
        from cgdb_mj.provenance import write_result
        write_result(args.json, {
            "models": len(rows), "workers": args.workers, "limit": args.limit, "wall_seconds": wall,
            "sample": len(sample), "median_seconds_per_model": float(np.median(total)), "median_stage_seconds": stages,
            "mean_parts": float(parts.mean()), "rejected": len(db.rejected), "reasons": dict(reasons),
            "missing": len(coll.missing)})
    print(f"store: {store} ({sum(f.stat().st_size for f in store.rglob('*') if f.is_file()) / 1e6:.1f} MB)")


if __name__ == "__main__":
    main()
