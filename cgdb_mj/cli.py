"""What every command line of cgdb_mj shares: help that shows each option's default, and the
rule for an ``--out`` folder."""

from __future__ import annotations

import argparse
import os
from pathlib import Path


class HelpFormatter(argparse.ArgumentDefaultsHelpFormatter):
    """``--help`` with "(default: ...)" after every option that has a value by default; a
    required option, a flag and an option whose default is "none" say nothing more (their help
    says what leaving them out means)."""

    def _get_help_string(self, action: argparse.Action) -> str:
        text = action.help or ""
        if action.required or action.default in (None, False, argparse.SUPPRESS) or "%(default)" in text:
            return text
        return super()._get_help_string(action)


def own_out_dir(out_dir: Path, command: str, *, make: bool = True) -> Path:
    """``out_dir``, made and marked as ``python -m cgdb_mj.COMMAND``'s (``.cgdb_mj-COMMAND`` in it)
    if it is new, empty or already marked; CgdbInputError for a file, a folder that cannot be
    written, or a non-empty folder without the marker (another command's, or a user's: never
    touched). ``make`` False checks only (call it before any work, and again to make it)."""
    from cgdb_mj.errors import CgdbInputError

    out_dir = Path(out_dir)
    marker = out_dir / f".cgdb_mj-{command}"
    if out_dir.exists() and not out_dir.is_dir():
        raise CgdbInputError(f"--out {out_dir} is a file: give a folder")
    if out_dir.is_dir() and not marker.is_file() and any(out_dir.iterdir()):
        raise CgdbInputError(f"--out {out_dir} is a folder that this command did not write (no {marker.name} in it): "
                             "give a new or empty folder; nothing in it was changed")
    if not make:
        existing = next((p for p in [out_dir, *out_dir.parents] if p.exists()), None)
        if existing is None or not existing.is_dir() or not os.access(existing, os.W_OK):
            raise CgdbInputError(f"cannot write --out {out_dir}: {existing} is not a folder this user may write")
        return out_dir
    try:
        out_dir.mkdir(parents=True, exist_ok=True)
        marker.write_text(f"written by python -m cgdb_mj.{command}; delete the folder, not this file\n")
    except OSError as exc:
        raise CgdbInputError(f"cannot write --out {out_dir}: {exc.strerror or exc}") from exc
    return out_dir
