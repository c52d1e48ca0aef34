"""One gripper control cycle on the emulated MX-28 bus at 1 Mbaud: sync vs one-register-at-a-time.

A cycle reads Present Position and Present Load of two servos and writes both Goal
Positions. "sync": one SYNC_READ (Protocol 1.0: the bulk-read work-around) plus one
SYNC_WRITE through ServoBus. "single": one READ per register per servo and one acknowledged
WRITE per servo through ServoBus (the baseline, same run). "sdk": the sync cycle on raw
dynamixel-sdk without ServoBus (its stock port handler), to show what the driver costs. The
three run in interleaved blocks, each block its own opening of the port. Both protocols.

The emulator runs in its own process (as in the twin), with Return Delay Time 0 as the
bring-up guide sets it; it delays every reply by its bytes' time on the wire. Clock: wall
time (time.perf_counter) on this machine. "wire" is the bytes of a cycle at 1 Mbaud, the
floor a perfect host and servo could reach.

    .venv/bin/python -m bench.servo [--cycles 300]
"""

from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path

import dynamixel_sdk as dxl

from inhand.hub.dynamixel.bus import BusConfig, ServoBus
from inhand.hub.dynamixel.control_table import mx28
from inhand.twin import dxl_packets as pk

ROOT = Path(__file__).resolve().parents[1]

BAUD = 1_000_000
IDS = (1, 2)


def start_emulator(protocol: int) -> tuple[subprocess.Popen[str], str]:
    proc = subprocess.Popen(
        [sys.executable, "-m", "inhand.twin.servo_emulator", "--protocol", str(protocol),
         "--ids", *map(str, IDS), "--baud", str(BAUD), "--return-delay-time", "0"],
        cwd=ROOT, stdout=subprocess.PIPE, text=True,
    )
    assert proc.stdout is not None
    path = proc.stdout.readline().strip()
    if not path.startswith("/dev/"):
        proc.kill()
        raise SystemExit(f"emulator did not start (got {path!r})")
    return proc, path


def wire_bytes(protocol: int) -> dict[str, int]:
    """Bytes on the wire per cycle, both directions, from the packet encoders."""
    t = mx28(protocol)
    pos, load, goal = t["Present Position"], t["Present Load"], t["Goal Position"]
    start, length = t.span(["Present Position", "Present Load"])
    addr = 2 if protocol == 2 else 1
    if protocol == 2:
        sync_read = len(pk.encode_instruction(2, 0xFE, pk.INST_SYNC_READ, bytes(4 + len(IDS))))
    else:
        sync_read = len(pk.encode_instruction(1, 0xFE, pk.INST_BULK_READ, bytes(1 + 3 * len(IDS))))
    replies = len(IDS) * len(pk.encode_status(protocol, 1, 0, bytes(length)))
    sync_write = len(pk.encode_instruction(protocol, 0xFE, pk.INST_SYNC_WRITE,
                                           bytes(2 * addr + len(IDS) * (1 + goal.size))))
    single = 0
    for reg in (pos, load):
        single += len(pk.encode_instruction(protocol, 1, pk.INST_READ, bytes(2 * addr)))
        single += len(pk.encode_status(protocol, 1, 0, bytes(reg.size)))
    single += len(pk.encode_instruction(protocol, 1, pk.INST_WRITE, bytes(addr + goal.size)))
    single += len(pk.encode_status(protocol, 1, 0))
    return {"sync": sync_read + replies + sync_write, "single": len(IDS) * single, "start": start}


def measure(fn: Callable[[int], None], cycles: int) -> list[float]:
    out = []
    for i in range(cycles):
        t0 = time.perf_counter()
        fn(i)
        out.append((time.perf_counter() - t0) * 1e3)
    return out


def summary(ms: list[float]) -> dict[str, float]:
    ms = sorted(ms)
    return {
        "median_ms": round(statistics.median(ms), 3),
        "p90_ms": round(ms[int(0.9 * (len(ms) - 1))], 3),
        "mean_ms": round(statistics.fmean(ms), 3),
    }


def run_protocol(protocol: int, cycles: int) -> dict[str, object]:
    proc, path = start_emulator(protocol)
    goals = [(2048 + 20 * (i % 10), 2048 - 20 * (i % 10)) for i in range(10)]
    sync_ms: list[float] = []
    single_ms: list[float] = []
    sdk_ms: list[float] = []
    retries = 0
    block = max(1, cycles // 6)
    try:
        # interleaved blocks, each its own opening of the port: drift and other work on the
        # machine hit the three alike
        first = True
        while len(sync_ms) < cycles:
            with ServoBus(BusConfig(port=path, protocol=protocol, baudrate=BAUD)) as bus:  # type: ignore[arg-type]
                bus.torque(IDS, True)

                def sync_cycle(i: int) -> None:
                    state = bus.sync_read(IDS, "Present Position", "Present Load")
                    assert len(state) == len(IDS)
                    g = goals[i % len(goals)]
                    bus.sync_write("Goal Position", {IDS[0]: g[0], IDS[1]: g[1]})

                def single_cycle(i: int) -> None:
                    for sid in IDS:
                        bus.read(sid, "Present Position")
                        bus.read(sid, "Present Load")
                    g = goals[i % len(goals)]
                    for sid, value in zip(IDS, g, strict=True):
                        bus.write(sid, "Goal Position", value)

                if first:  # warm-up
                    measure(sync_cycle, 20)
                    measure(single_cycle, 20)
                sync_ms += measure(sync_cycle, block)
                single_ms += measure(single_cycle, block)
                retries += bus.stats["retries"]
            sdk_ms += _raw_sdk_cycles(path, protocol, block, goals, warm_up=20 if first else 0)
            first = False
    finally:
        proc.terminate()
        proc.wait(timeout=5)
    wire = wire_bytes(protocol)
    result: dict[str, object] = {
        "sync": summary(sync_ms),
        "single": summary(single_ms),
        "sdk_sync": summary(sdk_ms),
        "speedup_median": round(statistics.median(single_ms) / statistics.median(sync_ms), 2),
        "sync_over_sdk_median": round(statistics.median(sync_ms) / statistics.median(sdk_ms), 3),
        "wire_ms": {"sync": wire["sync"] * 10 / BAUD * 1e3, "single": wire["single"] * 10 / BAUD * 1e3},
        "bus_retries": retries,
    }
    return result


def _raw_sdk_cycles(path: str, protocol: int, cycles: int, goals: list[tuple[int, int]],
                    warm_up: int = 20) -> list[float]:
    """The sync cycle on bare dynamixel-sdk in this thread (no ServoBus, no checks)."""
    t = mx28(protocol)
    start, length = t.span(["Present Position", "Present Load"])
    goal = t["Goal Position"]
    port = dxl.PortHandler(path)
    ph = dxl.PacketHandler(float(protocol))
    assert port.openPort() and port.setBaudRate(BAUD)
    try:
        if protocol == 2:
            reader = dxl.GroupSyncRead(port, ph, start, length)
            for sid in IDS:
                reader.addParam(sid)
        else:
            reader = dxl.GroupBulkRead(port, ph)
            for sid in IDS:
                reader.addParam(sid, start, length)
            reader.makeParam()

        def cycle(i: int) -> None:
            if protocol == 2:
                comm = reader.txRxPacket()
            else:
                comm = ph.bulkReadTx(port, reader.param, 3 * len(IDS))
                comm = comm or reader.rxPacket()
            assert comm == dxl.COMM_SUCCESS, ph.getTxRxResult(comm)
            writer = dxl.GroupSyncWrite(port, ph, goal.address, goal.size)
            for sid, value in zip(IDS, goals[i % len(goals)], strict=True):
                writer.addParam(sid, list(goal.to_bytes(value)))
            assert writer.txPacket() == dxl.COMM_SUCCESS

        if warm_up:
            measure(cycle, warm_up)
        return measure(cycle, cycles)
    finally:
        port.closePort()


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--cycles", type=int, default=300)
    args = parser.parse_args()
    figures: dict[str, object] = {
        "bench": "servo_control_cycle", "baud": BAUD, "servos": len(IDS), "cycles": args.cycles,
        "clock": "wall, time.perf_counter", "emulator": "separate process, Return Delay Time 0",
    }
    for protocol in (1, 2):
        r = run_protocol(protocol, args.cycles)
        figures[f"protocol_{protocol}"] = r
        print(f"Protocol {protocol}.0, {len(IDS)} servos, {BAUD} bps, {args.cycles} cycles:")
        for kind in ("sync", "single", "sdk_sync"):
            s = r[kind]
            assert isinstance(s, dict)
            print(f"  {kind:<9} median {s['median_ms']:6.3f} ms  p90 {s['p90_ms']:6.3f} ms  "
                  f"mean {s['mean_ms']:6.3f} ms")
        wire = r["wire_ms"]
        assert isinstance(wire, dict)
        print(f"  wire time per cycle: sync {wire['sync']:.3f} ms, single {wire['single']:.3f} ms")
        print(f"  single/sync (median): {r['speedup_median']}x; ServoBus sync / bare SDK sync (median): "
              f"{r['sync_over_sdk_median']}")
    print(json.dumps(figures))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
