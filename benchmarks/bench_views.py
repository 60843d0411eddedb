"""Views + SIFT per model: seconds for the 60 depth views and their SIFT features, features per view.

On ~10 PSB models (a seeded sample of the train split) and a few YCB objects: the time to open a
renderer, render the 60 views (``cgdb_mj.views``) and run SIFT on their grey images
(``cgdb_mj.features``), each measured once per model after one warm-up model; the features per
view (mean and distribution; the paper averaged 24); the rendering backend. The objects' coacd
parts are loaded (and cached) before timing and are not part of it. Run:

    python benchmarks/bench_views.py [--psb ../shared/psb] [--n-psb 10] [--ycb 025_mug,...] [--out DIR]
                                     [--opencv-windows | --sift JSON]

``--opencv-windows`` times OpenCV's own descriptor windows (one OpenCV pass per image) instead of
the default wider ones (``SiftParams.descriptor_scale``, ``descriptor_octave`` and
``descriptor_min_octave``, a second pass); ``--sift '{"descriptor_min_octave": -1}'`` any other
``SiftParams`` fields.

With ``--out DIR`` the figures and the resolved configuration go to ``DIR/bench_views.json``.
"""

from __future__ import annotations

import argparse
import json
import os
import time
from dataclasses import asdict
from pathlib import Path

import numpy as np

from cgdb_mj import ObjectModel
from cgdb_mj.features import OPENCV_DESCRIPTORS, SiftParams, object_features, views_features
from cgdb_mj.parallel import THREADS_ENV, model_threads
from cgdb_mj.views import DepthRenderer, ViewParams, depth_range, depth_to_gray
from cgdb_mj.provenance import write_result

DEFAULT_YCB = ("025_mug", "035_power_drill", "006_mustard_bottle", "011_banana", "003_cracker_box")
DEFAULT_PSB = Path(__file__).resolve().parents[2] / "shared" / "psb"


def load_models(
    psb_root: Path | None, n_psb: int, ycb_names: tuple[str, ...], seed: int
) -> list[tuple[str, ObjectModel]]:
    """(source, ObjectModel) of ``n_psb`` seeded PSB train models (when ``psb_root`` exists) and
    the named YCB objects."""
    from cgdb_mj.collections import psb, ycb

    specs = []
    if psb_root is not None and Path(psb_root).exists() and n_psb > 0:
        coll = psb(psb_root)
        rng = np.random.default_rng(seed)
        specs += [("psb", coll.models[i]) for i in sorted(rng.choice(len(coll), n_psb, replace=False))]
    if ycb_names:
        coll = ycb()
        specs += [("ycb", coll[n]) for n in ycb_names]
    return [(src, ObjectModel.from_mesh(s.load_mesh(), s.name)) for src, s in specs]


def time_views_and_sift(obj: ObjectModel, view_params: ViewParams, sift_params: SiftParams) -> dict:
    """Wall and CPU seconds of one model's features as a build makes them (``object_features``
    uncached: renders drawn while earlier views' SIFT runs on ``model_threads()`` threads), then of
    the two parts one after the other (renderer + 60 views + grey mapping; SIFT on them), with the
    features per view (60,)."""
    w0, c0 = time.perf_counter(), time.process_time()
    object_features(obj, view_params, sift_params, use_cache=False)
    w1, c1 = time.perf_counter(), time.process_time()
    with DepthRenderer(obj, params=view_params) as r:
        depth = r.render_views()
        backend, gl_renderer = r.backend, r.gl_renderer
    grays = depth_to_gray(depth, *depth_range(obj.max_radius, view_params))
    w2 = time.perf_counter()
    _, offsets = views_features(grays, sift_params)
    w3 = time.perf_counter()
    return {
        "name": obj.name,
        "faces": int(len(obj.mesh.faces)),
        "total_s": w1 - w0,
        "cpu_s": c1 - c0,
        "views_s": w2 - w1,
        "sift_s": w3 - w2,
        "features_per_view": np.diff(offsets).tolist(),
        "backend": backend,
        "gl_renderer": gl_renderer,
    }


def bench_views(models: list[tuple[str, ObjectModel]], view_params: ViewParams, sift_params: SiftParams) -> dict:
    """Per-model rows and a summary (seconds per model, features per view) of views + SIFT."""
    time_views_and_sift(models[0][1], view_params, sift_params)  # warm-up: GL context, OpenCV
    rows = [dict(source=src, **time_views_and_sift(obj, view_params, sift_params)) for src, obj in models]
    per_view = np.concatenate([r["features_per_view"] for r in rows])
    totals = np.array([r["total_s"] for r in rows])
    return {
        "rows": rows,
        "summary": {
            "models": len(rows),
            "backend": rows[0]["backend"],
            "gl_renderer": rows[0]["gl_renderer"],
            "seconds_per_model_mean": float(totals.mean()),
            "seconds_per_model_max": float(totals.max()),
            "views_s_mean": float(np.mean([r["views_s"] for r in rows])),
            "sift_s_mean": float(np.mean([r["sift_s"] for r in rows])),
            "seconds_per_model_median": float(np.median(totals)),
            "cpu_s_per_model_mean": float(np.mean([r["cpu_s"] for r in rows])),
            "threads": model_threads(),
            "features_per_view_mean": float(per_view.mean()),
            "features_per_view_quantiles": dict(
                zip(("min", "p10", "p25", "median", "p75", "p90", "max"),
                    np.quantile(per_view, [0, 0.1, 0.25, 0.5, 0.75, 0.9, 1]).round(1).tolist())
            ),
            "views_without_features": int(np.sum(per_view == 0)),
        },
    }


def print_views_report(result: dict) -> None:
    s = result["summary"]
    load = os.getloadavg()[0]
    print(f"backend {s['backend']} ({s['gl_renderer']}), load average {load:.1f} on {os.cpu_count()} cores")
    print(f"{'model':24s} {'src':4s} {'faces':>6s} {'views s':>8s} {'sift s':>7s} {'total s':>8s} {'feat/view':>9s}")
    for r in result["rows"]:
        fpv = np.mean(r["features_per_view"])
        print(f"{r['name'][:24]:24s} {r['source']:4s} {r['faces']:6d} {r['views_s']:8.3f} {r['sift_s']:7.3f} "
              f"{r['total_s']:8.3f} {fpv:9.1f}")
    print(f"views + SIFT per model ({s['threads']} threads): mean {s['seconds_per_model_mean']:.3f} s, "
          f"median {s['seconds_per_model_median']:.3f} s, max {s['seconds_per_model_max']:.3f} s, "
          f"CPU {s['cpu_s_per_model_mean']:.3f} s; one after the other: views {s['views_s_mean']:.3f} + "
          f"SIFT {s['sift_s_mean']:.3f} s")
    q = s["features_per_view_quantiles"]
    print(f"features per view: mean {s['features_per_view_mean']:.1f} (paper: 24); "
          + ", ".join(f"{k} {v:g}" for k, v in q.items())
          + f"; {s['views_without_features']} views without features")


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--psb", type=Path, default=DEFAULT_PSB)
    ap.add_argument("--n-psb", type=int, default=10)
    ap.add_argument("--ycb", default=",".join(DEFAULT_YCB), help="comma-separated YCB names ('' for none)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", type=Path, default=None)
    sift = ap.add_mutually_exclusive_group()
    sift.add_argument("--opencv-windows", action="store_true", help="SIFT descriptors over OpenCV's own windows")
    sift.add_argument("--sift", type=json.loads, default={}, help="SiftParams fields as JSON, over the defaults")
    ap.add_argument("--threads", type=int, default=None,
                    help=f"threads per model (sets ${THREADS_ENV} and OpenCV's threads)")
    args = ap.parse_args(argv)
    if args.threads is not None:
        os.environ[THREADS_ENV] = str(args.threads)
    import cv2

    # OpenCV's own loops inside each SIFT call get the model's threads too, as in a build's workers.
    cv2.setNumThreads(model_threads())

    view_params = ViewParams()
    sift_params = SiftParams(**(OPENCV_DESCRIPTORS if args.opencv_windows else args.sift))
    models = load_models(args.psb, args.n_psb, tuple(n for n in args.ycb.split(",") if n), args.seed)
    if not models:
        raise SystemExit("no models: give --psb ROOT (PSB layout) and/or --ycb names")
    result = bench_views(models, view_params, sift_params)
    print_views_report(result)
    if args.out is not None:
        args.out.mkdir(parents=True, exist_ok=True)
        config = {"views": asdict(view_params), "sift": asdict(sift_params), "psb": str(args.psb),
                  "n_psb": args.n_psb, "ycb": args.ycb, "seed": args.seed,
                  "threads": model_threads()}
        write_result(args.out / "bench_views.json", {"config": config, **result})


if __name__ == "__main__":
    main()
