"""``ServoGripper``: a hand's driver on its servo bus: connect and resume, the commands, the state.

The plans a hand provides are executed by :class:`~inhand.hub.gripper.motion.PlanEngine` (how
moves are written, settled and held, and how the hand is stopped after a fault); this module
owns the bus and the watchdog, and turns every command into plans under one lock. Any bus error
during a command stops the hand and becomes a :class:`~inhand.hub.gripper.base.GripperCommError`,
or a :class:`~inhand.hub.gripper.base.GripperFault` for a hardware condition, after which
``safety.fault_policy`` applies and motion is refused until :meth:`ServoGripper.clear_fault`.
The watchdog holds the hand when ``feed()`` (or any command) has not come for
``safety.watchdog_s``; between commands it polls for hardware errors.
"""

from __future__ import annotations

import collections
import contextlib
import dataclasses
import logging
import math
import threading
import time
from collections.abc import Callable, Iterator, Mapping
from types import TracebackType

from inhand.common.logs import OncePerKind
from inhand.hub.dynamixel.bus import ServoBus
from inhand.hub.dynamixel.errors import ServoError, ServoHardwareError, ServoTimeoutError
from inhand.hub.gripper.base import (
    Gripper,
    GripperConfig,
    GripperError,
    GripperFault,
    GripperInterrupted,
    GripperLimitError,
    GripperMotionError,
    GripperNotConnectedError,
    GripperState,
    GripperStateError,
    ServoState,
)
from inhand.hub.gripper.calibration import Calibration
from inhand.hub.gripper.motion import (
    TORQUE_REGISTER,
    Drive,
    Plan,
    PlanEngine,
    Reading,
    StopSignal,
)
from inhand.hub.gripper.safety import GoalGuard, Watchdog, translate

log = logging.getLogger(__name__)

# Normalised: how far a servo may sit from a class's pose and the hand still count as holding the
# object at connect. A held pose is within a few ticks (the torque-limited GR2 finger within its
# yield, ~0.01); the open pose is 0.1 or more away on some servo.
_RESUME_TOLERANCE = 0.05

__all__ = ["Drive", "Plan", "Reading", "ServoGripper", "StopSignal"]

#: Speed register and its unit (rpm) per protocol.
SPEED_REGISTER = {1: ("Moving Speed", 0.114), 2: ("Profile Velocity", 0.229)}
#: The servo's own position limit registers per protocol (low, high).
LIMIT_REGISTERS = {1: ("CW Angle Limit", "CCW Angle Limit"), 2: ("Min Position Limit", "Max Position Limit")}
#: MX-28 model numbers per firmware protocol.
MX28_MODEL = {1: 29, 2: 30}
class ServoGripper(PlanEngine, Gripper):
    """The shared driver (see the module docstring); subclasses provide the plans."""

    def __init__(self, config: GripperConfig, calibration: Calibration | None = None, *,
                 stop: StopSignal | None = None,
                 bus_factory: Callable[..., ServoBus] = ServoBus) -> None:
        cal = calibration or Calibration.from_config(config)
        cal.check_matches(config)
        self.config = config
        self._cal = cal
        self._stop = stop
        self._bus_factory = bus_factory
        self._lock = threading.RLock()
        self._bus: ServoBus | None = None
        self._guard: GoalGuard | None = None
        self._watchdog: Watchdog | None = None
        self._fault: GripperFault | None = None
        self._grasp: dict[str, float] | None = None
        self._nominal: dict[str, float] | None = None
        self._present: dict[str, int] = {}
        self._polled_at = -math.inf  # monotonic s of the last sync read of every servo's position
        self._last_servos: tuple[int, dict[str, ServoState]] | None = None  # the last state() read
        self._last_poll = None  # (wall clock ns, readings) of that read: what a recording writes
        # the torque register as this driver last wrote or read it (raw), by role; forgotten
        # whenever it may have changed behind the driver's back (connect, a reboot, a bus error)
        self._torque_set: dict[str, int] = {}
        self._events: collections.deque[str] = collections.deque(maxlen=20)
        self._complain = OncePerKind(log)

    # ------------------------------------------------------------------ properties
    @property
    def calibration(self) -> Calibration:
        return self._cal

    @property
    def is_connected(self) -> bool:
        return self._bus is not None

    @property
    def grasped(self) -> bool:
        return self._grasp is not None

    @property
    def class_position(self) -> float | None:
        """Commanded class position, None when not grasped."""
        with self._lock:
            if self._grasp is None or not self._nominal:
                return None
            return round(self._class_of(self._nominal), 9) + 0.0  # float noise; no -0.0

    def start_pose(self) -> dict[str, float]:
        """The normalised start pose saved at the grasp; :class:`GripperStateError` if none."""
        if self._grasp is None:
            raise GripperStateError(f"{self.hand}: no start pose: grasp first")
        return dict(self._grasp)

    def set_calibration(self, cal: Calibration, *, keep_grasp: bool = False) -> None:
        """Use ``cal`` from now on (new limits take effect at the guard at once)."""
        cal.check_matches(self.config)
        with self._lock:
            self._cal = cal
            if self._guard is not None:
                self._guard.set_limits(cal.servos)
            if not keep_grasp:
                self._grasp = self._nominal = None  # a new calibration needs a new grasp

    # ------------------------------------------------------------------ lifecycle
    def connect(self) -> None:
        with self._lock:
            if self._bus is not None:
                return
            bus = self._bus_factory(dataclasses.replace(self.config.bus, raise_on_alert=True))
            self._bus = bus
            self._forget_bus_state()
            try:
                self._guard = GoalGuard(bus, self._cal.servos)
                self._check_servos()
                name, unit = SPEED_REGISTER[self._protocol]
                for sid in self._ids.values():
                    # always written: a previous session may have left another speed; a servo
                    # with a hardware error carries it out and was recorded at the ping
                    with contextlib.suppress(ServoHardwareError):
                        bus.write(sid, name, round(self.config.motion.speed_rpm / unit))
                if self._fault is None:
                    self._resume()
            except ServoError as exc:
                self._close_bus()
                raise translate(exc, self._roles_by_id) from exc
            except BaseException:
                self._close_bus()
                raise
            s = self.config.safety
            self._watchdog = Watchdog(s.watchdog_s, self._on_stall, on_idle=self._on_idle,
                                      monitor_hz=s.monitor_hz).start()
            log.info("%s gripper connected on %s (Protocol %d.0)", self.hand, self.config.bus.port, self._protocol)

    def _check_servos(self) -> None:
        assert self._bus is not None
        want = MX28_MODEL[self._protocol]
        for role, sid in self._ids.items():
            try:
                model = self._first_ping(sid)
            except ServoHardwareError as exc:  # present but faulted: connect, report, refuse to move
                err = translate(exc, self._roles_by_id)
                if isinstance(err, GripperFault):
                    self._fault = err
                self._event(str(err))
                log.error("%s", err)
                continue
            if model != want:
                raise GripperStateError(
                    f"servo {sid} ({role}) is model {model}, not an MX-28 speaking Protocol "
                    f"{self._protocol}.0 (model {want}); check the servo ids and bus.protocol",
                    servo_id=sid, role=role)
            if self._protocol == 2:
                mode = self._bus.read(sid, "Operating Mode")
                if mode != 3:
                    raise GripperStateError(
                        f"servo {sid} ({role}) is in Operating Mode {mode}; the gripper needs 3 (position): "
                        "set it with torque off (docs/hardware.md)", servo_id=sid, role=role)
            elif self._bus.read(sid, "CW Angle Limit") == 0 == self._bus.read(sid, "CCW Angle Limit"):
                raise GripperStateError(
                    f"servo {sid} ({role}) is in wheel mode (CW = CCW Angle Limit = 0); set the angle "
                    "limits for joint mode (docs/hardware.md)", servo_id=sid, role=role)

    def _first_ping(self, sid: int) -> int:
        """The servo's model number, pinging again while it stays silent for up to the bus's
        ``connect_wait_s``: a servo just powered on, or an emulator not yet scheduled, answers
        late once; a servo still silent after that is missing (the timeout is raised)."""
        assert self._bus is not None
        deadline = time.monotonic() + self.config.bus.connect_wait_s
        while True:
            try:
                return self._bus.ping(sid)
            except ServoTimeoutError:
                if time.monotonic() >= deadline:
                    raise
                log.debug("servo %d silent at connect; pinging again", sid)
                time.sleep(0.05)

    def _resume(self) -> None:
        """A hand found with torque on and a saved grasp pose is taken as holding the object."""
        assert self._bus is not None
        ids = list(self._ids.values())
        torque = self._bus.sync_read(ids, "Torque Enable")
        regs = self._bus.sync_read(ids, "Goal Position", "Present Position")
        self._present = {role: regs[sid]["Present Position"] for role, sid in self._ids.items()}
        if not self._cal.grasp or not all(torque[sid]["Torque Enable"] for sid in ids):
            return
        goals = {role: self._servo(role).to_norm(regs[sid]["Goal Position"]) for role, sid in self._ids.items()}
        present = {role: self._servo(role).to_norm(p) for role, p in self._present.items()}
        self._grasp = dict(self._cal.grasp)
        # A hand released with torque left on (the exit policy "hold") is open, not holding: it
        # is taken as holding only where some class's pose is, within the class range.
        here = self._class_of(present)
        pose = self._pose_at(min(max(here, 0.0), self._cal.classes.n_classes - 1.0))
        off = max(abs(present[role] - pose[role]) for role in pose)
        if off > _RESUME_TOLERANCE:
            self._grasp = None
            log.info("%s: torque on but the hand is %.3f (normalised) from every class's pose: not holding "
                     "the object (released?); grasp first", self.hand, off)
            return
        self._nominal = None
        self._adopt_norm(self._nominal_from(goals, present))
        log.info("%s: torque on and a saved grasp pose: resuming at class %.2f", self.hand,
                 self.class_position)

    def disconnect(self) -> None:
        watchdog, self._watchdog = self._watchdog, None
        if watchdog is not None:
            watchdog.stop()  # before the lock: a stall handler may be waiting for it
        with self._lock:
            if self._bus is None:
                return
            try:
                self._apply_policy(self.config.safety.exit_policy, "exit")
            finally:
                self._close_bus()
                log.info("%s gripper disconnected", self.hand)

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        if exc is not None:
            log.warning("%s gripper: leaving on %s: applying exit policy %r", self.hand,
                        type(exc).__name__, self.config.safety.exit_policy)
        self.disconnect()

    def _close_bus(self) -> None:
        bus, self._bus, self._guard = self._bus, None, None
        if bus is not None:
            try:
                bus.close()
            except ServoError as exc:
                log.warning("closing the servo bus: %s", exc)

    # ------------------------------------------------------------------ commands
    @contextlib.contextmanager
    def _command(self, what: str, *, moves: bool = True) -> Iterator[None]:
        with self._lock:
            if self._bus is None or self._watchdog is None:
                raise GripperNotConnectedError(f"{self.hand} gripper: {what} needs connect() first")
            if moves and self._fault is not None:
                f = self._fault
                raise GripperFault(f"{what} refused: {f} Call clear_fault() once the cause is removed.",
                                   servo_id=f.servo_id, role=f.role, causes=f.causes)
            with self._watchdog.busy():
                try:
                    yield
                except ServoError as exc:
                    err = self._bus_failed(exc, what)
                    raise err from exc
                except (GripperMotionError, GripperInterrupted) as exc:
                    self._event(str(exc))
                    self._safe_stop("hold")
                    raise
            self._watchdog.feed()

    def _bus_failed(self, exc: ServoError, what: str) -> GripperError:
        """Stop the hand after a bus error and return the gripper error to raise."""
        self._forget_bus_state()
        err = translate(exc, self._roles_by_id)
        err.args = (f"{what}: {err}",)
        self._event(str(err))
        if isinstance(err, GripperFault):
            self._fault = err
            log.error("%s", err)
            self._safe_stop(self.config.safety.fault_policy)
        else:
            log.error("%s", err)
            self._safe_stop("hold", suspect=exc.servo_id)
        return err

    def feed(self) -> None:
        if self._watchdog is not None:
            self._watchdog.feed()

    def grasp(self) -> GripperState:
        with self._command("grasp"):
            self._ensure_torque()
            close = self._grasp_plan()
            readings = self._execute(close, bounded=False, timeout=self.config.motion.grasp_timeout_s,
                                     until="contact")
            try:
                self._check_contact(close, readings)
            except GripperStateError as exc:
                self._event(str(exc))
                self._safe_stop("hold")
                raise
            holding = self._after_contact(readings)
            readings = self._execute(holding, bounded=False, timeout=self.config.motion.move_timeout_s)
            self._grasp = self._start_pose(holding, readings)
            self._nominal = dict(self._grasp)
            self._event_range()
            log.info("%s grasped; start pose %s", self.hand, {k: round(v, 4) for k, v in self._grasp.items()})
        return self.state()

    def step(self, n: int) -> GripperState:
        if isinstance(n, bool) or not isinstance(n, int):
            raise GripperLimitError(f"step takes a whole number of classes, got {n!r}")
        bound = self.config.motion.max_steps_per_move
        if abs(n) > bound:
            raise GripperLimitError(f"step({n}) exceeds the per-move bound of {bound} classes "
                                    "(motion.max_steps_per_move); use move_to_class for long moves")
        with self._command(f"step {n}"):
            self._go_to(self._require_class() + n)
        return self.state()

    def move_to_class(self, c: int) -> GripperState:
        if isinstance(c, bool) or not isinstance(c, int):
            raise GripperLimitError(f"move_to_class takes a whole class number, got {c!r}")
        with self._command(f"move to class {c}"):
            self._require_class()
            self._go_to(float(c))
        return self.state()

    def home(self) -> GripperState:
        with self._command("home"):
            self._require_class()
            self._go_to(self._home_class())
        return self.state()

    def hold(self) -> GripperState:
        with self._command("hold", moves=False):
            self._hold_now()
        # A deliberate hold needs no watching until the next command (which re-arms): holding
        # is the watchdog's only action, and the hub may now compute for longer than watchdog_s.
        if self._watchdog is not None:
            self._watchdog.disarm()
        return self.state()

    def release(self) -> GripperState:
        with self._command("release"):
            self._ensure_torque()
            self._execute(self._open_plan(), bounded=False, timeout=self.config.motion.move_timeout_s)
            self._grasp = self._nominal = None
            log.info("%s released", self.hand)
        return self.state()

    def clear_fault(self) -> GripperState:
        with self._command("clear fault", moves=False):
            assert self._bus is not None
            self._forget_bus_state()  # a reboot puts RAM back to its defaults
            full = TORQUE_REGISTER[self._protocol]
            for sid in self._ids.values():
                if self._bus.hardware_error(sid).ok:
                    continue
                if self._protocol == 2:
                    # clears the latched alarm (torque comes back off); a condition that is still
                    # there latches again at once, which the check below reports
                    with contextlib.suppress(ServoHardwareError):
                        self._bus.reboot(sid)
                else:  # the e-Manual's way out of a 1.0 alarm shutdown: a non-zero Torque Limit;
                    # carried out even when reported: the check below says if the condition persists
                    with contextlib.suppress(ServoHardwareError):
                        self._bus.write(sid, full[0], round(self.config.torque.max * full[1]))
            for role, sid in self._ids.items():
                status = self._bus.hardware_error(sid)
                if not status.ok:
                    raise GripperFault(f"servo {sid} ({role}) still reports {', '.join(status.causes)}: "
                                       "remove the cause (load, heat, supply) first",
                                       servo_id=sid, role=role, causes=status.causes)
            self._fault = None
            self._grasp = self._nominal = None
            self._event("fault cleared; grasp again before moving")
            log.info("%s: fault cleared", self.hand)
        return self.state()

    # ------------------------------------------------------------------ calibration support
    def ping(self) -> dict[str, tuple[int, int | None, str]]:
        """``{role: (id, model or None, problem)}`` for every servo (never raises for a servo)."""
        with self._command("ping", moves=False):
            assert self._bus is not None
            out: dict[str, tuple[int, int | None, str]] = {}
            for role, sid in self._ids.items():
                try:
                    out[role] = (sid, self._bus.ping(sid), "")
                except ServoHardwareError as exc:
                    out[role] = (sid, None, str(translate(exc, self._roles_by_id)))
                except ServoError as exc:
                    out[role] = (sid, None, str(exc))
            return out

    def servo_position_limits(self) -> dict[str, tuple[int, int]]:
        """Each servo's own position limit registers, ``{role: (low, high)}`` ticks."""
        with self._command("read position limits", moves=False):
            assert self._bus is not None
            lo_name, hi_name = LIMIT_REGISTERS[self._protocol]
            return {role: (self._bus.read(sid, lo_name), self._bus.read(sid, hi_name))
                    for role, sid in self._ids.items()}

    # ------------------------------------------------------------------ state
    def state(self) -> GripperState:
        with self._lock:
            if self._bus is None:
                return self._snapshot(False, {})
            servos = self._read_all()
            self._last_servos = (time.time_ns(), servos)
            return self._snapshot(True, servos)

    def last_servos(self) -> tuple[int, dict[str, ServoState]] | None:
        # The newer of the last status read and the last settle poll (each one reference read:
        # consistent without the lock); a poll becomes ServoStates only when someone asks.
        status, poll = self._last_servos, self._last_poll
        if poll is None or (status is not None and status[0] >= poll[0]):
            return status
        stamp, readings = poll
        return stamp, {role: ServoState(role, self._ids[role], rd.position, None,
                                        self._servo(role).to_norm(rd.position), rd.load, None, rd.moving)
                       for role, rd in readings.items()}

    def _snapshot(self, connected: bool, servos: dict[str, ServoState]) -> GripperState:
        measured = None
        if self._grasp is not None and servos and all(s.norm is not None for s in servos.values()):
            measured = self._class_of({r: s.norm for r, s in servos.items()})  # type: ignore[misc]
        errors = tuple(self._events)
        return GripperState(
            hand=self.hand, connected=connected, grasped=self._grasp is not None,
            class_position=self.class_position, measured_class=measured,
            n_classes=self._cal.classes.n_classes, servos=servos, faulted=self._fault is not None,
            errors=errors, watchdog_holds=self._watchdog.stalls if self._watchdog else 0,
        )

    def _read_all(self) -> dict[str, ServoState]:
        assert self._bus is not None
        ids = list(self._ids.values())
        names = ("Goal Position", "Present Position", "Present Load", "Moving")
        try:
            regs = self._bus.sync_read(ids, *names)
            torque = self._bus.sync_read(ids, "Torque Enable")
            return {role: self._servo_state(role, regs[sid], torque[sid]["Torque Enable"], "")
                    for role, sid in self._ids.items()}
        except ServoError as exc:
            first = exc
        # one servo is in trouble: read each alone so the others still report
        out = {}
        for role, sid in self._ids.items():
            try:
                values = {n: self._bus.read(sid, n) for n in names}
                out[role] = self._servo_state(role, values, self._bus.read(sid, "Torque Enable"), "")
            except ServoError as exc:
                err = translate(exc, self._roles_by_id)
                out[role] = ServoState(role, sid, self._present.get(role), None, None, None, None, None, str(err))
        if isinstance(first, ServoHardwareError) and self._fault is None:
            self._bus_failed(first, "status")
        return out

    def _servo_state(self, role: str, regs: Mapping[str, int], torque: int, error: str) -> ServoState:
        s = self._servo(role)
        pos = regs["Present Position"]
        self._present[role] = pos
        return ServoState(role, s.id, pos, regs["Goal Position"], s.to_norm(pos), regs["Present Load"] / 1000.0,
                          bool(torque), bool(regs["Moving"]), error)

    # ------------------------------------------------------------------ watchdog callbacks
    def _on_stall(self, silence: float) -> None:
        if not self._lock.acquire(timeout=1.0):
            log.error("%s watchdog: the gripper is busy; could not hold", self.hand)
            return
        try:
            if self._bus is None:
                return
            self._event(f"watchdog: no command or feed for {silence:.2f} s; the hand was held")
            try:
                self._hold_now()
            except ServoError as exc:
                self._bus_failed(exc, "watchdog hold")
        finally:
            self._lock.release()

    def _on_idle(self) -> None:
        if not self._lock.acquire(blocking=False):
            return  # a command is running: it polls the servos itself
        try:
            if self._bus is None or self._fault is not None:
                return
            try:
                self._poll()
            except ServoHardwareError as exc:
                self._bus_failed(exc, "monitor")
            except ServoError as exc:
                self._complain("monitor", "%s monitor: %s", self.hand, exc)
        finally:
            self._lock.release()
