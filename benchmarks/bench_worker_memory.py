"""An evaluate worker's resident memory, model after model, in one process: what the planner's
model cache holds (`plan._ModelCache`, bounded by entries) against what the heap keeps of what
was freed (handed back by `parallel.release_freed_memory`, glibc's malloc_trim). Run:

    python benchmarks/bench_worker_memory.py --db psb_train.zarr --models 14 [--clear] --json FILE

Each step evaluates one model's 6 queries as a sweep's worker does (`evaluate.evaluate_model`,
``--sensor robot --hull-baseline 300``), then prints the cache's entries per kind and the
resident MB before and after the trim. ``--clear`` empties the planner's cache and the store's
decompressed chunks (`Database.drop_chunks`) after each model, so what is left growing is
neither's.
"""

from __future__ import annotations

import argparse
import gc
import json
import time
from pathlib import Path

from cgdb_mj.database import Database
from cgdb_mj.evaluate import EvaluateConfig, _database, evaluate_model
from cgdb_mj.parallel import release_freed_memory
from cgdb_mj.plan import _CACHES
from cgdb_mj.provenance import write_result


def resident_mb() -> float:
    """This process's resident set, MB (Linux: /proc/self/statm)."""
    return int(Path("/proc/self/statm").read_text().split()[1]) * 4096 / 2**20


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--db", required=True)
    ap.add_argument("--models", type=int, default=14)
    ap.add_argument("--every", type=int, default=17, help="every Nth model of the store, from the 2nd")
    ap.add_argument("--clear", action="store_true", help="empty the planner's cache and the store's chunks after each model")
    ap.add_argument("--json", type=Path)
    args = ap.parse_args()
    names = Database(args.db).names[1::args.every][:args.models]
    config = EvaluateConfig(sensor="robot", hull_baseline=300)
    rows, t0 = [], time.perf_counter()
    for name in names:
        evaluate_model(args.db, name, config)
        entries = {kind: len(items) for cache in _CACHES.values() for kind, items in cache._items.items()}
        if args.clear:
            for cache in _CACHES.values():
                for items in cache._items.values():
                    items.clear()
            _database(args.db).drop_chunks()  # the worker's store, as evaluate_model opened it
        gc.collect()
        before = resident_mb()
        release_freed_memory()
        rows.append({"model": name, "cache_entries": entries, "resident_mb": round(before),
                     "resident_mb_after_trim": round(resident_mb()), "seconds": round(time.perf_counter() - t0)})
        print(json.dumps(rows[-1]), flush=True)
    if args.json:
        write_result(args.json, {"rows": rows})


if __name__ == "__main__":
    main()
