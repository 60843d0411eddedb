"""The README's picture, from the default database: a stored grasp on its object, and the nearest
models of a simulated partial scan with their best views.

    .venv/bin/python scripts/make_pictures.py [--out docs/images]

Writes OUT/overview.png. Everything is seeded: the same database gives the same picture.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0],
                                 formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    ap.add_argument("--out", type=Path, default=Path(__file__).resolve().parents[1] / "docs" / "images",
                    help="folder for overview.png")
    ap.add_argument("--grasped", default="025_mug", help="the model whose best stored grasp is drawn")
    ap.add_argument("--scanned", default="005_tomato_soup_can", help="the model scanned (left out of matching)")
    ap.add_argument("--seed", type=int, default=7, help="seed of the scan's directions and noise")
    args = ap.parse_args(argv)

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from cgdb_mj import BarrettHand, Database, DepthRenderer, nearest_models, static_grasp
    from cgdb_mj.demo import DEFAULT_DATABASE
    from cgdb_mj.pictures import render_scene
    from cgdb_mj.sensor import nearby_directions, simulated_scan

    db = Database(DEFAULT_DATABASE)
    hand = BarrettHand()

    # A stored grasp, re-simulated from its pre-grasp, drawn closed on its object.
    obj = db.object_model(args.grasped, 1.0)
    g = db.grasps(args.grasped, 1.0)
    r = static_grasp(hand, obj, g["T_object_palm"][0], g["pregrasp_dofs"][0])
    grasp_rgb = render_scene(hand, [r],
                             meshes=[(obj.mesh.vertices, obj.mesh.faces, (0.75, 0.75, 0.8, 1.0))],
                             width=480, height=480, azimuth=120.0, elevation=-30.0)

    # A partial scan of another model, left out of matching, and its three nearest models' best views.
    scan = simulated_scan(db.object_model(args.scanned, 1.0), nearby_directions(3, 0.4, seed=args.seed),
                          seed=args.seed, params=db.config.views)
    found = nearest_models(db, scan, k=3, exclude=(args.scanned,))
    directions = db.root["views/directions"][:]
    best_views = []
    for name, v in zip(found.names, found.views):
        with DepthRenderer(db.object_model(name, 1.0), params=db.config.views) as renderer:
            best_views.append(renderer.render(directions[v]))

    fig = plt.figure(figsize=(12, 4.2))
    grid = fig.add_gridspec(2, 5, width_ratios=[2.2, 1, 1, 1, 1], hspace=0.25, wspace=0.05)
    ax = fig.add_subplot(grid[:, 0])
    ax.imshow(grasp_rgb)
    ax.set_title(f"{args.grasped}: best stored grasp, ε = {r.epsilon:.3f}", fontsize=10)
    ax.axis("off")
    for i, img in enumerate(scan.gray):
        ax = fig.add_subplot(grid[0, 1 + i])
        ax.imshow(img, cmap="gray")
        ax.set_title(f"scan, view {i + 1}", fontsize=9)
        ax.axis("off")
    ax = fig.add_subplot(grid[0, 4])
    ax.axis("off")
    ax.text(0, 0.5, f"a simulated scan of\n{args.scanned}:\n3 noisy depth images\nabout 25° apart", fontsize=8, va="center")
    for i, (name, d, depth) in enumerate(zip(found.names, found.distances, best_views)):
        ax = fig.add_subplot(grid[1, 1 + i])
        ax.imshow(np.where(depth > 0, -depth, np.nan), cmap="gray")
        ax.set_title(f"#{i + 1} {name}\nJaccard distance {d:.2f}", fontsize=8)
        ax.axis("off")
    ax = fig.add_subplot(grid[1, 4])
    ax.axis("off")
    ax.text(0, 0.5, "its nearest models (eq. 1;\nthe scanned model left\nout), each at its view\nbest matching the scan\n(eq. 4)", fontsize=8, va="center")
    args.out.mkdir(parents=True, exist_ok=True)
    path = args.out / "overview.png"
    fig.savefig(path, dpi=80, bbox_inches="tight")
    print(f"{path}: grasp ε {r.epsilon:.4f}; neighbours of the scan {', '.join(found.names)}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
