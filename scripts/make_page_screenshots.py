"""Screenshots of the three kinds of interactive 3D page (cgdb_mj.view3d), from the default
database, taken in headless Chromium (installed by `bash scripts/install.sh test`):

    .venv/bin/python scripts/make_page_screenshots.py [--out docs/images]

Writes OUT/page_grasps.png (the Inspire hand's stored grasps of the mug), OUT/page_plan.png (a plan
from a simulated scan of the bleach bottle, left out of matching) and OUT/page_dynamic.png (the
Barrett's best mug grasp squeezed, with its disturbance test), each beside its page in a temporary
folder. Everything is seeded: the same database gives the same pages.
"""

from __future__ import annotations

import argparse
import shutil
import subprocess
import tempfile
from pathlib import Path


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0], formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    ap.add_argument("--out", type=Path, default=Path(__file__).resolve().parents[1] / "docs" / "images")
    args = ap.parse_args(argv)
    chromium = shutil.which("chromium") or shutil.which("chromium-browser")
    if chromium is None:
        raise SystemExit("error: no Chromium (bash scripts/install.sh test installs Debian's)")

    from cgdb_mj import plan_from_scan, view3d
    from cgdb_mj.database import Database
    from cgdb_mj.demo import DEFAULT_DATABASE
    from cgdb_mj.hands import load
    from cgdb_mj.sensor import nearby_directions, simulated_scan

    db = Database(DEFAULT_DATABASE)
    name = "021_bleach_cleanser"
    scan = simulated_scan(db.object_model(name, 1.0), nearby_directions(3, 0.4, seed=4), seed=4, params=db.config.views)
    barrett = load("barrett")
    pages = {"page_grasps": view3d.grasps_view(db, "025_mug", 1.0, "inspire"),
             "page_plan": view3d.plan_view(plan_from_scan(scan, db, barrett, k=3, exclude=name), scan, hand=barrett),
             "page_dynamic": view3d.stored_view(db, "025_mug", 1.0, "barrett", dynamic="squeeze")}
    with tempfile.TemporaryDirectory() as tmp:
        for stem, page in pages.items():
            path = page.save(Path(tmp) / f"{stem}.html")
            shot = args.out / f"{stem}.png"
            subprocess.run([chromium, "--headless", "--no-sandbox", "--enable-unsafe-swiftshader", "--use-angle=swiftshader",
                            f"--user-data-dir={Path(tmp) / 'profile'}", "--window-size=900,560", "--hide-scrollbars",
                            "--virtual-time-budget=5000", f"--screenshot={shot}", path.as_uri()],
                           check=True, capture_output=True)
            print(f"{shot}: {page.title} ({len(page.html) / 1e6:.1f} MB)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
