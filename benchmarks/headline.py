"""The README's headline table: the planner under a robot's conditions (``--sensor robot``, a
random sensor frame, the query's family left out) on each set, beside the paper's planner on the
same queries and the model-free scan-hull baseline, with the oracle. A shipped figure is bold
where its gain over the paper's planner has a 95% interval (bootstrap over models,
`compare_sweeps.compare`) that excludes 0; a scan-hull figure is bold where it beats the
shipped planner so. Run:

    python benchmarks/headline.py [--out benchmarks/results/evaluate/robot_headline.json]

Each set is a pair of sweep folders under benchmarks/results/evaluate (the shipped planner with
``--hull-baseline 300``, and ``--reach 0 --clearance 0 --verify 0``); a set whose folders are
missing is skipped with a note.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from compare_sweeps import compare  # noqa: E402

from cgdb_mj.provenance import write_result  # noqa: E402

RESULTS = Path(__file__).resolve().parent / "results" / "evaluate"
SETS = (("every 2nd model of the PSB train split, 322 (held out)", "robot_psb_train"),
        ("9 YCB objects left out of the store", "robot_ycb_left_out"),
        ("14 primitives", "robot_primitives"),
        ("the default database's 69 (tuning set)", "robot_default_db"))
ANALYSES = (("static", "static"), ("squeeze + disturbances", "disturbance_squeeze"),
            ("paper's protocol + disturbances", "disturbance_paper"))
NS = [1, 4]


def headline(results: Path = RESULTS) -> dict:
    """Per set: the success shares at top 1 and 4 of the shipped planner, the paper's planner and the
    scan-hull baseline, the oracle, their paired differences, and planning seconds per query."""
    out = {}
    for label, name in SETS:
        shipped, paper = results / name, results / f"{name}_paper"
        if not (shipped / "evaluate.json").is_file() or not (paper / "evaluate.json").is_file():
            out[name] = {"label": label, "missing": f"no {shipped} or {paper}"}
            continue
        rep = json.loads((shipped / "evaluate.json").read_text())
        rep_paper = json.loads((paper / "evaluate.json").read_text())
        vs_paper = compare(paper, shipped, NS)
        vs_hull = compare(shipped, shipped, NS, order_a="cross_test", order_b="scan_hull")
        t, tp = rep["seconds_per_query"], rep_paper["seconds_per_query"]
        out[name] = {"label": label, "models": rep["models"], "queries": rep["queries"], "failed": rep["queries_failed"],
                     "oracle": {a: rep["success"][a]["oracle"]["mean"][0] for _, a in ANALYSES},
                     "vs_paper": vs_paper["success"], "vs_hull": vs_hull["success"],
                     "plan_seconds": {"shipped": t["plan_median"], "paper": tp["plan_median"],
                                      "scan_hull": t["scan_hull_median"]},
                     "reference_mj_collision_us": t["reference_mj_collision_us"]}
    return out


def _cell(rows: dict, who: str, bold_if: str | None) -> str:
    """'a / b' for top 1 and 4 of ``who`` ("a" or "b" of a comparison), bold where ``bold_if``
    says the interval excludes 0 ("above": b above a; "below": b below a; "either")."""
    cells = []
    for n in NS:
        r = rows[f"top {n}"]
        lo, hi = r["95% interval"]
        text = f"{r[who]:.2f}"
        if (bold_if in ("above", "either") and lo > 0) or (bold_if in ("below", "either") and hi < 0):
            text = f"**{text}**"
        cells.append(text)
    return " / ".join(cells)


def markdown(table: dict) -> str:
    head = ("| set | planner | " + " | ".join(f"{t} top 1 / 4" for t, _ in ANALYSES) + " | s per plan |\n"
            "|---|---|" + "---|" * len(ANALYSES) + "---|")
    lines = [head]
    for name, s in table.items():
        if "missing" in s:
            lines.append(f"| {s['label']} | not run: {s['missing']} |" + " |" * (len(ANALYSES) + 1))
            continue
        p, h = s["vs_paper"], s["vs_hull"]
        sec = s["plan_seconds"]
        lines.append(f"| {s['label']} (`{name}`) | shipped | "
                     + " | ".join(_cell(p[a], "b", "above") for _, a in ANALYSES) + f" | {sec['shipped']:.2f} |")
        lines.append("| | paper's planner | "
                     + " | ".join(_cell(p[a], "a", None) for _, a in ANALYSES) + f" | {sec['paper']:.2f} |")
        lines.append("| | scan's hull, no database | "
                     + " | ".join(_cell(h[a], "b", "above") for _, a in ANALYSES) + f" | {sec['scan_hull']:.2f} |")
        lines.append("| | oracle | " + " | ".join(f"{s['oracle'][a]:.2f}" for _, a in ANALYSES) + " | |")
    return "\n".join(lines)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=RESULTS / "robot_headline.json")
    args = ap.parse_args()
    table = headline()
    write_result(args.out, table)
    print(markdown(table))
    for name, s in table.items():
        if "reference_mj_collision_us" in s:
            print(f"{name}: {s['models']} models, {s['queries']} queries ({s['failed']} failed); same-run "
                  f"mj_collision {s['reference_mj_collision_us']:.1f} µs")
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
