"""Would a cheap test before the cross-test reject the candidates that cannot rank first? Two
rules measured on full plans (issue 34's first direction), neither applied by the planner:

- *inside*: after `plan.clear_of_scan`, the hand (at its pre-grasp DOFs) still penetrates the
  convex hull of the sensed points, or comes within its 1 mm gap (`plan.CLEAR_GAP`);
- *misses*: the approach axis (palm +z from the palm origin) meets no point of that hull.

Each scan (3 noisy views of a scale-1.0 model, `sensor.simulated_scan`, in a random sensor frame,
`sensor.random_frame`) is planned as shipped (`plan_from_scan`, the scanned model left out of matching) and
every transferred candidate closed statically on the true object (`grasping.static_grasp`). For
each rule: how many candidates it rejects, the share of the cross-test's closings they take,
how often they close on the object, and how many the shipped order put first or in its top 5.
"Reordered top-n" is the shipped order with the rejected moved last, judged on the true object:
a post-hoc estimate (the dynamic check would have run on another order).

    python benchmarks/prefilter_study.py [--scans 40] [--seed 1] [--out FILE]
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np
from tqdm import tqdm

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from cgdb_mj.database import Database  # noqa: E402
from cgdb_mj.demo import DEFAULT_DATABASE  # noqa: E402
from cgdb_mj.grasping import collision_seconds, static_grasp, static_scene  # noqa: E402
from cgdb_mj.hands.barrett import BarrettHand  # noqa: E402
from cgdb_mj.plan import CLEAR_GAP, plan_from_scan, scan_hull  # noqa: E402
from cgdb_mj.provenance import write_result  # noqa: E402
from cgdb_mj.sensor import nearby_directions, random_frame, simulated_scan, transform_scan  # noqa: E402

TOP = 5


def ray_meets_hull(equations: np.ndarray, origin: np.ndarray, direction: np.ndarray) -> bool:
    """Whether the ray ``origin + t direction``, t >= 0, meets the convex set ``A x + b <= 0``
    (``equations`` = [A | b], one row per face); the slab method, one face at a time."""
    A, b = equations[:, :3], equations[:, 3]
    gap, rate = -(A @ origin + b), A @ direction  # inside a facet while rate * t <= gap
    if np.any((np.abs(rate) < 1e-12) & (gap < 0)):
        return False
    with np.errstate(divide="ignore", invalid="ignore"):  # a facet parallel to the ray: masked below
        t = gap / rate
    enter = max(0.0, float(t[rate < -1e-12].max(initial=0.0)))
    leave = float(t[rate > 1e-12].min(initial=np.inf))
    return enter <= leave


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--db", default=str(DEFAULT_DATABASE))
    ap.add_argument("--scans", type=int, default=40, help="scans, spread evenly over the models")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--out", type=Path, default=None, help="write the report here (JSON)")
    args = ap.parse_args()

    db = Database(args.db)
    hand = BarrettHand()
    ref = collision_seconds(hand, db.object_model("025_mug", 1.0))
    rows = []  # per candidate: plan, rank, inside, misses, closes, closings it took
    for j in tqdm(range(args.scans), desc="plans", unit="scan"):
        name = db.names[j % len(db)]
        seed = args.seed * 100_000 + j
        obj = db.object_model(name, 1.0)
        scan = simulated_scan(obj, nearby_directions(3, 0.4, seed), seed=seed, params=db.config.views)
        T = random_frame(seed)
        sensed = transform_scan(scan, T)
        plan = plan_from_scan(sensed, db, hand, exclude=name)
        hull = scan_hull(sensed.points)
        sc = static_scene(hand, hull)
        normals = hull.mesh.face_normals  # outward: the hull holds A x + b <= 0
        facets = np.column_stack([normals, -np.einsum("ij,ij->i", normals, hull.mesh.triangles[:, 0])])
        back = np.linalg.inv(T)
        rank = np.empty(len(plan.order), int)
        rank[plan.order] = np.arange(len(plan.order))
        for i, c in enumerate(plan.transferred):
            sc.set_joint_angles(hand.joint_angles(c.pregrasp_dofs))
            sc.set_palm_pose(c.T_sensor_palm)
            rows.append((j, int(rank[i]), bool(sc.link_distances().min() < CLEAR_GAP),
                         not ray_meets_hull(facets, c.T_sensor_palm[:3, 3], c.T_sensor_palm[:3, 2]),
                         bool(static_grasp(hand, obj, back @ c.T_sensor_palm, c.pregrasp_dofs).form_closure),
                         sum(m.name != c.neighbour for m in plan.models)))
    plan_of, rank, inside, misses, closes, closings = (np.array(col) for col in zip(*rows))

    def top_n(rejected: np.ndarray) -> list[float]:
        hits = np.zeros(TOP)
        for j in range(args.scans):
            mine = plan_of == j
            # Rejected last, each group in the shipped order.
            order = np.lexsort((rank[mine], rejected[mine]))
            hits += np.cumsum(np.pad(closes[mine][order][:TOP], (0, max(0, TOP - mine.sum())))) > 0
        return (hits / args.scans).tolist()

    report = {"db": args.db, "scans": args.scans, "seed": args.seed, "candidates": len(rows),
              "close_on_object": float(closes.mean()), "shipped_top_n": top_n(np.zeros(len(rows), bool)),
              "mj_collision_seconds": ref, "rules": {}}
    print(f"{len(rows)} candidates of {args.scans} plans; {closes.mean():.3f} close on the true object; "
          f"shipped top-1..{TOP}: " + " ".join(f"{x:.3f}" for x in report["shipped_top_n"]))
    for rule, rejected in (("inside", inside), ("misses", misses), ("either", inside | misses)):
        r = {"rejected": int(rejected.sum()), "share_of_candidates": float(rejected.mean()),
             "share_of_closings": float(closings[rejected].sum() / closings.sum()),
             "close_on_object": float(closes[rejected].mean()) if rejected.any() else None,
             "ranked_first": int((rejected & (rank == 0)).sum()),
             "in_top_5": int((rejected & (rank < TOP)).sum()),
             "in_top_5_and_close": int((rejected & (rank < TOP) & closes).sum()),
             "reordered_top_n": top_n(rejected)}
        report["rules"][rule] = r
        print(f"  {rule:7s} rejects {r['rejected']} ({r['share_of_candidates']:.3f}; {r['share_of_closings']:.3f} of the "
              f"closings), {r['close_on_object'] or 0:.3f} of them close; first {r['ranked_first']}, top 5 {r['in_top_5']} "
              f"({r['in_top_5_and_close']} closing); reordered top-1..{TOP}: " + " ".join(f"{x:.3f}" for x in r["reordered_top_n"]))
    print(f"reference: one mj_collision call on the mug scene {ref * 1e6:.1f} µs")
    if args.out:
        write_result(args.out, report)


if __name__ == "__main__":
    main()
