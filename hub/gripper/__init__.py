"""Gripper control on dynamixel-sdk: the M2 tendon pair and the GR2 position-torque scheme.

    cfg = load_gripper_config("deploy/rigs/m2/gripper.toml")
    with make_gripper(cfg, load_calibration(path)) as g:   # or calibration=None: from config
        g.grasp()
        g.step(+1)                 # one class (M2: ~0.5 mm down the TacThumb)
        g.feed()                   # at least every safety.watchdog_s while the loop runs
        print(g.state().class_position)

Modules: ``base`` (interface, errors, config, state), ``settings`` (the sections every hand
shares), ``driver`` (the shared engine), ``calibration`` (file and routine), ``safety`` (the
Goal Position choke point, the watchdog), ``cli`` (``inhand-hub gripper``). The hands
themselves (their plans, tables and class maps) are in :mod:`inhand.hub.hands`.
"""

from __future__ import annotations

from inhand.hub.gripper.base import Gripper, GripperConfig, load_gripper_config
from inhand.hub.gripper.calibration import Calibration, load_calibration, save_calibration
from inhand.hub.gripper.driver import ServoGripper
from inhand.hub.gripper.hand import get_hand
from inhand.hub.gripper.motion import StopSignal

__all__ = [
    "Calibration",
    "Gripper",
    "GripperConfig",
    "ServoGripper",
    "load_calibration",
    "load_gripper_config",
    "make_gripper",
    "save_calibration",
]

def make_gripper(config: GripperConfig, calibration: Calibration | None = None, *,
                 stop: StopSignal | None = None) -> ServoGripper:
    """The driver for ``config.hand`` (not yet connected: use ``with`` or ``connect()``)."""
    driver = get_hand(config.hand).driver
    if not (isinstance(driver, type) and issubclass(driver, ServoGripper)):
        raise TypeError(f"hand {config.hand!r}: its driver {driver!r} is not a ServoGripper")
    gripper: ServoGripper = driver(config, calibration, stop=stop)
    return gripper
