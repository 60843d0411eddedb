"""On-disk cache for derived data (coacd parts, renders), keyed by a content hash of the inputs.

The cache lives in a user cache directory (``$CGDB_MJ_CACHE`` or ``~/.cache/cgdb_mj``), never
inside the data it was derived from.
"""

from __future__ import annotations

import hashlib
import os
import threading
import zipfile
from pathlib import Path

import numpy as np


def cache_dir() -> Path:
    """The cache root: ``$CGDB_MJ_CACHE`` if set (and not empty), else ``$XDG_CACHE_HOME/cgdb_mj`` or
    ``~/.cache/cgdb_mj``."""
    root = os.environ.get("CGDB_MJ_CACHE")
    if not root:
        base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
        root = os.path.join(base, "cgdb_mj")
    return Path(root)


def content_key(*parts: object) -> str:
    """A sha256 hex digest over numpy arrays (dtype, shape and bytes) and the repr of other values."""
    h = hashlib.sha256()
    for p in parts:
        if isinstance(p, np.ndarray):
            a = np.ascontiguousarray(p)
            h.update(str(a.dtype).encode())
            h.update(str(a.shape).encode())
            h.update(a.tobytes())
        else:
            h.update(repr(p).encode())
        h.update(b"\0")
    return h.hexdigest()


def load_arrays(kind: str, key: str) -> dict[str, np.ndarray] | None:
    """The arrays stored under ``kind/key``, read-only, or None when absent or unreadable."""
    path = cache_dir() / kind / f"{key}.npz"
    try:
        with np.load(path) as z:
            out = {k: z[k] for k in z.files}
    except (OSError, ValueError, EOFError, zipfile.BadZipFile):  # a damaged entry is a miss
        return None
    for a in out.values():
        a.setflags(write=False)
    return out


def store_arrays(kind: str, key: str, arrays: dict[str, np.ndarray]) -> None:
    """Store arrays under ``kind/key`` atomically (write to a temp file, then rename)."""
    save_npz_atomic(cache_dir() / kind / f"{key}.npz", arrays)


def save_npz_atomic(path: Path, arrays: dict[str, np.ndarray]) -> None:
    """``np.savez`` to ``path`` (its folder made if need be) through a temporary file renamed over
    it, so that a reader, or a kill, never sees half a file; safe from several processes and
    threads at once (each writes its own temporary file)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f"{path.stem}.{os.getpid()}.{threading.get_ident()}.tmp.npz")
    np.savez(tmp, **arrays)
    os.replace(tmp, path)
