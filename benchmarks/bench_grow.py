"""What adding models to a store costs: N models of a source added to a copy of the default
database (its three hands' grasps and dynamics included), against building those N models alone
with the default database's configuration, both as the command line runs them, each with its own
empty coacd cache.

    .venv/bin/python benchmarks/bench_grow.py --source psb:../shared/psb --limit 10 --workers 2 \\
        [--keep DIR] [--out benchmarks/results/grow/add_10_psb.json]

Prints a same-run `grasping.collision_seconds` reference (machines of one kind differ up to 3x per
MuJoCo call). ``--keep DIR`` keeps the grown store (DIR/grown.zarr) for other runs.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0], formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    ap.add_argument("--source", required=True)
    ap.add_argument("--limit", type=int, default=10)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--keep", type=Path, default=None)
    ap.add_argument("--out", type=Path, default=ROOT / "benchmarks" / "results" / "grow" / "add_10_psb.json")
    args = ap.parse_args(argv)

    from cgdb_mj.database import Database
    from cgdb_mj.demo import DEFAULT_DATABASE
    from cgdb_mj.grasping import collision_seconds
    from cgdb_mj.hands import load

    db = Database(DEFAULT_DATABASE)
    max_faces = db.config.max_faces
    tmp = Path(tempfile.mkdtemp(prefix="bench_grow_"))
    common = ["--limit", str(args.limit), "--workers", str(args.workers), "--quiet"]

    def run(cmd: list[str], cache: str) -> float:
        t = time.perf_counter()
        done = subprocess.run([sys.executable, "-m", "cgdb_mj.build", *cmd], check=True, capture_output=True, text=True,
                              env={**os.environ, "CGDB_MJ_CACHE": str(tmp / cache)})
        run.last = json.loads(done.stdout.strip().splitlines()[-1])
        return time.perf_counter() - t

    grown = tmp / "grown.zarr"
    shutil.copytree(DEFAULT_DATABASE, grown)
    add_s = run(["--add", args.source, "--out", str(grown), *common], "cache_add")
    added = Database(grown)
    stages = run.last
    print(f"--add {args.source} --limit {args.limit}: {add_s:.0f} s, the store {len(db)} -> {len(added)} models")

    alone = tmp / "alone.zarr"
    flags = ["--max-faces", str(max_faces)] if max_faces else []
    alone_s = {"objects,views,codebook,grasps (barrett),dynamics": run(
        ["--source", args.source, "--out", str(alone), *flags, "--steps", "objects,views,codebook,grasps,dynamics", *common],
        "cache_alone")}
    for hand in added.hands:
        if hand != "barrett":
            alone_s[f"grasps,dynamics ({hand})"] = run(["--source", args.source, "--out", str(alone), *flags, "--hand", hand,
                                                         "--steps", "grasps,dynamics", *common], "cache_alone")
    total_alone = sum(alone_s.values())
    print(f"the same {args.limit} models built alone: {total_alone:.0f} s ({alone_s})")
    ref = collision_seconds(load("barrett"), db.object_model("025_mug", 1.0))
    out = {"source": args.source, "models_added": len(added) - len(db), "store_models_before": len(db),
           "hands": list(added.hands), "workers": args.workers,
           "add_seconds": round(add_s, 1), "alone_seconds": round(total_alone, 1),
           "alone_seconds_by_command": {k: round(v, 1) for k, v in alone_s.items()},
           "add_over_alone": round(add_s / total_alone, 3),
           "verify": added.verify(), "addition": stages,
           "collision_seconds_reference": ref}
    print(f"add / alone = {out['add_over_alone']:.2f}; mj_collision {ref * 1e6:.1f} µs (same-run reference)")
    if args.keep:
        args.keep.mkdir(parents=True, exist_ok=True)
        shutil.rmtree(args.keep / "grown.zarr", ignore_errors=True)
        shutil.move(str(grown), args.keep / "grown.zarr")
    shutil.rmtree(tmp, ignore_errors=True)
    from cgdb_mj.provenance import write_result
    write_result(args.out, out, default=str,
                 command=["python", "benchmarks/bench_grow.py", *(argv if argv is not None else sys.argv[1:])])
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
