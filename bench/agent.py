"""Capture-to-wire benchmark of the edge agent, with the publish path alone as the floor.

Three runs, one after the other, each a separate agent process publishing over tcp on
127.0.0.1 to this process (same machine, so one wall clock serves both sides):

1. ``floor``: ``inhand-edge fake`` puts PinFrames of the same size, stamping capture
   immediately before the put: the publish path alone (message, encode, Zenoh, receive).
2. ``synthetic``: ``inhand-edge run`` on the twin's camera (this process plays the twin
   world, publishing SensorContacts); capture is the moment the scene is sampled, so
   capture -> publish includes rendering (the twin's stand-in for exposure and readout).
3. ``opencv-file``: ``inhand-edge run`` with the OpenCV camera source on an MJPG file of
   rendered frames replayed at the camera rate; capture is when ``grab()`` returned, so
   capture -> publish includes MJPG decoding, the newest-frame hand-off, detection,
   tracking and the message.

For every received frame: capture -> publish (``publish_ns - capture_ns``, edge side),
capture -> receive (here), and detect + track (``proc_us``). Clocks: ``time.time_ns()``.

    .venv/bin/python -m bench.agent [--seconds 6] [--fps 50] [--pins 127]

The last line is one JSON object with the figures.
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import cv2
import numpy as np

from inhand.common import keys, wire
from inhand.common.session import loopback_config, open_session
from inhand.edge.fake import hex_layout
from inhand.twin.render import TACTIP331_640, TACTIP_640, FrameRenderer
from tests.conftest import free_loopback_port

REPO = Path(__file__).resolve().parents[1]

RIG = "bench"
WARMUP_S = 1.5


class Recorder:
    def __init__(self) -> None:
        self.lock = threading.Lock()
        self.rows: list[tuple[int, int, int, int, int, int]] = []  # capture, publish, recv, proc_us, seq, seen

    def __call__(self, sample: object) -> None:
        recv = time.time_ns()
        msg = wire.decode(sample.payload.to_bytes(), wire.PinFrame)  # type: ignore[attr-defined]
        with self.lock:
            self.rows.append((msg.capture_ns, msg.publish_ns, recv, msg.proc_us, msg.seq,
                              int(msg.seen.sum())))

    def figures(self, since_ns: int) -> dict[str, float]:
        with self.lock:
            a = np.array([r for r in self.rows if r[0] >= since_ns], dtype=np.float64)
        if len(a) < 2:
            return {"frames": float(len(a))}
        cap_pub = (a[:, 1] - a[:, 0]) / 1e6
        cap_recv = (a[:, 2] - a[:, 0]) / 1e6
        span = (a[-1, 0] - a[0, 0]) / 1e9
        seq = a[:, 4]
        return {
            "frames": float(len(a)),
            "fps": (len(a) - 1) / span if span > 0 else 0.0,
            "lost": float(seq[-1] - seq[0] + 1 - len(a)),
            "cap_pub_p50_ms": float(np.percentile(cap_pub, 50)),
            "cap_pub_p99_ms": float(np.percentile(cap_pub, 99)),
            "cap_recv_p50_ms": float(np.percentile(cap_recv, 50)),
            "cap_recv_p99_ms": float(np.percentile(cap_recv, 99)),
            "proc_p50_ms": float(np.percentile(a[:, 3], 50) / 1e3),
            "proc_p99_ms": float(np.percentile(a[:, 3], 99) / 1e3),
            "pins_seen_median": float(np.median(a[:, 5])),
        }


def spawn(args: list[str], log: Path) -> subprocess.Popen[bytes]:
    env = {**os.environ, "INHAND_LOG": "WARNING"}
    with log.open("wb") as out:
        return subprocess.Popen([sys.executable, "-m", "inhand.edge.cli", *args], cwd=REPO, env=env,
                                stdout=out, stderr=subprocess.STDOUT)


def stop(proc: subprocess.Popen[bytes], log: Path) -> None:
    if proc.poll() is None:
        proc.send_signal(signal.SIGTERM)
        try:
            proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
    if proc.returncode not in (0, None):
        print(log.read_text()[-2000:], file=sys.stderr)


def agent_toml(port: int, sensor: str, source: str) -> str:
    return f"""
rig = "{RIG}"
sensor = "{sensor}"
health_period_s = 0.0
[calibrate]
frames = 5
[publish]
preview_hz = 1.0
[zenoh]
mode = "peer"
connect = ["tcp/127.0.0.1:{port}"]
{source}
"""


def measure(session: object, sensor: str, proc_args: list[str], seconds: float, tmp: Path) -> dict[str, float]:
    rec = Recorder()
    sub = session.declare_subscriber(keys.pins(RIG, sensor), rec)  # type: ignore[attr-defined]
    log = tmp / f"{sensor}.log"
    proc = spawn(proc_args, log)
    try:
        deadline = time.monotonic() + 30
        while not rec.rows and time.monotonic() < deadline and proc.poll() is None:
            time.sleep(0.05)
        if not rec.rows:
            raise SystemExit(f"{sensor}: no frames arrived; agent log:\n{log.read_text()[-2000:]}")
        time.sleep(WARMUP_S)
        since = time.time_ns()
        time.sleep(seconds)
        return rec.figures(since)
    finally:
        stop(proc, log)
        sub.undeclare()


def contact_world(session: object, sensor: str, pins: np.ndarray, stop_evt: threading.Event) -> threading.Thread:
    """This process as the twin world: SensorContacts at 100 Hz, pins breathing slowly."""
    def run() -> None:
        pub = session.declare_publisher(keys.sim_contact(RIG, sensor))  # type: ignore[attr-defined]
        seq = 0
        t0 = time.monotonic()
        while not stop_evt.wait(0.01):
            shift = 1.5 * np.sin(2 * np.pi * 0.5 * (time.monotonic() - t0))
            pub.put(wire.encode(wire.SensorContact(
                rig=RIG, sensor=sensor, world_seq=seq, time_ns=time.time_ns(), width=640,
                height=480, pins=(pins + np.float32(shift)).astype(np.float32), pose=0.0)))
            seq += 1
        pub.undeclare()
    t = threading.Thread(target=run, daemon=True)
    t.start()
    return t


def write_video(path: Path, renderer: FrameRenderer, pins: np.ndarray, frames: int, fps: float) -> None:
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter.fourcc(*"MJPG"), fps, (640, 480), isColor=True)
    for k in range(frames):
        shift = np.float32(1.5 * np.sin(2 * np.pi * k / frames))
        img = renderer.render(pins + shift).image
        writer.write(cv2.cvtColor(img, cv2.COLOR_GRAY2BGR))
    writer.release()


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seconds", type=float, default=6.0, help="measured seconds per run")
    ap.add_argument("--fps", type=float, default=50.0, help="camera rate")
    ap.add_argument("--pins", type=int, default=127, choices=(127, 331))
    a = ap.parse_args()
    params = TACTIP_640 if a.pins == 127 else TACTIP331_640
    pitch = 0.8 * 480 / (2.0 * np.sqrt(a.pins / 3.0) + 1.0)
    pins = hex_layout(a.pins, pitch, (319.5, 239.5))
    renderer = FrameRenderer(params, seed=0)
    t0 = time.perf_counter()
    for _ in range(50):
        renderer.render(pins)
    render_ms = (time.perf_counter() - t0) / 50 * 1e3
    render_toml = "\n".join(f"{k} = {json.dumps(getattr(params, k))}" for k in ("window", "pin_radius", "glints"))
    port = free_loopback_port()
    results: dict[str, dict[str, float]] = {}
    with tempfile.TemporaryDirectory() as d, open_session(loopback_config(port)) as session:
        tmp = Path(d)
        time.sleep(0.2)
        results["floor"] = measure(session, "floor", [
            "fake", "--rig", RIG, "--sensor", "floor", "--pins", str(a.pins), "--rate", str(a.fps),
            "--connect", f"tcp/127.0.0.1:{port}"], a.seconds, tmp)

        stop_world = threading.Event()
        world = contact_world(session, "synthetic", pins, stop_world)
        cfg = tmp / "synthetic.toml"
        cfg.write_text(agent_toml(port, "synthetic", f"""
[source]
kind = "synthetic"
[source.synthetic]
fps = {a.fps}
[source.synthetic.render]
{render_toml}
"""))
        try:
            results["synthetic"] = measure(session, "synthetic", ["run", "--config", str(cfg)], a.seconds, tmp)
        finally:
            stop_world.set()
            world.join(2)

        video = tmp / "frames.avi"
        n_video = int(a.fps * (a.seconds + WARMUP_S + 6))  # outlasts start-up and measurement
        write_video(video, renderer, pins, n_video, a.fps)
        cfg = tmp / "opencv.toml"
        cfg.write_text(agent_toml(port, "opencv-file", f"""
[source]
kind = "opencv"
[source.opencv]
device = "{video}"
fps = {a.fps}
width = 0
height = 0
"""))
        results["opencv-file"] = measure(session, "opencv-file", ["run", "--config", str(cfg)], a.seconds, tmp)

    print(f"agent capture-to-wire: {a.pins} pins, 640x480, {a.fps:g} fps, {a.seconds:g} s per run, "
          f"tcp 127.0.0.1, wall clock (time.time_ns); render {render_ms:.2f} ms/frame here")
    for name, f in results.items():
        if "fps" not in f:
            print(f"{name:>12}: too few frames ({f['frames']:.0f})")
            continue
        print(f"{name:>12}: {f['frames']:.0f} frames at {f['fps']:.1f} fps, lost {f['lost']:.0f}; "
              f"capture->publish p50 {f['cap_pub_p50_ms']:.2f} / p99 {f['cap_pub_p99_ms']:.2f} ms; "
              f"capture->received p50 {f['cap_recv_p50_ms']:.2f} / p99 {f['cap_recv_p99_ms']:.2f} ms; "
              f"detect+track p50 {f['proc_p50_ms']:.2f} / p99 {f['proc_p99_ms']:.2f} ms; "
              f"pins seen (median) {f['pins_seen_median']:.0f}")
    print(json.dumps({"bench": "agent", "pins": a.pins, "fps": a.fps, "seconds": a.seconds,
                      "clock": "wall (time.time_ns), one machine", "render_ms": round(render_ms, 3),
                      "runs": {k: {m: round(v, 3) for m, v in f.items()} for k, f in results.items()}}))


if __name__ == "__main__":
    main()
