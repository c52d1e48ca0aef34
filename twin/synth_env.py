"""Online manipulation on the twin in one process: the loop's environment over :class:`TwinSynth`.

The fast path for studying the active loop: the same physics (slip, backlash, the rolling
friction's shear) and the same edge software on every frame as :mod:`inhand.twin.synth`, on its
simulated clock, without Zenoh, processes or the servo bus. What it leaves out is what the
over-Zenoh runs add: the gripper driver's motion profile and timing. Use it to compare filters
and protocols quickly; report online figures from the real path (``inhand-hub demo``,
``inhand-hub experiment``).

Positions are class indices on the plant's range route (``plant.range_positions``); a move
walks the route class by class, as the gripper's steps do.
"""

from __future__ import annotations

import numpy as np

from inhand.twin.synth import TwinSynth

__all__ = ["SynthEnvironment"]


class SynthEnvironment:
    """:class:`inhand.hub.manipulation.loop.Environment` on a :class:`TwinSynth` session.

    Grasps afresh (open, grasp: a new placement error) and walks from the grasp to class
    ``start``; or, given ``holding`` (the class where a previous run on this session left the
    object, its :meth:`position`), keeps that grasp and walks from there to ``start`` (the
    successive runs of :data:`inhand.experiments.rig.OnlineGrasp`). :meth:`observe` returns K =
    ``frames`` frames of deflections (K, F) px after the move settled; :meth:`true_location`
    the plant's true pose (label units).
    """

    def __init__(self, synth: TwinSynth, frames: int, start: int, holding: int | None = None) -> None:
        self.synth = synth
        self.route = synth.plant.range_positions(synth.plan.classes)
        if not 0 <= start < len(self.route):
            raise ValueError(f"start class {start} is outside 0..{len(self.route) - 1}")
        if frames < 1:
            raise ValueError(f"frames must be >= 1, got {frames}")
        self.frames = frames
        self.reference = np.concatenate([synth.references[n] for n in synth.names])
        if holding is None:
            synth.go(synth.plant.open_positions())
            synth.go(synth.plant.grasp_positions())
            # where the hand is after a grasp (the M2 at class 0, the GR2 in the centre)
            self._cls = synth.hand_spec.grasp_class(len(self.route))
        elif not 0 <= holding < len(self.route):
            raise ValueError(f"holding class {holding} is outside 0..{len(self.route) - 1}")
        else:
            self._cls = int(holding)
        self._walk(start)
        self.moves = 0

    def _walk(self, to: int) -> None:
        step = 1 if to > self._cls else -1
        while self._cls != to:
            self._cls += step
            self.synth.go(self.route[self._cls])
        self.synth.tick(self.synth.plan.settle_s)

    def observe(self) -> np.ndarray:
        pos = self.route[self._cls]
        pins = [self.synth.frame(pos)[1] for _ in range(self.frames)]
        return (np.asarray(pins, np.float64) - self.reference[None]).reshape(self.frames, -1)

    def move(self, steps: int) -> None:
        to = self._cls + int(steps)
        if not 0 <= to < len(self.route):
            raise ValueError(f"a move of {steps} from class {self._cls} leaves the range 0..{len(self.route) - 1}")
        self._walk(to)
        self.moves += 1

    def position(self) -> int:
        return self._cls

    def true_location(self) -> float:
        return float(self.synth.plant.state().pose)
