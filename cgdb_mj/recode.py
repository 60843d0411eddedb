"""Another codebook for a built store: the same objects, views and grasps with new words and bags.

The codebook decides only which models a scan finds (paper §II-C); the objects, their views' SIFT
features and the grasps do not depend on it. Comparing codebooks on a large store by building it
twice would repeat hours of grasp planning, so ``recode`` copies a store and rewrites only its
codebook step (words, every view's bag of words, the CapSets) with another size, method or
descriptor space. The copy records the new settings in its configuration, so a build resumed on it
accepts them, and its provenance names the store it came from and the command that recoded it.

``python -m cgdb_mj.recode STORE --out NEW --words 8000 --codebook-method kmeans``
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import sys
from collections.abc import Iterable, Sequence
from dataclasses import replace
from pathlib import Path

import zarr

from cgdb_mj.database import Database
from cgdb_mj.errors import CgdbInputError

CODEBOOK_GROUPS = ("codebook", "bags", "caps")
"""The store groups the codebook step writes."""


def recode(store: str | Path, out: str | Path, *, n_words: int | None = None, method: str | None = None,
           descriptor: str | None = None, command: Sequence[str] | None = None) -> Path:
    """Copy the store ``store`` to ``out`` with a new codebook (settings left None keep the
    store's). ``store`` needs its views step; ``out`` must not exist, nor a build folder of that
    name. Returns ``out``. The copy is made beside ``out`` and moved there once whole, so a
    failure or a kill never leaves a store at ``out``."""
    from cgdb_mj.build import _build_codebook, provenance, work_dir

    src, dst = Path(store), Path(out)
    db = Database(src)  # names a missing or damaged store
    if not db.has("views"):
        raise CgdbInputError(f"{src} has no views step: a codebook needs the views' SIFT features")
    if dst.exists():
        raise CgdbInputError(f"{dst} exists: recode writes a new store and never overwrites one")
    if dst.resolve().is_relative_to(src.resolve()):
        raise CgdbInputError(f"{dst} is inside {src}: give a path outside the store, which is left as it is")
    if work_dir(dst).exists():
        # A build resumed on the copy would take that folder's staged results as its own.
        raise CgdbInputError(f"{work_dir(dst)} exists (an earlier build's work folder): move it or choose another --out")
    config = db.config
    new = replace(config, n_words=config.n_words if n_words is None else n_words,
                  codebook_method=method or config.codebook_method,
                  codebook_descriptor=descriptor or config.codebook_descriptor)  # validated here
    tmp = dst.with_name(dst.name + ".recode-tmp")
    shutil.rmtree(tmp, ignore_errors=True)  # what a killed recode left
    try:
        shutil.copytree(src, tmp)
        root = zarr.open_group(str(tmp), mode="r+")
        # Not a codebook store until the new one is written: opening it must not look for the old.
        root.attrs["steps"] = {k: v for k, v in root.attrs["steps"].items() if k != "codebook"}
        for name in CODEBOOK_GROUPS:
            if name in root:
                del root[name]
        _build_codebook(root, Database(tmp), new)
        root.attrs["config"] = new.to_dict()
        root.attrs["steps"] = {**root.attrs["steps"],
                               "codebook": {"complete": True, "words": int(root["codebook/words"].shape[0])}}
        root.attrs["provenance"] = {**root.attrs.get("provenance", {}),
                                    "codebook": {**provenance(command, None), "recoded_from": str(src.resolve())}}
        os.replace(tmp, dst)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return dst


def main(argv: Iterable[str] | None = None) -> int:
    """``python -m cgdb_mj.recode STORE --out NEW ...``: 0 and a JSON line on success, 2 and one
    ``error:`` line otherwise."""
    from cgdb_mj import __version__
    from cgdb_mj.cli import HelpFormatter

    ap = argparse.ArgumentParser(prog="python -m cgdb_mj.recode", description=__doc__.splitlines()[0],
                                 formatter_class=HelpFormatter)
    ap.add_argument("store", help="the built store (STORE.zarr), left as it is")
    ap.add_argument("--out", required=True, help="the new store's directory (must not exist)")
    ap.add_argument("--words", type=int, default=None, help="codebook size (default: the store's)")
    ap.add_argument("--codebook-method", default=None, choices=("affinity_propagation", "kmeans"),
                    help="the paper's sparse affinity propagation, or MiniBatchKMeans (default: the store's)")
    ap.add_argument("--descriptor", default=None, choices=("rootsift", "sift"),
                    help="descriptor space of the words (default: the store's)")
    ap.add_argument("--version", action="version", version=f"%(prog)s {__version__}")
    raw = list(argv) if argv is not None else sys.argv[1:]
    args = ap.parse_args(raw)
    try:
        path = recode(args.store, args.out, n_words=args.words, method=args.codebook_method,
                      descriptor=args.descriptor, command=["python -m cgdb_mj.recode", *raw])
    except CgdbInputError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    except OSError as exc:  # disk full, no permission: the copy is removed, the source untouched
        print(f"error: cannot write {args.out}: {exc}", file=sys.stderr)
        return 2
    root = zarr.open_group(str(path), mode="r")
    print(json.dumps({"store": str(path), "codebook": root.attrs["steps"]["codebook"],
                      "config": {k: root.attrs["config"][k] for k in ("n_words", "codebook_method", "codebook_descriptor")}}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
