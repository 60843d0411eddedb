"""The quick-start job: grasp a real YCB object with a hand (the Barrett by default) and print the
best grasp.

    python -m cgdb_mj [--object 025_mug] [--hand barrett] [--n 100] [--seed 0]
"""

from __future__ import annotations

import argparse
import difflib
import sys
import time

import numpy as np

from pathlib import Path

from cgdb_mj import __version__
from cgdb_mj.cli import HelpFormatter
from cgdb_mj.collections import ycb
from cgdb_mj.errors import CgdbInputError
from cgdb_mj.grasping import sample_pregrasps, static_grasp
from cgdb_mj.hands import load as load_hand
from cgdb_mj.hands import names as hand_names
from cgdb_mj.objects import ObjectModel


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m cgdb_mj", description="Grasp a YCB object with a hand.",
                                 formatter_class=HelpFormatter)
    ap.add_argument("--object", default="025_mug", help="a YCB object name")
    ap.add_argument("--hand", default="barrett", help=f"the hand: {', '.join(hand_names())}, or a hand description .toml file")
    ap.add_argument("--n", type=int, default=100, help="random pre-grasps to try")
    ap.add_argument("--seed", type=int, default=0, help="seed of the random pre-grasps")
    ap.add_argument("--version", action="version", version=f"%(prog)s {__version__}")
    args = ap.parse_args(argv)
    try:
        if args.n < 0:
            raise CgdbInputError(f"--n {args.n}: give a number of pre-grasps >= 0")
        hand = load_hand(args.hand)
        objects = ycb()
        if args.object not in objects.names():
            close = difflib.get_close_matches(args.object, objects.names(), n=3, cutoff=0.3)
            raise CgdbInputError(f"--object {args.object!r} is not a YCB object"
                                 + (f": did you mean {', '.join(close)}?" if close else ""))
        _grasp(hand, objects[args.object], args)
    except CgdbInputError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    return 0


def _grasp(hand, spec, args) -> None:
    t = time.perf_counter()
    obj = ObjectModel.from_mesh(spec.load_mesh(), args.object)
    print(f"{obj.name}: {obj.n_parts} convex parts (coacd, cached), mass {obj.mass:.3f} kg, "
          f"max radius {obj.max_radius * 1000:.1f} mm, ready in {time.perf_counter() - t:.1f} s")
    t = time.perf_counter()
    results = [static_grasp(hand, obj, T, d) for T, d in sample_pregrasps(hand, obj, args.n, args.seed)]
    dt = time.perf_counter() - t
    closures = [r for r in results if r.form_closure]
    print(f"{hand.name}: {len(results)} pre-grasps closed in {dt:.2f} s; {len(closures)} in form closure (ε > 0)")
    if not closures:
        return
    best = max(closures, key=lambda r: r.epsilon)
    np.set_printoptions(precision=4, suppress=True)
    print(f"best grasp (object frame, metres, {hand.dof_unit} for the DOFs):")
    print("  T_object_palm =\n" + "\n".join("    " + str(row) for row in best.T_object_palm))
    print("  pre-grasp DOFs " + ", ".join(f"{n}={v:.3f}" for n, v in zip(hand.dof_names, best.pregrasp_dofs)))
    print("  final DOFs     " + ", ".join(f"{n}={v:.3f}" for n, v in zip(hand.dof_names, best.dofs)))
    print(f"  contacts {best.n_contacts} on {sorted(set(best.contact_link_names))}")
    print(f"  epsilon = {best.epsilon:.4f}, GWS volume = {best.volume:.3e}")
    if hand.name == "barrett":  # the default database holds the Barrett's grasps
        show_neighbours(args.object)


DEFAULT_DATABASE = Path(__file__).resolve().parents[1] / "assets" / "cgdb_models" / "ycb.zarr"


def show_neighbours(name: str, database: Path = DEFAULT_DATABASE) -> None:
    """The object's nearest models in the default database by Cap_π around one view (eq. 1, the
    object itself left out), with the grasps the database holds for them."""
    from cgdb_mj.database import Database
    from cgdb_mj.descriptors import match

    if not (database / "zarr.json").exists():
        return
    db = Database(database)
    if name not in db.names or not db.has("grasps"):
        return
    capsets = db.capsets(np.pi)
    i = db.index(name)
    others = [j for j in range(len(db)) if j != i]
    m = match(capsets[i, 0], capsets[others], k=3)
    print(f"nearest models in the default database ({len(db)} YCB objects) to {name}'s Cap_pi around view 0:")
    for j, d, v in zip(m.models, m.distances, m.views):
        model = others[j]
        g = db.grasps(model, 1.0)
        best = f", best ε {g['epsilon'][0]:.4f}" if len(g["epsilon"]) else ""
        print(f"  {db.names[model]:28s} Jaccard distance {d:.3f} (best view {v}); {len(g['epsilon'])} stored grasps at scale 1.0{best}")


if __name__ == "__main__":
    sys.exit(main())
