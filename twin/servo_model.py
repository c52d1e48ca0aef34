"""One emulated MX-28: its control table memory, its mechanical state and its motion.

The servo half of :mod:`inhand.twin.servo_emulator` (which speaks the bus protocol around it).
Positions in encoder ticks in the servo's internal frame (Protocol 2.0: without the Homing
Offset), velocities in ticks/s, loads as signed fractions of full torque (+ toward increasing
position). Motion, one tick at a time: Present Position moves toward Goal Position at the
Profile Velocity (2.0; 0 = Velocity Limit) or Moving Speed (1.0; 0 = no-load speed), capped
by the no-load speed times the Goal PWM fraction (2.0); velocity, PWM (2.0) and wheel (1.0)
modes too. Against a world ``load(position)`` the servo stops where the load reaches its
torque limit, and is back-driven where the load already exceeds it.
"""

from __future__ import annotations

import math
from collections.abc import Callable

from inhand.hub.dynamixel.control_table import NO_LOAD_SPEED_RPM, TICKS_PER_REV, ControlTable
from inhand.hub.dynamixel.errors import (
    P1_ANGLE,
    P1_CHECKSUM,
    P1_INSTRUCTION,
    P1_RANGE,
    P2_ACCESS,
    P2_ALERT,
    P2_CRC,
    P2_DATA_LENGTH,
    P2_DATA_LIMIT,
    P2_DATA_RANGE,
    P2_INSTRUCTION,
    P2_RESULT_FAIL,
    p1_bits_from_hardware,
)

__all__ = ["P2_MODES", "EmulatedServo", "commanded_step", "constrained", "move"]

# Speed units: ticks per second per register unit.
P2_VEL_UNIT = 0.229 * TICKS_PER_REV / 60.0
P1_VEL_UNIT = 0.114 * TICKS_PER_REV / 60.0
NO_LOAD_TICKS_S = NO_LOAD_SPEED_RPM * TICKS_PER_REV / 60.0
P2_PWM_FULL = 885
P1_TORQUE_FULL = 1023
P2_MODES = (1, 3, 4, 16)
MAX_TORQUE_FRACTION = 1.0 - 1e-6

# Refusal kind -> (Protocol 2.0 result code, Protocol 1.0 error bit).
REFUSAL = {
    "fail": (P2_RESULT_FAIL, P1_RANGE),
    "instruction": (P2_INSTRUCTION, P1_INSTRUCTION),
    "crc": (P2_CRC, P1_CHECKSUM),
    "range": (P2_DATA_RANGE, P1_RANGE),
    "length": (P2_DATA_LENGTH, P1_RANGE),
    "limit": (P2_DATA_LIMIT, P1_ANGLE),
    "access": (P2_ACCESS, P1_RANGE),
}


class EmulatedServo:
    """One emulated MX-28: its control table memory and its mechanical state."""

    def __init__(self, table: ControlTable, servo_id: int, baud_value: int, rdt: int, position: int):
        self.table = table
        self._regs = {r.name: r for r in table}  # exact names: no normalising on the hot path
        self.mem = table.initial_memory()
        self.pos = float(position)  # ticks, internal frame (2.0: without Homing Offset)
        self.vel = 0.0  # ticks/s during the last tick
        self.load = 0.0  # fraction of full torque exerted, + toward increasing position
        self.cmd_vel = 0.0
        self.registered: tuple[int, bytes] | None = None
        self.condition = 0  # injected hardware condition (Hardware Error Status bits)
        self.shutdown = False
        self.pinned_s = 0.0
        self.silent = False
        self.corrupt = False
        self.late_s: float | None = None
        self.booting_until = 0.0
        self.packets = 0
        self.set("ID", servo_id)
        self.set("Baud Rate", baud_value)
        self.set("Return Delay Time", rdt)
        self.power_on()

    @property
    def id(self) -> int:
        return self.get("ID")

    def get(self, name: str) -> int:
        r = self._regs[name]
        return r.decode(int.from_bytes(self.mem[r.address:r.end], "little"))

    def set(self, name: str, value: int) -> None:
        r = self._regs[name]
        self.mem[r.address:r.end] = r.to_bytes(value)

    def power_on(self) -> None:
        """RAM back to its initial values, goal where the shaft is (power-on or REBOOT)."""
        fresh = self.table.initial_memory()
        for r in self.table:
            if r.area == "RAM":
                self.mem[r.address:r.end] = fresh[r.address:r.end]
        p = self.present_position()
        self.set("Goal Position", max(0, min(4095, p)) if self.table.protocol == 1 else p)
        self.registered = None
        self.shutdown = False
        self.pinned_s = 0.0
        self.vel = self.load = self.cmd_vel = 0.0
        if self.table.protocol == 2:
            self.set("Hardware Error Status", self.condition)
            self.shutdown = bool(self.condition & self.get("Shutdown"))
        elif self.condition:
            self.shutdown = bool(p1_bits_from_hardware(self.condition) & self.get("Shutdown"))
            if self.shutdown:
                self.set("Torque Limit", 0)
        self.publish()

    def offset(self) -> int:
        return self.get("Homing Offset") if self.table.protocol == 2 else 0

    def present_position(self) -> int:
        p = round(self.pos) + self.offset()
        return p % TICKS_PER_REV if self.table.protocol == 1 else p

    def torque_on(self) -> bool:
        return self.get("Torque Enable") == 1

    def torque_fraction(self) -> float:
        if self.table.protocol == 2:
            return min(abs(self.get("Goal PWM")), self.get("PWM Limit")) / P2_PWM_FULL
        return min(self.get("Torque Limit"), self.get("Max Torque")) / P1_TORQUE_FULL

    def wheel_mode(self) -> bool:
        return self.table.protocol == 1 and self.get("CW Angle Limit") == 0 == self.get("CCW Angle Limit")

    def hardware_bits(self) -> int:
        """What the status error byte says about the servo's condition."""
        if self.table.protocol == 2:
            return P2_ALERT if self.get("Hardware Error Status") else 0
        return p1_bits_from_hardware(self.condition)

    def error_byte(self, refusal: str | None) -> int:
        code = REFUSAL[refusal][0 if self.table.protocol == 2 else 1] if refusal else 0
        return code | self.hardware_bits()

    def raise_condition(self, bits: int) -> None:
        self.condition |= bits
        if self.table.protocol == 2:
            self.set("Hardware Error Status", self.get("Hardware Error Status") | bits)
            if bits & self.get("Shutdown"):
                self.shutdown = True
                self.set("Torque Enable", 0)
        elif p1_bits_from_hardware(bits) & self.get("Shutdown"):
            self.shutdown = True
            self.set("Torque Limit", 0)

    def publish(self) -> None:
        """Mechanical state -> the Present ... registers."""
        p2 = self.table.protocol == 2
        self.set("Present Position", self.present_position())
        if p2:
            self.set("Present Velocity", iclamp(self.vel / P2_VEL_UNIT, 2**31 - 1))
            self.set("Present Load", iclamp(self.load * 1000, 1000))
            pwm = clamp(self.load + self.vel / NO_LOAD_TICKS_S, -1.0, 1.0)
            self.set("Present PWM", round(pwm * P2_PWM_FULL))
            moving = abs(self.vel / P2_VEL_UNIT) > self.get("Moving Threshold")
            self.set("Moving", int(moving))
            in_pos = abs(self.get("Goal Position") - self.present_position()) <= 1
            self.set("Moving Status", int(in_pos) | (2 if moving else 0))
            self.set("Velocity Trajectory", iclamp(self.cmd_vel / P2_VEL_UNIT, 2**31 - 1))
            self.set("Position Trajectory", self.present_position())
        else:
            self.set("Present Speed", iclamp(self.vel / P1_VEL_UNIT, 1023))
            self.set("Present Load", iclamp(self.load * 1000, 1023))
            self.set("Moving", int(abs(self.vel) > 0.5 * P1_VEL_UNIT))


def clamp(x: float, lo: float, hi: float) -> float:
    return lo if x < lo else hi if x > hi else x


def iclamp(x: float, bound: int) -> int:
    """``x`` rounded and clamped to ``-bound..bound``."""
    return max(-bound, min(bound, round(x)))


def commanded_step(s: EmulatedServo, dt: float) -> float:
    """The step (ticks) the servo's controller wants this tick, ignoring the world."""
    p2 = s.table.protocol == 2
    frac = s.torque_fraction()
    if p2:
        mode = s.get("Operating Mode")
        vlimit = s.get("Velocity Limit") * P2_VEL_UNIT
        cap = min(vlimit, NO_LOAD_TICKS_S * frac)
        if mode == 1:
            return clamp(s.get("Goal Velocity") * P2_VEL_UNIT, -cap, cap) * dt
        if mode == 16:
            return s.get("Goal PWM") / P2_PWM_FULL * NO_LOAD_TICKS_S * dt
        profile = s.get("Profile Velocity") * P2_VEL_UNIT
        speed = min(profile, cap) if profile > 0 else cap
    else:
        if s.wheel_mode():
            return clamp(s.get("Moving Speed") * P1_VEL_UNIT, -NO_LOAD_TICKS_S, NO_LOAD_TICKS_S) * dt
        ms = s.get("Moving Speed")
        speed = min(ms * P1_VEL_UNIT, NO_LOAD_TICKS_S) if ms > 0 else NO_LOAD_TICKS_S
    error = s.get("Goal Position") - s.offset() - s.pos
    return clamp(error, -speed * dt, speed * dt)


def move(s: EmulatedServo, dt: float, load: Callable[[float], float] | None) -> None:
    """Advance ``s`` by one tick of ``dt`` s against the world's ``load`` (None: no world):
    position, velocity, the load exerted and how long it has been pinned at its limit."""
    before = s.pos
    # never quite full torque: a world that clamps its load at 1.0 still stops the servo
    limit = min(s.torque_fraction(), MAX_TORQUE_FRACTION) if s.torque_on() else 0.0
    step = commanded_step(s, dt) if limit > 0 else 0.0
    s.cmd_vel = step / dt
    if load is None:
        s.pos += step
        s.load = 0.0
    else:
        s.pos, s.load = constrained(s, step, limit, NO_LOAD_TICKS_S * dt, load)
    s.vel = (s.pos - before) / dt
    pinned = limit > 0 and abs(s.load) >= limit - 1e-9  # blocked or back-driven at its limit
    s.pinned_s = s.pinned_s + dt if pinned else 0.0


def constrained(s: EmulatedServo, step: float, limit: float, backdrive: float,
                load: Callable[[float], float]) -> tuple[float, float]:
    """Move by ``step`` unless the world's load exceeds ``limit``; returns (position, load).

    ``load(position)``: the world's signed load fraction at an internal position (ticks).
    """
    p = s.pos
    target = p + step
    at_target = load(target)
    if abs(at_target) <= limit:
        return target, at_target
    here = load(p) if step else at_target
    if abs(here) <= limit:
        # stop where the load reaches the limit, pushing at the limit
        f = _crossing(lambda x: abs(load(p + x * step)) - limit, abs(here) - limit, abs(at_target) - limit)
        return p + f * step, math.copysign(limit, at_target)
    # beyond the limit already: the world back-drives the servo toward where it can hold
    back = -math.copysign(backdrive, here)
    beyond = abs(load(p + back)) - limit
    if beyond > 0:
        return p + back, math.copysign(limit, here)
    f = _crossing(lambda x: abs(load(p + x * back)) - limit, abs(here) - limit, beyond)
    return p + f * back, math.copysign(limit, here)


#: How closely (fraction of the tick's step) :func:`_crossing` finds where the load meets the
#: limit: 2^-12 of a step of at most ~4 ticks, far below the 1-tick resolution of a position.
_CROSSING_TOL = 2.0 ** -12


def _crossing(excess: Callable[[float], float], at0: float, at1: float) -> float:
    """Where ``excess(x)`` (load beyond the limit; <= 0 holds) crosses 0 over x in [0, 1],
    given its values ``at0`` and ``at1`` at the ends, which have opposite signs.

    Regula falsi with the Illinois modification: a pinned servo calls this every tick, and the
    worlds' loads are linear or smooth in position, so it lands on the crossing in one or two
    evaluations where bisection needs twelve (which, at 1 kHz, starved the bus's replies on a
    loaded machine). It falls back to bisection steps when the interpolation stalls, so a
    kinked load still converges within the tolerance. Returns the end of the final bracket on
    the holding side: the largest x that holds when it holds at 0, else the smallest.
    """
    lo, hi, f_lo, f_hi = 0.0, 1.0, at0, at1
    holds_below = at0 <= 0.0
    side = 0
    for _ in range(40):
        if hi - lo <= _CROSSING_TOL:
            break
        x = (lo * f_hi - hi * f_lo) / (f_hi - f_lo) if f_hi != f_lo else 0.5 * (lo + hi)
        if not lo < x < hi:
            x = 0.5 * (lo + hi)
        fx = excess(x)
        if fx == 0.0 or abs(fx) <= 1e-12:
            return x
        if (fx <= 0.0) == holds_below:  # x is on the same side as 0
            lo, f_lo = x, fx
            if side == -1:
                f_hi *= 0.5  # Illinois: the other end has stayed twice; pull it in
            side = -1
        else:
            hi, f_hi = x, fx
            if side == 1:
                f_lo *= 0.5
            side = 1
    return lo if holds_below else hi
