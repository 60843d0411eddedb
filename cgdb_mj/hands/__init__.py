"""Hand models behind one interface (`Hand`): the Barrett BH8-280 (the paper's hand), the hands
shipped in ``assets/hands/``, and any hand from a third-party MJCF or URDF file (`MjcfHand`).

``names()`` lists the shipped hands and ``load(name)`` makes one, so that a CLI's ``--hand NAME``
and a user's code name hands the same way.
"""

from __future__ import annotations

import importlib

from cgdb_mj.errors import CgdbInputError
from cgdb_mj.hands.barrett import BarrettHand
from cgdb_mj.hands.base import Controller, Hand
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


def load(name: str = DEFAULT) -> Hand:
    """A new instance of the shipped hand ``name`` (see ``names()``)."""
    if not isinstance(name, str) or name not in _SHIPPED:
        raise CgdbInputError(f"unknown hand {name!r}: the shipped hands are {', '.join(names())}")
    module, factory = _SHIPPED[name]
    return getattr(importlib.import_module(module), factory)()
