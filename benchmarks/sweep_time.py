"""Where a sweep's worker time went, for its first N models (in the order written) and the rest:
seconds per model, each stage's share and seconds, the dynamic simulations run against those of
judging every candidate, the static closings made against those `evaluate.judge_static` needs
(each order up to its first closure), the sweep's wall time (its runs.jsonl), the planner's median
per query, and the same-run mj_collision reference. Reads sweep folders (`evaluate.load_sweep`);
given several (a before and an after), each is summarised beside the others, the first N being
the models the first folder wrote first, in every folder. For records that
closed every candidate (a sweep with ``--judge-all``, or one from before the static judging
stopped early), ``seconds_per_model_first_closure`` is the same time with the static judging
scaled to the closings it would have made: a projection from the recorded outcomes, each closing
costing that query's mean.

    python benchmarks/sweep_time.py benchmarks/results/evaluate/psb_train_k8000 --first 215
    python benchmarks/sweep_time.py BEFORE_DIR AFTER_DIR --out FILE
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from cgdb_mj.evaluate import PROTOCOLS, judge_static, load_sweep
from cgdb_mj.provenance import write_result

STAGES = ("judge_dynamic", "cross_test", "verify", "align", "judge_static", "scale")


class _Closed:
    """A recorded static outcome in the shape `judge_static` reads (``form_closure``)."""

    def __init__(self, closed: bool):
        self.form_closure = closed


def first_closure_closings(rec: dict, top: int) -> int:
    """The static closings `judge_static` makes on a record that holds every candidate's outcome."""
    orders = {k: np.asarray(v) for k, v in rec["orders"].items()}
    return len(judge_static(orders, top, len(rec["static"]), lambda j: _Closed(bool(rec["static"][j]))))


def summary(records: list[dict], top: int) -> dict:
    """Worker seconds per model, stage shares, the judging's simulations and closings, reference."""
    ok = [r for r in records if r["status"] == "ok"]
    models = max(len({r["model"] for r in records}), 1)
    total = sum(r["seconds"]["query"] for r in ok)
    sims = sum(x is not None for r in ok for p in PROTOCOLS for x in r[f"dynamic_{p}"])
    pairs = len(PROTOCOLS) * sum(len(r["evaluated"]) for r in ok)
    closed = sum(x is not None for r in ok for x in r["static"])
    stage = {k: sum(r["seconds"].get(k, 0.0) for r in ok) for k in STAGES}
    out = {"models": models, "seconds_per_model": round(total / models, 2),
           "stage_share": {k: round(v / total, 3) if total else None for k, v in stage.items()},
           "stage_seconds_per_model": {k: round(v / models, 2) for k, v in stage.items()},
           "plan_median_seconds": round(float(np.median([r["seconds"]["total"] for r in ok])), 3) if ok else None,
           "dynamic_simulated": [sims, pairs], "static_closed": [closed, sum(len(r["static"]) for r in ok)],
           "mj_collision_us": float(np.median([r["mj_collision_us"] for r in ok])) if ok else None}
    full = [r for r in ok if r["static"] and None not in r["static"]]
    if full and len(full) == len([r for r in ok if r["static"]]):
        needed = [first_closure_closings(r, top) for r in full]
        saved = sum(r["seconds"]["judge_static"] * (1 - n / len(r["static"])) for r, n in zip(full, needed))
        out["first_closure_closings"] = sum(needed)
        out["seconds_per_model_first_closure"] = round((total - saved) / models, 2)
    return out


def written_first(records: list[dict], first: int) -> set[str]:
    """The first ``first`` models a sweep wrote records for."""
    return set(list(dict.fromkeys(r["model"] for r in records))[:first])


def sweep(folder: Path, records: list[dict], config, head: set[str]) -> dict:
    """`summary` of a sweep folder's records of the models in ``head`` and of the rest, and its wall time."""
    parts = {"first": [r for r in records if r["model"] in head], "rest": [r for r in records if r["model"] not in head]}
    out = {k: summary(v, config.top) for k, v in parts.items() if v}
    runs = folder / "runs.jsonl"
    if runs.is_file():
        out["wall_seconds"] = round(sum(json.loads(line)["wall_seconds"] for line in runs.read_text().splitlines() if line), 1)
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("dirs", type=Path, nargs="+", help="sweep folders, e.g. a before and an after")
    ap.add_argument("--first", type=int, default=0, help="models of the first part, in the order written")
    ap.add_argument("--out", type=Path, help="write the summaries here (JSON), by folder")
    args = ap.parse_args()
    loaded = {d: load_sweep(d) for d in dict.fromkeys(args.dirs)}
    # One set of models for every folder: each sweep writes its models in its own order.
    head = written_first(loaded[args.dirs[0]][0], args.first)
    result = {str(d): sweep(d, *loaded[d], head) for d in loaded}
    print(json.dumps(result if len(args.dirs) > 1 else result[str(args.dirs[0])], indent=1))
    if args.out:
        write_result(args.out, result)


if __name__ == "__main__":
    main()
