"""Whether two evaluate sweeps of the same models wrote the same records, timings aside: the
"seconds" (the record's and its scan-hull baseline's) and the same-run reference "mj_collision_us" of every record dropped, then record by record (model, view set) compared exactly.
Prints how many records agree and the first fields that differ. Run:

    python benchmarks/replay_records.py DIR_A DIR_B [--json FILE]
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from cgdb_mj.evaluate import _records_text
from cgdb_mj.provenance import write_result


def records(folder: Path) -> dict[tuple, dict]:
    """The records of a sweep folder (records.jsonl or its .gz archive) by (model, view set), without timings."""
    text, _ = _records_text(folder / "records.jsonl")
    out = {}
    for line in text.splitlines():
        r = json.loads(line)
        r.pop("seconds", None)
        r.pop("mj_collision_us", None)
        if isinstance(r.get("scan_hull"), dict):
            r["scan_hull"].pop("seconds", None)  # the hull baseline's planning time
        out[(r["model"], r["view_set"])] = r
    return out


def differences(a, b, path: str = "") -> list[str]:
    """The paths at which two JSON values differ."""
    if isinstance(a, dict) and isinstance(b, dict):
        return [d for k in sorted(set(a) | set(b)) for d in differences(a.get(k), b.get(k), f"{path}.{k}")]
    return [] if a == b else [path or "."]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("a", type=Path)
    ap.add_argument("b", type=Path)
    ap.add_argument("--json", help="write the comparison here")
    args = ap.parse_args()
    ra, rb = records(args.a), records(args.b)
    common = sorted(set(ra) & set(rb))
    diff = {f"{k[0]} {k[1]}": differences(ra[k], rb[k]) for k in common}
    diff = {k: v for k, v in diff.items() if v}
    out = {"a": str(args.a), "b": str(args.b), "records_a": len(ra), "records_b": len(rb), "common": len(common),
           "identical": len(common) - len(diff), "differing": dict(list(diff.items())[:20])}
    print(f"{out['identical']} of {len(common)} common records identical, timings aside "
          f"({len(ra)} in {args.a}, {len(rb)} in {args.b})")
    for k, v in list(diff.items())[:10]:
        print(f"  {k}: {', '.join(v[:5])}")
    if args.json:
        write_result(args.json, out)


if __name__ == "__main__":
    main()
