"""What produced a result: the versions of Python and of the libraries that decide its content,
and the git commit of the source checkout the package runs from, when it runs from one."""

from __future__ import annotations

import json
import subprocess
import sys
from collections.abc import Callable, Sequence
from importlib import metadata
from pathlib import Path

DISTRIBUTIONS = ("cgdb_mj", "numpy", "scipy", "trimesh", "coacd", "mujoco", "opencv-python-headless",
                 "scikit-learn", "kiss-icp", "zarr")


def versions() -> dict:
    """``python``, each of DISTRIBUTIONS (None where not installed) and ``cgdb_mj_commit``
    (`source_commit`)."""
    out: dict = {"python": sys.version.split()[0]}
    for dist in DISTRIBUTIONS:
        try:
            out[dist] = metadata.version(dist)
        except metadata.PackageNotFoundError:
            out[dist] = None
    out["cgdb_mj_commit"] = source_commit()
    return out


# What a result depends on in a checkout (git pathspecs): a change here makes its commit "+dirty".
SOURCE_PATHS = ("cgdb_mj", "benchmarks", ":(exclude)benchmarks/results", "assets", "pyproject.toml")


def source_commit(root: str | Path | None = None) -> str | None:
    """The commit of the git checkout at ``root`` (default: the one holding this package), with
    ``+dirty`` when what a result depends on differs from it: the package, the benchmark scripts
    (not their results), the assets (hand models, the default store) or ``pyproject.toml``,
    edited or added and not committed; None for an installed copy or where git cannot tell."""
    root = Path(__file__).resolve().parents[1] if root is None else Path(root)
    if not (root / ".git").exists():
        return None
    try:
        head = subprocess.run(["git", "-C", str(root), "rev-parse", "HEAD"],
                              capture_output=True, text=True, timeout=10, check=True).stdout.strip()
        # A new script not yet added makes a result as uncommitted as an edited one; ignored files
        # (caches, bytecode) are not the source.
        dirty = subprocess.run(["git", "-C", str(root), "status", "--porcelain", "--untracked-files=all",
                                "--", *SOURCE_PATHS],
                               capture_output=True, text=True, timeout=10, check=True).stdout
    except (OSError, subprocess.SubprocessError):
        return None
    return head + ("+dirty" if dirty.strip() else "")


def stamp(command: Sequence[str] | None = None) -> dict:
    """What a result file says made it: ``command`` (default: this process's, ``python`` and
    its arguments) and `versions` (the commit among them)."""
    return {"command": list(command) if command is not None else ["python", *sys.argv], **versions()}


def write_result(path: str | Path, result: dict, *, command: Sequence[str] | None = None,
                 default: Callable | None = None) -> None:
    """Write a benchmark's ``result`` as JSON to ``path`` with its `stamp` under ``provenance``,
    so that a committed figure names the command line and the commit that made it; the folder
    is made if missing."""
    text = json.dumps({**result, "provenance": stamp(command)}, indent=1, default=default)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(text + "\n")
