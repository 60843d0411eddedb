"""Array by array, how two stores differ (a rebuild against the store it replaces): arrays only
in one, identical ones, and for the others the share of rows that differ beyond a relative 1e-9.
Run:

    python benchmarks/compare_stores.py OLD.zarr NEW.zarr
"""

from __future__ import annotations

import argparse

import numpy as np
import zarr

from cgdb_mj.integrity import walk


def arrays(path: str) -> dict[str, zarr.Array]:
    return {name: m for name, m in walk(zarr.open_group(path, mode="r")) if isinstance(m, zarr.Array)}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("old")
    ap.add_argument("new")
    args = ap.parse_args()
    a, b = arrays(args.old), arrays(args.new)
    print("only in", args.old, sorted(set(a) - set(b)))
    print("only in", args.new, sorted(set(b) - set(a)))
    same = 0
    for name in sorted(set(a) & set(b)):
        x, y = a[name][...], b[name][...]
        if x.shape == y.shape and np.array_equal(x, y, equal_nan=x.dtype.kind == "f"):
            same += 1
            continue
        if x.shape != y.shape:
            print(f"{name}: shape {x.shape} against {y.shape}")
        elif x.dtype.kind in "fiub":
            xf, yf = x.astype(float).reshape(len(x), -1), y.astype(float).reshape(len(y), -1)
            rows = (np.abs(xf - yf) > 1e-9 * np.maximum(np.abs(xf), 1e-12)).any(axis=1)
            print(f"{name}: {rows.sum()} of {len(rows)} rows differ beyond 1e-9 (max |Δ| {np.abs(xf - yf).max():.3g})")
        else:
            print(f"{name}: {int((x != y).sum())} of {x.size} values differ")
    print(f"{same} of {len(set(a) & set(b))} common arrays identical")


if __name__ == "__main__":
    main()
