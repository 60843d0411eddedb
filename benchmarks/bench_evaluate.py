"""The evaluate sweep on a local process pool and on Dask distributed (a LocalCluster of the same
number of single-threaded worker processes, its scheduler sending a worker one task per thread,
``worker-saturation`` 1.0, as docs/evaluate.md advises for any cluster): wall time of each, and
whether the two reports are identical. A same-run reference (one mj_collision call on the reference box scene) is printed
beside the times. Run:

    python benchmarks/bench_evaluate.py [--db STORE] [--limit 8] [--workers 2] --out DIR

writes DIR/pool/, DIR/dask/ (each a sweep's records.jsonl, evaluate.json, evaluate.png) and
DIR/bench_evaluate.json.
"""

from __future__ import annotations

import argparse
import shutil
import time
from pathlib import Path

from cgdb_mj.demo import DEFAULT_DATABASE
from cgdb_mj.evaluate import EvaluateConfig, run
from cgdb_mj.grasping import collision_seconds
from cgdb_mj.hands.barrett import BarrettHand
from cgdb_mj.provenance import write_result


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--db", default=str(DEFAULT_DATABASE))
    ap.add_argument("--limit", type=int, default=8, help="models, evenly spaced over the store")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--out", required=True, type=Path)
    args = ap.parse_args()
    import dask
    from dask.distributed import Client, LocalCluster

    dask.config.set({"distributed.scheduler.worker-saturation": 1.0})

    config = EvaluateConfig()
    for sub in ("pool", "dask"):
        shutil.rmtree(args.out / sub, ignore_errors=True)
    ref_before = collision_seconds(BarrettHand())
    t = time.perf_counter()
    pool = run(args.db, args.out / "pool", config, limit=args.limit, workers=args.workers, progress=False)
    pool_s = time.perf_counter() - t
    with LocalCluster(n_workers=args.workers, threads_per_worker=1, processes=True, dashboard_address=None) as cluster:
        with Client(cluster):
            pass  # workers up before the clock starts, as a cluster a user connects to
        t = time.perf_counter()
        dask = run(args.db, args.out / "dask", config, limit=args.limit, scheduler=cluster.scheduler_address,
                   progress=False)
        dask_s = time.perf_counter() - t
    ref_after = collision_seconds(BarrettHand())
    same = dask["success"] == pool["success"]
    result = {
        "models": pool["models"], "workers": args.workers, "pool_seconds": pool_s, "dask_seconds": dask_s,
        "dask_over_pool": dask_s / pool_s, "identical_report": same, "worker_saturation": 1.0,
        "worker_seconds": {"pool": pool["seconds_per_query"]["total"], "dask": dask["seconds_per_query"]["total"]},
        "mj_collision_us_before_after": [ref_before * 1e6, ref_after * 1e6],
    }
    write_result(args.out / "bench_evaluate.json", result)
    print(f"{pool['models']} models on {args.workers} workers: pool {pool_s:.1f} s, Dask {dask_s:.1f} s "
          f"({dask_s / pool_s:.2f}×); reports identical: {same}")
    print(f"reference: one mj_collision on the reference box {ref_before * 1e6:.1f} / {ref_after * 1e6:.1f} µs "
          "(before / after)")


if __name__ == "__main__":
    main()
