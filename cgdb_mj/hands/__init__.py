"""Hand models behind one interface (`Hand`): the Barrett BH8-280 (the paper's hand), the hands
shipped in ``assets/hands/``, and any hand from a third-party MJCF or URDF file (`MjcfHand`).

``names()`` lists the shipped hands and ``load(name)`` makes one, so that a CLI's ``--hand NAME``
and a user's code name hands the same way. ``load("path/to/hand.toml")`` makes a lab's own hand
from its file and a short description (`cgdb_mj.hands.files`), and every ``--hand`` takes that path.
"""

from __future__ import annotations

import importlib
from pathlib import Path

from cgdb_mj.errors import CgdbInputError
from cgdb_mj.hands.barrett import BarrettHand
from cgdb_mj.hands.base import Controller, Hand
from cgdb_mj.hands.files import is_description, read_description
from cgdb_mj.hands.mjcf import DofSpec, HandDescription, MjcfHand, MotorSpec

__all__ = ["BarrettHand", "Controller", "DofSpec", "Hand", "HandDescription", "MjcfHand", "MotorSpec",
           "load", "names"]

DEFAULT = "barrett"
# name -> (module, factory): imported when loaded, so listing the hands reads no file.
_SHIPPED = {
    "barrett": ("cgdb_mj.hands.barrett", "BarrettHand"),
    "panda": ("cgdb_mj.hands.panda", "panda_hand"),
    "inspire": ("cgdb_mj.hands.inspire", "inspire_hand"),
}


def names() -> tuple[str, ...]:
    """The shipped hands' names, the default (the Barrett) first."""
    return tuple(_SHIPPED)


def load(name: str | Path = DEFAULT) -> Hand:
    """A new instance of the shipped hand ``name`` (see ``names()``), or of the hand a description
    file ``name`` (a path ending in .toml, `cgdb_mj.hands.files`) describes; a description may not
    take a shipped hand's name (the store keeps grasps by name)."""
    if isinstance(name, (str, Path)) and is_description(name):
        description = read_description(name)
        if description.name in _SHIPPED:
            raise CgdbInputError(f"hand description {name}: its name {description.name!r} is a shipped hand's; "
                                 "give it a name of its own")
        return MjcfHand(description)
    if not isinstance(name, str) or name not in _SHIPPED:
        raise CgdbInputError(f"unknown hand {name!r}: the shipped hands are {', '.join(names())}, "
                             "or give a hand description file (.toml)")
    module, factory = _SHIPPED[name]
    return getattr(importlib.import_module(module), factory)()
