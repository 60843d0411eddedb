"""Grasp planner figures: seconds per model and scale, static grasps per second, grasps found per
model (distribution) and the share of models with at least 5, on YCB objects and a PSB sample.

YCB objects keep their real size (scale 1.0 is metric). PSB meshes are unit-less: each is brought
to an approximate radius (mean + 2 std of the surface's distance to its centroid, the CGDB's size
measure) of 6 cm before planning, then multiplied by each ``--scales`` factor. Loading (coacd,
cached on disk after the first run) is timed apart from planning. One process, one core; wall and
CPU seconds are both given, since other jobs on a shared machine inflate the wall clock. Run:

    python benchmarks/bench_planner.py [--ycb all|N|name,name] [--psb ../shared/psb] [--psb-n 50]
        [--scales 1.0] [--seed 0] [--max-candidates 1000] [--json out.json]

``--ycb 0`` or ``--psb-n 0`` leaves that collection out.
"""

from __future__ import annotations

import argparse
import logging
import time
from dataclasses import asdict
from pathlib import Path

import numpy as np
import trimesh

from cgdb_mj import BarrettHand, ObjectModel
from cgdb_mj.collections import Collection, psb, ycb
from cgdb_mj.planner import PlannerConfig, plan_grasps
from cgdb_mj.provenance import write_result

# A spread of the YCB set, used unless --ycb all: cans, boxes, bottles, fruit, kitchenware, tools,
# balls, toys and the smallest objects (dice, marbles), and the chain.
YCB_SUBSET = (
    "002_master_chef_can", "003_cracker_box", "005_tomato_soup_can", "006_mustard_bottle",
    "007_tuna_fish_can", "009_gelatin_box", "011_banana", "013_apple", "019_pitcher_base",
    "021_bleach_cleanser", "024_bowl", "025_mug", "029_plate", "030_fork", "033_spatula",
    "035_power_drill", "037_scissors", "042_adjustable_wrench", "048_hammer", "050_medium_clamp",
    "053_mini_soccer_ball", "056_tennis_ball", "058_golf_ball", "059_chain", "062_dice",
    "063-a_marbles", "065-a_cups", "072-a_toy_airplane", "073-a_lego_duplo", "077_rubiks_cube",
)
PSB_RADIUS = 0.06


def approximate_radius(mesh: trimesh.Trimesh, seed: int = 0) -> float:
    """Stand-in for the library's scaling: mean + 2 std of the distance of 5000 surface samples to
    their centroid, in the mesh's units."""
    points, _ = trimesh.sample.sample_surface(mesh, 5000, seed=seed)
    d = np.linalg.norm(points - points.mean(axis=0), axis=1)
    return float(d.mean() + 2.0 * d.std())


def approach_spread(T_object_palm: np.ndarray, angle: float = np.deg2rad(45.0)) -> int:
    """How many of the grasps (n, 4, 4) approach from directions pairwise at least ``angle`` apart
    (greedy, best first): 1 when all come from one side."""
    z = T_object_palm[:, :3, 2]
    apart: list[int] = []
    for i in range(len(z)):
        if all(z[i] @ z[j] < np.cos(angle) for j in apart):
            apart.append(i)
    return len(apart)


def ycb_specs(which: str) -> list:
    col = ycb()
    if which == "all":
        return list(col)
    if which.isdigit():
        return [col[n] for n in YCB_SUBSET[: int(which)]]
    return [col[n] for n in which.split(",")]


def psb_specs(root: str, n: int, seed: int) -> list:
    col: Collection = psb(root)
    pick = np.sort(np.random.default_rng(seed).choice(len(col), size=min(n, len(col)), replace=False))
    return [col[int(i)] for i in pick]


def load(spec, scales: list[float]) -> tuple[list[ObjectModel], float]:
    """The spec's object at each scale, and the load seconds."""
    t = time.perf_counter()
    mesh = spec.load_mesh()
    base = ObjectModel.from_mesh(mesh, spec.name)
    unit = 1.0 if spec.metric else PSB_RADIUS / approximate_radius(base.mesh)
    return [base.scaled(unit * s) for s in scales], time.perf_counter() - t


def run(collection: str, specs: list, scales: list[float], hand: BarrettHand, config: PlannerConfig) -> list[dict]:
    rows = []
    for spec in specs:
        try:
            objs, load_s = load(spec, scales)
        except Exception as exc:  # a benchmark records a broken model and goes on
            print(f"{collection:4s} {spec.name:28s} load failed: {type(exc).__name__}: {exc}")
            rows.append(dict(collection=collection, name=spec.name, failed=str(exc)))
            continue
        for s, obj in zip(scales, objs):
            cpu = time.process_time()
            r = plan_grasps(hand, obj, config)
            cpu = time.process_time() - cpu
            row = dict(
                collection=collection, name=spec.name, scale=s, size_cm=float(np.max(obj.extents) * 100),
                parts=obj.n_parts, load_s=load_s, seconds=r.seconds, cpu_seconds=cpu, candidates=r.candidates,
                grasps_tried=r.grasps_tried, closures=r.closures, n_grasps=r.n_grasps,
                best_eps=float(r.epsilon[0]) if r.n_grasps else 0.0, approaches=approach_spread(r.T_object_palm),
                stopped_by=r.stopped_by, reason=r.reason,
            )
            rows.append(row)
            print(f"{collection:4s} {spec.name:28s} x{s:<4g} {row['size_cm']:5.1f} cm {obj.n_parts:3d} parts "
                  f"{r.seconds:5.1f} s ({cpu:5.1f} s CPU) {r.grasps_tried:5d} grasps "
                  f"({r.grasps_tried / max(r.seconds, 1e-9):4.0f}/s) "
                  f"{r.closures:4d} closures -> {r.n_grasps:2d} kept from {row['approaches']:2d} sides, "
                  f"best ε {row['best_eps']:.3f} "
                  f"[{r.stopped_by}] {r.reason}", flush=True)
    return rows


def summarise(name: str, rows: list[dict], config: PlannerConfig) -> None:
    ok = [r for r in rows if "failed" not in r]
    if not ok:
        return
    secs = np.array([r["seconds"] for r in ok])
    cpu = np.array([r["cpu_seconds"] for r in ok])
    counts = np.array([r["n_grasps"] for r in ok])
    graspable = np.array([r["stopped_by"] != "size" for r in ok])
    tried = sum(r["grasps_tried"] for r in ok)
    hist = np.bincount(counts, minlength=config.max_grasps + 1)
    print(f"\n== {name}: {len(ok)} model-scales ({len(rows) - len(ok)} failed to load)")
    print(f"seconds per model-scale: median {np.median(secs):.1f}, mean {secs.mean():.1f}, "
          f"90th pct {np.percentile(secs, 90):.1f}, max {secs.max():.1f}; within 10 s: {np.mean(secs <= 10):.0%}")
    print(f"CPU seconds per model-scale (what a busy machine's wall clock inflates): median "
          f"{np.median(cpu):.1f}, 90th pct {np.percentile(cpu, 90):.1f}, max {cpu.max():.1f}; "
          f"within 10 s: {np.mean(cpu <= 10):.0%}")
    print(f"static grasps per second (one core): {tried / secs.sum():.0f}")
    print("grasps found per model-scale (count:models): " + " ".join(f"{k}:{c}" for k, c in enumerate(hist) if c))
    sides = np.array([r["approaches"] for r in ok if r["n_grasps"]])
    if len(sides):
        print(f"approach directions >= 45 deg apart among the kept grasps: median {np.median(sides):.0f}, "
              f"min {sides.min()}")
    print(f"at least {config.min_wanted} grasps: {np.mean(counts >= config.min_wanted):.0%} of all, "
          f"{np.mean(counts[graspable] >= config.min_wanted) if graspable.any() else float('nan'):.0%} "
          f"of the {graspable.sum()} not rejected by size")
    short = [r for r in ok if r["reason"]]
    for r in short:
        print(f"  fewer than {config.min_wanted}: {r['name']} x{r['scale']:g}: {r['reason']}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--ycb", default=str(len(YCB_SUBSET)), help="all, a count of the subset, or names")
    ap.add_argument("--psb", default=str(Path(__file__).resolve().parents[2] / "shared" / "psb"))
    ap.add_argument("--psb-n", type=int, default=50)
    ap.add_argument("--scales", default="1.0")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--max-candidates", type=int, default=PlannerConfig.max_candidates)
    ap.add_argument("--json", help="write the per-model rows and the config here")
    args = ap.parse_args()
    logging.basicConfig(level=logging.WARNING)

    scales = [float(s) for s in args.scales.split(",")]
    config = PlannerConfig(seed=args.seed, max_candidates=args.max_candidates)
    hand = BarrettHand()
    rows = {}
    if args.ycb != "0":
        rows["YCB"] = run("ycb", ycb_specs(args.ycb), scales, hand, config)
    if args.psb_n > 0 and Path(args.psb).is_dir():
        rows["PSB"] = run("psb", psb_specs(args.psb, args.psb_n, args.seed), scales, hand, config)
    for name, r in rows.items():
        summarise(name, r, config)
    if args.json:
        write_result(args.json, dict(config=asdict(config), rows=rows))


if __name__ == "__main__":
    main()
