"""What a kind of hand is to the digital twin: its plant, its parameters and its sensors.

Each hand (:class:`inhand.hub.gripper.hand.Hand`) names the module of its twin in ``twin``; that
module holds a ``TWIN``, a :class:`TwinHand`. :func:`twin_hand` finds it by the hand's name, so
the twin's config, world and synthetic collect never branch on a hand's name.
"""

from __future__ import annotations

import abc
import importlib
from collections.abc import Mapping
from typing import Any, ClassVar

import numpy as np

from inhand.hub.gripper.hand import Hand, get_hand
from inhand.twin.optics import SensorModel
from inhand.twin.plant import Plant
from inhand.twin.sections import ObjectSection, SensorSection

__all__ = ["TwinError", "TwinHand", "twin_hand"]


class TwinError(ValueError):
    """The hand has no twin, or its twin module has no ``TWIN``."""


class TwinHand(abc.ABC):
    """One hand's twin. ``params``: the frozen config dataclass of its twin config table
    (``[plant.<hand>]``), which has a ``slip`` (:class:`inhand.twin.plant.SlipParams`);
    ``frames_per_class``: the paper's K frames per location class of a training set."""

    params: ClassVar[type]
    frames_per_class: ClassVar[int]

    @abc.abstractmethod
    def default_sensors(self) -> dict[str, SensorSection]:
        """The sensors of the hand's paper, for a twin config with no ``[sensors]``."""

    @abc.abstractmethod
    def check_sensors(self, sensors: Mapping[str, SensorSection], obj: ObjectSection) -> dict[str, SensorSection]:
        """The config's sensors as the plant needs them (e.g. sides filled in); ``ValueError``
        (saying what the hand carries) for sensors or an object it cannot have."""

    @abc.abstractmethod
    def build_plant(self, params: Any, obj: ObjectSection, sensors: Mapping[str, SensorSection],
                    models: Mapping[str, SensorModel], seed: int) -> Plant:
        """The plant, with the sensors' contact constants from ``models``."""

    @abc.abstractmethod
    def class_values(self, params: Any, obj: ObjectSection, classes: int) -> np.ndarray:
        """Nominal location of each class ``(classes,)`` in the hand's units."""


def twin_hand(name: str) -> tuple[Hand, TwinHand]:
    """The hand called ``name`` and its twin; :class:`TwinError` if it has none."""
    hand = get_hand(name)
    if not hand.twin:
        raise TwinError(f"the {name} has no digital twin (its Hand names no twin module)")
    twin = getattr(importlib.import_module(hand.twin), "TWIN", None)
    if not isinstance(twin, TwinHand):
        raise TwinError(f"the {name}'s twin module {hand.twin} has no TWIN (a TwinHand)")
    return hand, twin
