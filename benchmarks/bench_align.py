"""Alignment of simulated partial scans (`align.align`): accuracy on the scanned model itself, fitness
on its nearest other models, and time per alignment.

(a) Each scan: 3 noisy depth images of a default-database model at scale 1.0 from random nearby
directions (`sensor.simulated_scan`), re-expressed in a random sensor frame, aligned to its own
model at the true scale, from eq. (4)'s best view of the scan's Cap. Errors: rotation (degrees)
and translation (mm) of the estimated pose against the true one, and the mean closest-point
distance (ADD-S) of the model's surface under the estimated pose to the surface under the true
one, which is near zero for a symmetric object turned about its axis. Success: within 10° and 5 mm,
or ADD-S below 5% of the model's max radius. With and without ICP (the rough stage alone).
(b) The same scans aligned to their 3 nearest other models (`nearest_models`, the model left out)
at scale 1.0: fitness and inlier RMS. (c) Seconds per alignment (the model's alignment surface,
made once per model and cached by the planner, timed apart), beside a same-run reference: one
kiss-icp registration of 600 points against a 3000-point map, 20 iterations.

    python benchmarks/bench_align.py [--scans 100] [--seed 0] [--out FILE]
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from pathlib import Path

import numpy as np
from scipy.spatial import cKDTree
from scipy.spatial.transform import Rotation
from tqdm import tqdm

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from cgdb_mj.align import ModelSurface, align  # noqa: E402
from cgdb_mj.database import Database  # noqa: E402
from cgdb_mj.demo import DEFAULT_DATABASE  # noqa: E402
from cgdb_mj.descriptors import best_view  # noqa: E402
from cgdb_mj.neighbours import matching_omega, nearest_models, sensed_cap, sensed_omega  # noqa: E402
from cgdb_mj.provenance import write_result  # noqa: E402
from cgdb_mj.sensor import nearby_directions, simulated_scan, transform_scan  # noqa: E402


def icp_reference() -> float:
    """Seconds for one kiss-icp registration of 600 points to a 3000-point map (20 iterations)."""
    from kiss_icp.mapping import VoxelHashMap
    from kiss_icp.registration import Registration

    rng = np.random.default_rng(0)
    target = rng.normal(size=(3000, 3))
    target *= 0.05 / np.linalg.norm(target, axis=1, keepdims=True)
    reg = Registration(max_num_iterations=20, convergence_criterion=0.0, max_num_threads=1)
    vmap = VoxelHashMap(voxel_size=0.004, max_distance=1e9, max_points_per_voxel=6)
    vmap.add_points(target)
    t = time.perf_counter()
    for _ in range(20):
        reg.align_points_to_map(target[:600] + 0.001, vmap, np.eye(4), 0.004, 0.001)
    return (time.perf_counter() - t) / 20


def errors(E: np.ndarray, T: np.ndarray, samples: np.ndarray) -> tuple[float, float, float]:
    """(rotation deg, translation m, ADD-S m) of pose E against the true pose T."""
    dR = E[:3, :3] @ T[:3, :3].T
    rot = math.degrees(math.acos(max(-1.0, min(1.0, (np.trace(dR) - 1) / 2))))
    pe, pt = samples @ E[:3, :3].T + E[:3, 3], samples @ T[:3, :3].T + T[:3, 3]
    return rot, float(np.linalg.norm(E[:3, 3] - T[:3, 3])), float(cKDTree(pt).query(pe)[0].mean())


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0], formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    ap.add_argument("--db", default=str(DEFAULT_DATABASE))
    ap.add_argument("--scans", type=int, default=100, help="scans, spread evenly over the models")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", type=Path, default=None, help="write the report here (JSON)")
    args = ap.parse_args()

    db = Database(args.db)
    directions = db.root["views/directions"][:]
    ref = icp_reference()
    surfaces, t_surface = {}, []

    def surface(name: str) -> ModelSurface:
        if name not in surfaces:
            t = time.perf_counter()
            surfaces[name] = ModelSurface.of(db.object_model(name, 1.0), directions)
            t_surface.append(time.perf_counter() - t)
        return surfaces[name]

    rows = {"icp": [], "rough": []}
    other_fit, other_rms, t_align, view_angle = [], [], [], []
    for j in tqdm(range(args.scans), desc="scans", unit="scan"):
        name = db.names[j % len(db)]
        seed = args.seed * 100_000 + j
        obj = db.object_model(name, 1.0)
        scan = simulated_scan(obj, nearby_directions(3, 0.4, seed), seed=seed, params=db.config.views)
        T = np.eye(4)
        T[:3, :3] = Rotation.random(random_state=seed).as_matrix()
        T[:3, 3] = np.random.default_rng(seed).normal(size=3)
        scan = transform_scan(scan, T)
        cap = sensed_cap(scan, db.codebook(), db.config.sift)
        view = int(best_view(cap, db.capsets(matching_omega(db.cap_omegas, sensed_omega(scan)))[db.index(name)]))
        surf = surface(name)
        true_dir = T[:3, :3].T @ (scan.T_frame_camera[:, :3, 3].mean(axis=0) - scan.center)
        view_angle.append(math.degrees(math.acos(np.clip(directions[view] @ true_dir / np.linalg.norm(true_dir), -1, 1))))
        for key, icp in (("rough", False), ("icp", True)):
            a = align(scan, surf, view, icp=icp)
            if icp:
                t_align.append(a.seconds)
            rot, tr, adds = errors(a.T_sensor_model, T, surf.samples)
            ok = (rot < 10 and tr < 0.005) or adds < 0.05 * obj.max_radius
            rows[key].append({"model": name, "rot_deg": rot, "trans_mm": 1000 * tr, "adds_over_radius": adds / obj.max_radius,
                              "fitness": a.fitness, "ok": bool(ok), "eq4_view_kept": a.view == view})
        nb = nearest_models(db, scan, 3, exclude=name)
        for other, v in zip(nb.names, nb.views):
            a = align(scan, surface(other), int(v))
            t_align.append(a.seconds)
            other_fit.append(a.fitness)
            other_rms.append(a.inlier_rms)

    share = {k: float(np.mean([r["ok"] for r in v])) for k, v in rows.items()}
    report = {
        "db": args.db, "scans": args.scans,
        "own_model_success": share,
        "own_model_median": {k: {m: float(np.median([r[m] for r in v])) for m in ("rot_deg", "trans_mm", "adds_over_radius", "fitness")}
                             for k, v in rows.items()},
        "eq4_view_angle_deg_median": float(np.median(view_angle)), "eq4_view_within_30deg": float(np.mean(np.array(view_angle) < 30)),
        "eq4_hypothesis_kept": float(np.mean([r["eq4_view_kept"] for r in rows["icp"]])),
        "other_models": {"fitness_median": float(np.median(other_fit)), "fitness_p10": float(np.percentile(other_fit, 10)),
                         "inlier_rms_mm_median": 1000 * float(np.median(other_rms)),
                         "failed_share": float(np.mean(np.array(other_fit) < 0.15))},
        "seconds_per_alignment": {"median": float(np.median(t_align)), "p90": float(np.percentile(t_align, 90))},
        "seconds_per_model_surface": float(np.median(t_surface)),
        "kiss_icp_reference_seconds": ref,
        "rows": rows,
    }
    print(f"(a) {args.scans} scans aligned to their own model (true scale): success (10° and 5 mm, or ADD-S < 5% radius)")
    for k in ("icp", "rough"):
        m = report["own_model_median"][k]
        print(f"  {k:5s} {share[k]:.3f}   median rot {m['rot_deg']:.1f}°, trans {m['trans_mm']:.1f} mm, ADD-S/r {m['adds_over_radius']:.3f}, "
              f"fitness {m['fitness']:.2f}")
    print(f"  eq. (4)'s best view: median {report['eq4_view_angle_deg_median']:.0f}° from the sensed direction, within 30° in "
          f"{report['eq4_view_within_30deg']:.2f}; its hypothesis kept in {report['eq4_hypothesis_kept']:.2f}")
    o = report["other_models"]
    print(f"(b) aligned to the 3 nearest other models: fitness median {o['fitness_median']:.2f} (p10 {o['fitness_p10']:.2f}), "
          f"inlier RMS {o['inlier_rms_mm_median']:.1f} mm, failed (fitness < 0.15) {o['failed_share']:.2f}")
    s = report["seconds_per_alignment"]
    print(f"(c) seconds per alignment: median {s['median']:.3f}, p90 {s['p90']:.3f}; model surface (once per model) "
          f"{report['seconds_per_model_surface']:.3f}; reference: one kiss-icp registration {ref * 1000:.1f} ms")
    if args.out:
        write_result(args.out, report)


if __name__ == "__main__":
    main()
