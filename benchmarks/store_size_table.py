"""Does a larger database grasp unseen objects better? The same unseen objects planned against
stores of growing size: per set and store, the shares grasped by the first 1 and 4 candidates
(static; squeeze with the disturbance test), each store's difference from the first store with a
95% interval (bootstrap over objects, `compare_sweeps.compare`), and the planner's seconds per query beside
the matching's share of them (the neighbours stage) and the store's size. Run:

    python benchmarks/store_size_table.py [--results benchmarks/results/grow] [--json FILE]

Each cell is a sweep folder ``RESULTS/robot_{set}_{store}`` (``evaluate --db STORE --objects ...
--sensor robot``); a missing one is skipped with a note.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from compare_sweeps import compare  # noqa: E402
from headline import _cell  # noqa: E402

from cgdb_mj.database import Database  # noqa: E402
from cgdb_mj.provenance import write_result  # noqa: E402

RESULTS = Path(__file__).resolve().parent / "results" / "grow"
SETS = (("9 YCB objects left out of the default database", "ycb_left_out"), ("14 primitives", "primitives"))
STORES = (("the default database (69 YCB)", "default"), ("the PSB train store", "psb"), ("YCB and PSB in one store", "both"))
ANALYSES = (("static", "static"), ("squeeze + disturbances", "disturbance_squeeze"))
NS = [1, 4]


def store_models(report: dict) -> int | None:
    """The number of models in the store a sweep (its ``evaluate.json``) was planned against: as
    the report records it, else from the store where this machine has it (None: neither)."""
    if "store_models" in report["configuration"]:
        return report["configuration"]["store_models"]
    store = Path(report["configuration"]["store"])
    return len(Database(store)) if store.exists() else None


def table(results: Path = RESULTS) -> dict:
    """Per set and store: shares, differences from the set's first store, seconds per query."""
    out: dict = {}
    for set_label, set_name in SETS:
        rows: dict = {}
        first = None
        for store_label, store_name in STORES:
            folder = results / f"robot_{set_name}_{store_name}"
            if not (folder / "evaluate.json").is_file():
                rows[store_name] = {"label": store_label, "missing": str(folder)}
                continue
            rep = json.loads((folder / "evaluate.json").read_text())
            t = rep["seconds_per_query"]
            first = first or folder
            rows[store_name] = {"label": store_label, "models": store_models(rep), "queries": rep["queries"],
                                "against_first": compare(first, folder, NS)["success"],
                                "plan_seconds": t["plan_median"],
                                "neighbours_seconds_per_query": t["stages_total"]["neighbours"] / max(1, rep["queries"]),
                                "reference_mj_collision_us": t["reference_mj_collision_us"]}
        out[set_name] = {"label": set_label, "stores": rows}
    return out


def _markdown(out: dict) -> str:
    lines = ["| set | store | models | static top 1 / 4 | squeeze + disturbances top 1 / 4 | s per plan (median) | of it matching (mean) |",
             "|---|---|---|---|---|---|---|"]
    for s in out.values():
        label = s["label"]
        for r in s["stores"].values():
            if "missing" in r:
                lines.append(f"| {label} | {r['label']} | not swept ({r['missing']}) | | | | |")
            else:
                # Bold: a difference from the first store whose interval excludes 0.
                cells = [_cell(r["against_first"][analysis], "b", "either") for _, analysis in ANALYSES]
                lines.append(f"| {label} | {r['label']} | {r['models']} | {cells[0]} | {cells[1]} | "
                             f"{r['plan_seconds']:.2f} | {r['neighbours_seconds_per_query'] * 1000:.0f} ms |")
            label = ""
    return "\n".join(lines)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--results", type=Path, default=RESULTS)
    ap.add_argument("--json", type=Path, default=None)
    args = ap.parse_args()
    out = table(args.results)
    print(_markdown(out))
    if args.json:
        write_result(args.json, out)


if __name__ == "__main__":
    main()
