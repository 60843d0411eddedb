"""The markdown tables of docs/evaluate.md from an evaluate sweep's `evaluate.json`: the summary
line, then per analysis the cross-test order (mean ± std over view sets), the baselines and the
oracle, and where the worker time went. Run:

    python benchmarks/evaluate_tables.py DIR [DIR ...]
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

NAMES = {"static": "static (ε > 0)", "dynamic_squeeze": "dynamic, squeeze", "dynamic_paper": "dynamic, paper's protocol",
         "disturbance_squeeze": "squeeze + all 6 disturbances", "disturbance_paper": "paper's + all 6 disturbances"}


def tables(path: Path) -> str:
    rep = json.loads((path / "evaluate.json").read_text())
    t = rep["seconds_per_query"]
    lines = [f"`{path / 'evaluate.json'}`: {rep['models']} models, {rep['queries']} queries, {rep['queries_failed']} failed; "
             f"{t['median']:.1f} s per query (median), {t['total'] / 3600:.2f} h of worker time; "
             f"mj_collision {t['reference_mj_collision_us']:.1f} µs", ""]
    top = rep["configuration"]["config"]["top"]
    lines += ["| analysis | order | " + " | ".join(f"top {n}" for n in range(1, top + 1)) + " |",
              "|---|---|" + "---|" * top]
    for analysis in ("static", "dynamic_squeeze", "dynamic_paper", "disturbance_squeeze", "disturbance_paper"):
        table = rep["success"].get(analysis)
        if table is None:
            continue
        c = table["cross_test"]
        lines.append(f"| {NAMES[analysis]} | cross test | "
                     + " | ".join(f"**{m:.2f} ± {s:.2f}**" for m, s in zip(c["mean"], c["std"])) + " |")
        for order in ("own_epsilon", "random"):
            lines.append(f"|  | {order.replace('_', ' ')} | " + " | ".join(f"{m:.2f}" for m in table[order]["mean"]) + " |")
        lines.append(f"| | oracle | {table['oracle']['mean'][0]:.2f} |" + " |" * (top - 1))
    stages = t.get("stages_total")
    if stages:
        total = t["total"]
        lines += ["", "Worker time by stage (summed over the queries): " + ", ".join(
            f"{k} {v / total:.0%}" for k, v in sorted(stages.items(), key=lambda kv: -kv[1]) if v / total >= 0.005)
                  + f" ({total:.0f} s in all)."]
    return "\n".join(lines)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("dirs", nargs="+", type=Path, help="evaluate output folders")
    for d in ap.parse_args().dirs:
        print(tables(d), end="\n\n")


if __name__ == "__main__":
    main()
