"""Where a database build stands and what its steps cost, from the store and its build log alone
(the build may be running, stopped or finished). Run:

    python benchmarks/build_progress.py STORE [--out FILE.json]

prints, per step (each hand's grasps and dynamics too), whether the store records it complete,
how many models (or model-scales) the log has finished and with which status, and their worker
seconds: total, median, slowest.
"""

from __future__ import annotations

import argparse
import json
from collections import Counter, defaultdict
from pathlib import Path

import numpy as np
import zarr

from cgdb_mj.build import OPTIONAL_STEPS, STEPS, work_dir
from cgdb_mj.provenance import write_result


def progress(store: Path) -> dict:
    root = zarr.open_group(str(store), mode="r")
    steps = dict(root.attrs.get("steps", {}))
    n_models = int(root["models/name"].shape[0]) if "models" in root else None
    n_scales = len(root.attrs["config"]["scales"])
    log = work_dir(store) / "log.jsonl"
    by_step: dict[str, list[dict]] = defaultdict(list)
    if log.exists():
        for line in log.read_text().splitlines():
            try:
                r = json.loads(line)
            except json.JSONDecodeError:
                continue  # blank, or cut short by a kill (the build skips it too)
            by_step[r["step"]].append(r)
    out = {"store": str(store), "models": n_models, "steps": {}}
    # Another hand's grasps and dynamics are steps of their own ("grasps:panda").
    hand_steps = sorted({k for k in list(steps) + list(by_step) if ":" in k})
    for step in list(STEPS + OPTIONAL_STEPS) + hand_steps:
        recs = by_step.get(step, [])
        seconds = np.array([sum(r.get("seconds", {}).values()) for r in recs])
        if step == "codebook":  # one computation for the store, not a task per model
            out["steps"][step] = {"complete": bool(steps.get(step, {}).get("complete")), "summary": steps.get(step)}
            continue
        total = n_scales * n_models if step.split(":")[0] in ("grasps", "dynamics") and n_models else n_models
        out["steps"][step] = {
            "complete": bool(steps.get(step, {}).get("complete")), "summary": steps.get(step),
            "logged": len(recs), "of": total, "status": dict(Counter(r.get("status") for r in recs)),
            "worker_seconds": round(float(seconds.sum()), 1),
            "median_seconds": round(float(np.median(seconds)), 2) if len(seconds) else None,
            "slowest": sorted(((round(float(s), 1), r["key"]) for s, r in zip(seconds, recs)), reverse=True)[:3],
        }
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("store", type=Path)
    ap.add_argument("--out", type=Path, default=None)
    args = ap.parse_args()
    result = progress(args.store)
    for step, s in result["steps"].items():
        if step == "codebook":
            print(f"codebook  {'complete' if s['complete'] else 'not yet '} {s['summary'] or ''}")
        elif s["logged"] or s["complete"]:
            print(f"{step:15s} {'complete' if s['complete'] else 'running '} {s['logged']}/{s['of']} logged "
                  f"{s['status']}, {s['worker_seconds'] / 3600:.2f} h of worker time, median {s['median_seconds']} s, "
                  f"slowest {s['slowest']}")
    if args.out:
        write_result(args.out, result)


if __name__ == "__main__":
    main()
