"""What a kind of hand is to the hub, and the table of the hands there are.

A :class:`Hand` says everything about one kind of hand that the rest of the software would
otherwise branch on: its servo roles and their defaults, its own table of the gripper config
(``[m2]``, ``[gr2]``, ...), its class map (motor steps -> location classes, the ``[classes]``
table of a calibration), its driver (the plans it moves by), the units and name of its label,
the regions its accuracy is reported over, the class it grasps at, and the module of its digital
twin (named by string, so that no hub process imports the twin).

The table: :func:`get_hand` finds a hand by name, loading on first use

- the built-in hands (:data:`BUILTIN`: the M2 and the GR2, one module each in this package);
- hands installed by other distributions under the entry-point group ``inhand.hands`` (the
  entry point names a module that registers its hand, or a :class:`Hand` instance);
- hands registered in the running process with :func:`register_hand`.

``docs/extending.md`` shows a new hand end to end; ``tests/hub/test_hand_family.py`` defines
a one-servo hand in the tests alone and drives it on the twin's emulated bus.
"""

from __future__ import annotations

import abc
import importlib
import logging
import threading
from collections.abc import Callable, Mapping
from importlib import metadata
from typing import Any, ClassVar

from inhand.hub.gripper.settings import ClassMap, MotionConfig, ServoConfig

log = logging.getLogger(__name__)

__all__ = ["BUILTIN", "ENTRY_POINTS", "Hand", "UnknownHandError", "get_hand", "hand_names", "register_hand"]

#: The hands that come with inhand: name -> the module whose ``HAND`` is the hand.
BUILTIN: Mapping[str, str] = {"m2": "inhand.hub.hands.m2", "gr2": "inhand.hub.hands.gr2"}
#: The entry-point group other distributions register hands under.
ENTRY_POINTS = "inhand.hands"


class UnknownHandError(ValueError):
    """No hand of that name is registered (the message lists those that are)."""


class Hand(abc.ABC):
    """One kind of hand. Subclass it, fill in the class attributes, implement :meth:`class_map`
    and register an instance (:func:`register_hand`).

    ``name``: the value of ``hand`` in the configs (a short lowercase name). ``roles``: the
    servos in OpenHand servo-index order. ``default_servos``: ``[servos.<role>]`` when a
    config gives none. ``params``: the frozen config dataclass of the hand's own table of the
    gripper config (``[<name>]``). ``classes``: its :class:`ClassMap` subclass. ``driver``:
    its :class:`inhand.hub.gripper.driver.ServoGripper` subclass. ``units`` and ``label``: what
    its location classes measure. ``regions``: named label ranges to report accuracy over (the
    papers' regions; empty: none). ``twin``: the module of its digital twin
    (:class:`inhand.twin.hand.TwinHand`), "" if it has none.
    """

    name: ClassVar[str]
    roles: ClassVar[tuple[str, ...]]
    default_servos: ClassVar[Mapping[str, ServoConfig]]
    params: ClassVar[type]
    classes: ClassVar[type[ClassMap]]
    # Typed loosely: the driver module imports the gripper package, which looks hands up here.
    driver: ClassVar[type]
    units: ClassVar[str]
    label: ClassVar[str]
    regions: ClassVar[Mapping[str, tuple[float, float]]] = {}
    twin: ClassVar[str] = ""

    @abc.abstractmethod
    def class_map(self, params: Any, n_classes: int) -> ClassMap:
        """The class map a config's own table gives (used when nothing was calibrated)."""

    def check_params(self, params: Any, motion: MotionConfig) -> None:
        """Raise ``ValueError`` (saying what to change) if the hand's table cannot work with
        ``motion`` (e.g. more classes than the servos' range holds). None by default."""
        return None

    def check_classes(self, classes: ClassMap) -> None:
        """Raise ``ValueError`` if a calibration's class map cannot be driven. None by default."""
        return None

    def grasp_class(self, n_classes: int) -> int:
        """The location class the hand is at right after a grasp (manipulation starts there)."""
        return 0

    def measure(self, gripper: Any, read_pose: Callable[[], float | None], **options: Any,
                ) -> tuple[ClassMap, dict[str, Any]]:
        """Find this hand's class map on the hand (``inhand-hub gripper measure``): move the
        grasped object with ``gripper`` (hard limits: the servos' own), read its pose with
        ``read_pose`` (label units, None: unreadable); return the class map and a report.
        :func:`inhand.hub.gripper.measure.measure` calls it. Not every hand has one."""
        raise NotImplementedError(f"the {self.name} has no measure step: set its class map in the gripper "
                                  "config by hand")


_lock = threading.Lock()
_hands: dict[str, Hand] = {}
_discovered = False


def register_hand(hand: Hand, *, replace: bool = False) -> Hand:
    """Add ``hand`` to the table; a second hand of the same name is an error unless
    ``replace``. Returns the hand (so a module can write ``HAND = register_hand(MyHand())``)."""
    if not isinstance(hand, Hand):
        raise TypeError(f"register_hand takes a Hand instance, got {type(hand).__name__}")
    for attr in ("name", "roles", "default_servos", "params", "classes", "driver", "units", "label"):
        if not hasattr(hand, attr):
            raise TypeError(f"hand {type(hand).__name__} has no {attr!r}")
    if not hand.roles or len(set(hand.roles)) != len(hand.roles):
        raise ValueError(f"hand {hand.name!r}: roles must be distinct and at least one, got {hand.roles}")
    if set(hand.default_servos) != set(hand.roles):
        raise ValueError(f"hand {hand.name!r}: default_servos must name exactly the roles {list(hand.roles)}")
    with _lock:
        old = _hands.get(hand.name)
        if old is not None and old is not hand and not replace:
            raise ValueError(f"a hand named {hand.name!r} is registered already ({type(old).__name__})")
        _hands[hand.name] = hand
    return hand


def _discover() -> None:
    """Import the entry points of group ``inhand.hands`` once (a broken plug-in is logged,
    not fatal: the other hands still work)."""
    global _discovered
    with _lock:
        if _discovered:
            return
        _discovered = True
    for ep in metadata.entry_points(group=ENTRY_POINTS):
        try:
            obj = ep.load()
        except Exception as exc:  # a third party's module: any error is theirs, not ours
            log.warning("hand plug-in %s (%s) failed to load: %s", ep.name, ep.value, exc)
            continue
        if isinstance(obj, Hand):
            register_hand(obj, replace=True)


def get_hand(name: str) -> Hand:
    """The hand called ``name``; :class:`UnknownHandError` lists the known ones."""
    with _lock:
        hand = _hands.get(name)
    if hand is not None:
        return hand
    if name in BUILTIN:
        importlib.import_module(BUILTIN[name])  # registers it
    else:
        _discover()
    with _lock:
        hand = _hands.get(name)
    if hand is None:
        raise UnknownHandError(
            f"no hand called {name!r} (known: {', '.join(hand_names())}); a new hand registers "
            "itself with inhand.hub.gripper.hand.register_hand (docs/extending.md)")
    return hand


def hand_names() -> list[str]:
    """The names of the hands known so far: built-in, plug-ins and registered, sorted."""
    _discover()
    with _lock:
        return sorted(set(BUILTIN) | set(_hands))
