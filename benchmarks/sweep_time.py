"""Where a sweep's worker time went, for its first N models (in the order written) and the rest:
seconds per model, each stage's share, the dynamic simulations run against those of judging every
candidate, and the same-run mj_collision reference. Reads a sweep folder (`evaluate.load_sweep`).

    python benchmarks/sweep_time.py benchmarks/results/evaluate/psb_train_k8000 --first 215
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from cgdb_mj.evaluate import PROTOCOLS, load_sweep

STAGES = ("judge_dynamic", "cross_test", "align", "judge_static", "scale")


def summary(records: list[dict]) -> dict:
    """Worker seconds per model, stage shares, simulated share of the dynamic judging, reference."""
    ok = [r for r in records if r["status"] == "ok"]
    models = {r["model"] for r in records}
    total = sum(r["seconds"]["query"] for r in ok)
    sims = sum(x is not None for r in ok for p in PROTOCOLS for x in r[f"dynamic_{p}"])
    pairs = len(PROTOCOLS) * sum(len(r["evaluated"]) for r in ok)
    return {"models": len(models), "seconds_per_model": round(total / max(len(models), 1), 2),
            "stage_share": {k: round(sum(r["seconds"].get(k, 0.0) for r in ok) / total, 3) for k in STAGES},
            "dynamic_simulated": [sims, pairs],
            "mj_collision_us": float(np.median([r["mj_collision_us"] for r in ok]))}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("dir", type=Path)
    ap.add_argument("--first", type=int, default=0, help="models of the first part, in the order written")
    args = ap.parse_args()
    records, _ = load_sweep(args.dir)
    order = list(dict.fromkeys(r["model"] for r in records))
    first = set(order[: args.first])
    parts = {"first": [r for r in records if r["model"] in first], "rest": [r for r in records if r["model"] not in first]}
    print(json.dumps({k: summary(v) for k, v in parts.items() if v}, indent=1))


if __name__ == "__main__":
    main()
