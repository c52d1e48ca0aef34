"""Run the digital twin: the emulated servo bus and the world, as one process.

Starts an emulated MX-28 bus on a pseudo-terminal (the gripper driver opens its path exactly as
it would open /dev/ttyUSB0), wires the hand's plant to it (fingers stop on the object under
their torque limit; every motion step moves the object), and publishes the world over Zenoh:
the true pose (``inhand/<rig>/sim/world``) and each sensor's true pin pixels
(``inhand/<rig>/sim/contact/<sensor>``), which the edge agents' synthetic cameras render.
Only physics is simulated here; everything that talks to it is the real software.

Example::

    inhand-hub twin --config deploy/rigs/gr2/twin.toml --listen tcp/127.0.0.1:7447 \\
        --port-file /tmp/gr2.port
    # prints: servo bus: /dev/pts/5   (give it to `inhand-hub gripper --port`)
"""

from __future__ import annotations

import argparse
import logging
import sys
from dataclasses import replace
from pathlib import Path

from inhand.common.atomic import write_text_atomic
from inhand.common.session import (
    StopFlag,
    ZenohOptions,
    add_zenoh_arguments,
    make_config,
    open_session,
)
from inhand.twin.config import TwinConfig, load_twin_config
from inhand.twin.servo_emulator import ServoEmulator
from inhand.twin.world import World, WorldPublisher

log = logging.getLogger(__name__)

_SWITCH_INTERVAL_S = 0.0005


class Twin:
    """The emulator and the world wired together; ``start()`` then ``port_path``; ``close()``.

    Publishing needs a Zenoh session: pass one to :meth:`start` (one session per process,
    owned by the caller).
    """

    def __init__(self, cfg: TwinConfig) -> None:
        self.cfg = cfg
        self.world = World.from_config(cfg)
        plant = self.world.plant
        ids = tuple(plant.servo_ids)
        opened = plant.open_positions()
        bus_cfg = replace(cfg.bus, ids=ids, initial_positions=tuple(int(opened[i]) for i in ids))
        self.emulator = ServoEmulator(bus_cfg, external_load=plant.external_load, on_tick=plant.on_tick)
        self.publisher: WorldPublisher | None = None

    @property
    def port_path(self) -> str:
        return self.emulator.port_path

    def start(self, session: object | None = None) -> Twin:
        self.emulator.start()
        if session is not None:
            # No positions callable: the emulator's on_tick drives the plant (driving it from
            # here too would move it twice from slightly different readings).
            self.publisher = WorldPublisher(
                session, self.world, publish_hz=self.cfg.world.publish_hz,  # type: ignore[arg-type]
                poll_hz=self.cfg.world.poll_hz,
            ).start()
        return self

    def close(self) -> None:
        if self.publisher is not None:
            self.publisher.close()
            self.publisher = None
        self.emulator.close()
        self.world.close()

    def __enter__(self) -> Twin:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--config", required=True, help="twin TOML file, e.g. deploy/rigs/m2/twin.toml")
    parser.add_argument("--port-file", help="also write the servo bus's pty path to this file")
    parser.add_argument("--duration", type=float, default=None, help="stop after this many seconds")
    add_zenoh_arguments(parser)


def main(args: argparse.Namespace) -> int:
    cfg = load_twin_config(args.config)
    # The bus's reader and writer threads wait for the GIL while the motion ticker and the world
    # publisher compute; at the default 5 ms interval a reply could queue behind several such
    # turns. A shorter interval costs a little throughput and keeps the replies prompt.
    sys.setswitchinterval(_SWITCH_INTERVAL_S)
    conf = make_config(cfg.zenoh, ZenohOptions.from_args(args))
    with StopFlag() as stop, open_session(conf) as session, Twin(cfg) as twin:
        twin.start(session)
        print(f"servo bus: {twin.port_path}", flush=True)
        if args.port_file:
            write_text_atomic(Path(args.port_file), twin.port_path + "\n")
        log.info("twin %s (%s, %.0f mm cylinder) running; SIGTERM or Ctrl-C stops it",
                 cfg.rig.name, cfg.rig.hand, cfg.object.diameter_mm)
        stop.wait(args.duration)
        if args.port_file:
            Path(args.port_file).unlink(missing_ok=True)
    return 0
