"""Take the view's screenshot for the docs: the GR2 on the digital twin, both TacTips live, while
the hub daemon manipulates (so the belief, the track, the servos and the job show too).

The twin, its two edge agents (``inhand.twin.rig.TwinRig``), the daemon and ``inhand-hub view`` run
as separate processes; the daemon collects one small training set (2 frames per class), then
manipulates along the configured sinusoid; the screenshot is taken after ``--after`` moves, in
headless chromium (tests/hub/browser.py). Every process is started before this one opens a session.

    .venv/bin/python -m tests.hub.view_screenshot [--out docs/images/view-gr2.png] [--after 12]
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from playwright.sync_api import sync_playwright

from inhand.common import wire
from inhand.common.session import open_session
from inhand.hub.client import request, wait_for
from inhand.twin.rig import TwinRig
from tests.conftest import stop_process
from tests.hub.browser import CHROMIUM, LAUNCH_ARGS

REPO = Path(__file__).resolve().parents[2]
GR2 = REPO / "deploy" / "rigs" / "gr2"
ENV = {"PATH": "/usr/bin:/bin", "ZENOH_CONFIG": "", "PYTHONUNBUFFERED": "1"}


def hub_config(tmp: Path) -> Path:
    """The shipped GR2 hub config, its gripper file waiting as long as the twin's bus needs."""
    g = (GR2 / "gripper.toml").read_text()
    for old, new in (("retries = 2", "retries = 3"), ("timeout_ms = 34.0", "timeout_ms = 150.0\ncall_timeout_s = 5.0")):
        assert old in g, old
        g = g.replace(old, new, 1)
    (tmp / "gripper.toml").write_text(g)
    h = (GR2 / "hub.toml").read_text().replace('gripper = "gripper.toml"', f'gripper = "{tmp / "gripper.toml"}"')
    (tmp / "hub.toml").write_text(h)
    return tmp / "hub.toml"



def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default=str(REPO / "docs" / "images" / "view-gr2.png"))
    ap.add_argument("--after", type=int, default=12, help="moves of the manipulation before the screenshot")
    a = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp_s:
        tmp = Path(tmp_s)
        (tmp / "data").mkdir()
        hub_toml = hub_config(tmp)
        with TwinRig(GR2 / "twin.toml", [GR2 / "edge-left.toml", GR2 / "edge-right.toml"], tmp / "logs") as rig:
            daemon = subprocess.Popen(
                [sys.executable, "-m", "inhand.hub.cli", "run", "--config", str(hub_toml), "--port", rig.port,
                 "--connect", rig.endpoint, "--mode", "client", "--data-root", str(tmp / "data"),
                 "--frames-per-class", "2", "--state-hz", "5"],
                cwd=REPO, env=ENV, stdout=(tmp / "daemon.log").open("wb"), stderr=subprocess.STDOUT)
            view = subprocess.Popen(
                [sys.executable, "-m", "inhand.hub.cli", "view", "--rig", "gr2", "--http", "127.0.0.1:0",
                 "--connect", rig.endpoint, "--mode", "client"],
                cwd=REPO, env=ENV, stdout=subprocess.PIPE, stderr=(tmp / "view.log").open("wb"))
            try:
                assert view.stdout is not None
                url = view.stdout.readline().decode().split(" on ", 1)[1].strip()
                with sync_playwright() as pw, tempfile.TemporaryDirectory() as profile:
                    ctx = pw.chromium.launch_persistent_context(
                        profile, executable_path=CHROMIUM, args=LAUNCH_ARGS, headless=True,
                        viewport={"width": 1100, "height": 1000})
                    page = ctx.new_page()
                    errors: list[str] = []
                    page.on("pageerror", lambda e: errors.append(str(e)))
                    page.goto(url)
                    with open_session(rig.zenoh_config()) as session:
                        t_end = time.monotonic() + 60
                        while True:  # the daemon answers once it is up
                            try:
                                (c,) = request(session, wire.JobRequest(rig="gr2", kind="collect", client="shot",
                                                                        out="train", sets=1))
                                break
                            except Exception:
                                if time.monotonic() > t_end:
                                    raise
                                time.sleep(1.0)
                        print("collecting:", c.state, c.message, flush=True)
                        done = wait_for(session, "gr2", c.job_id, timeout=300)
                        print("collected:", done.state, done.message, flush=True)
                        (m,) = request(session, wire.JobRequest(rig="gr2", kind="manipulate", client="shot",
                                                                train=("train",), out="manip", moves=200))
                        page.wait_for_function(
                            "n => Number((document.querySelector('#hub-state').textContent.match(/done(\\d+)\\//)"
                            " || [0, 0])[1]) >= n", arg=a.after, timeout=300_000)
                        time.sleep(0.5)
                        page.screenshot(path=a.out, full_page=True)
                        print("screenshot:", a.out, "page errors:", errors, flush=True)
                        request(session, wire.JobRequest(rig="gr2", kind="cancel", client="shot", job_id=m.job_id))
                    ctx.close()
            finally:
                stop_process(view)
                stop_process(daemon)
    return 0


if __name__ == "__main__":
    sys.exit(main())
