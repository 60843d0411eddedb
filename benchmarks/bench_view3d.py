"""How big and how quick the interactive 3D pages (cgdb_mj.view3d) are, per hand, on the default
database: a grasps page of each of the first N models at scale 1.0 (all their stored grasps), a
dynamic page, a plan page, and the whole `python -m cgdb_mj.database show` command.

    .venv/bin/python benchmarks/bench_view3d.py [--models 10] [--out benchmarks/results/view3d/pages.json]

Prints a same-run `grasping.collision_seconds` reference beside the timings (machines of one kind
differ up to 3x per MuJoCo call).
"""

from __future__ import annotations

import argparse
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0], formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    ap.add_argument("--models", type=int, default=10, help="models whose grasps pages are timed, per hand")
    ap.add_argument("--out", type=Path, default=ROOT / "benchmarks" / "results" / "view3d" / "pages.json")
    args = ap.parse_args(argv)

    from cgdb_mj import hands, view3d
    from cgdb_mj.database import Database
    from cgdb_mj.demo import DEFAULT_DATABASE
    from cgdb_mj.grasping import collision_seconds

    db = Database(DEFAULT_DATABASE)
    out: dict = {"store": str(DEFAULT_DATABASE.relative_to(ROOT)), "models": list(db.names[: args.models]), "hands": {}}
    for name in hands.names():
        t = time.perf_counter()
        hand = hands.load(name)
        load_s = time.perf_counter() - t
        seconds, sizes, grasps = [], [], []
        for model in db.names[: args.models]:
            t = time.perf_counter()
            page = view3d.grasps_view(db, model, 1.0, hand)
            seconds.append(time.perf_counter() - t)
            sizes.append(len(page.html) / 1e6)
            grasps.append(len(page.meta["items"]))
        t = time.perf_counter()
        dynamic = view3d.stored_view(db, "025_mug", 1.0, name, dynamic="squeeze")
        dynamic_s = time.perf_counter() - t
        ref = collision_seconds(hand, db.object_model("025_mug", 1.0))
        out["hands"][name] = {
            "hand_load_s": round(load_s, 3),
            "grasps_page_first_s": round(seconds[0], 3),  # includes compiling and decimating the hand's meshes once
            "grasps_page_median_s": round(statistics.median(seconds[1:] or seconds), 3),
            "grasps_page_max_s": round(max(seconds), 3),
            "grasps_page_MB_median": round(statistics.median(sizes), 2), "grasps_page_MB_max": round(max(sizes), 2),
            "grasps_per_page_max": max(grasps),
            "dynamic_page_s": round(dynamic_s, 3), "dynamic_page_MB": round(len(dynamic.html) / 1e6, 2),
            "collision_seconds_reference": ref,
        }
        print(f"{name:8s} grasps page: first {seconds[0]:.2f} s, median {out['hands'][name]['grasps_page_median_s']:.2f} s, "
              f"max {max(seconds):.2f} s, {statistics.median(sizes):.2f} MB median ({max(sizes):.2f} max, up to "
              f"{max(grasps)} grasps); dynamic page {dynamic_s:.2f} s; hand load {load_s:.2f} s; "
              f"mj_collision {ref * 1e6:.1f} µs (same-run reference)")

    out["plan_page"] = _plan_page(db)
    print(f"plan page: {out['plan_page']['seconds']:.2f} s, {out['plan_page']['MB']:.2f} MB")
    with tempfile.TemporaryDirectory() as tmp:
        for name in hands.names():
            t = time.perf_counter()
            subprocess.run([sys.executable, "-m", "cgdb_mj.database", "show", str(DEFAULT_DATABASE), "025_mug",
                            "--hand", name, "--out", str(Path(tmp) / "page.html")], check=True, capture_output=True)
            out["hands"][name]["show_command_s"] = round(time.perf_counter() - t, 2)
            print(f"python -m cgdb_mj.database show ... --hand {name}: {out['hands'][name]['show_command_s']:.2f} s "
                  "(the whole command: Python, imports, the store, the hand, the page)")
    from cgdb_mj.provenance import write_result
    write_result(args.out, out)
    print(f"wrote {args.out}")
    return 0


def _plan_page(db) -> dict:
    from cgdb_mj import plan_from_scan, view3d
    from cgdb_mj.hands import load
    from cgdb_mj.sensor import nearby_directions, simulated_scan

    name = "021_bleach_cleanser"
    scan = simulated_scan(db.object_model(name, 1.0), nearby_directions(3, 0.4, seed=4), seed=4, params=db.config.views)
    hand = load("barrett")
    plan = plan_from_scan(scan, db, hand, k=3, exclude=name)
    t = time.perf_counter()
    page = view3d.plan_view(plan, scan, hand=hand)
    return {"query": name, "seconds": round(time.perf_counter() - t, 3), "MB": round(len(page.html) / 1e6, 2),
            "candidates_shown": len(page.meta["items"]), "neighbour_models": len(plan.models)}


if __name__ == "__main__":
    raise SystemExit(main())
