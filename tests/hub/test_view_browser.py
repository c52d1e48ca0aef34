"""``inhand-hub view`` in a real browser: Debian's headless Chromium driven by playwright.

The real programs run as separate processes on 127.0.0.1: ``inhand-hub view`` and two
``inhand-edge fake`` publishers (rig gr2, sensors left and right, 331 pins at 120 Hz). This
process starts all of them and the browser before it opens its one Zenoh session (never a
fork after a session is open), then plays the hub daemon on that session (state, job,
servos). One browser serves the module. playwright never downloads a browser here: it is
pointed at /usr/bin/chromium, which .ci/run installs; without it the module is skipped.

``INHAND_VIEW_SCREENSHOT=PATH`` also saves the page with both sensors live to PATH.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import tempfile
import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from inhand.common import keys, wire
from inhand.common.session import free_loopback_port, loopback_config, open_session
from tests.conftest import stop_process
from tests.hub.browser import CHROMIUM, LAUNCH_ARGS

if not (os.path.exists(CHROMIUM) and shutil.which(CHROMIUM)):
    pytest.skip(f"{CHROMIUM} is absent: install Debian's chromium (apt-get install chromium; .ci/run does)",
                allow_module_level=True)
playwright_api = pytest.importorskip("playwright.sync_api",
                                     reason="playwright is not installed (pip install -e '.[dev]')")

pytestmark = [pytest.mark.system, pytest.mark.slow, pytest.mark.timeout(120)]

REPO = Path(__file__).resolve().parents[2]
ENV = {"PATH": "/usr/bin:/bin", "ZENOH_CONFIG": "", "INHAND_LOG": "INFO", "PYTHONUNBUFFERED": "1"}
RIG = "gr2"


@dataclass
class Site:
    url: str
    view: subprocess.Popen[str]
    fakes: dict[str, subprocess.Popen[str]]
    page: Any
    logs: Path
    errors: list[str] = field(default_factory=list)
    session: Any = None


def _program(logs: Path, name: str, *args: str, stdout: int | None = None) -> subprocess.Popen[str]:
    return subprocess.Popen([sys.executable, "-m", *args], cwd=REPO, env=ENV, text=True, stdout=stdout,
                            stderr=(logs / f"{name}.err").open("w"))



@pytest.fixture(scope="module")
def site(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Site]:
    logs = tmp_path_factory.mktemp("view-browser")
    zport = free_loopback_port()
    endpoint = f"tcp/127.0.0.1:{zport}"
    view = _program(logs, "view", "inhand.hub.cli", "view", "--rig", RIG, "--http", "127.0.0.1:0",
                    "--listen", endpoint, stdout=subprocess.PIPE)
    fakes: dict[str, subprocess.Popen[str]] = {}
    try:
        assert view.stdout is not None
        line = view.stdout.readline()
        assert line.startswith("view of rig gr2 on http://127.0.0.1:"), (line, (logs / "view.err").read_text())
        url = line.split(" on ", 1)[1].strip()
        for seed, sensor in enumerate(("left", "right")):
            fakes[sensor] = _program(logs, sensor, "inhand.edge.cli", "--log-level", "WARNING", "fake", "--rig", RIG,
                                     "--sensor", sensor, "--pins", "331", "--rate", "120", "--seed", str(seed),
                                     "--duration", "100", "--connect", endpoint)
        with playwright_api.sync_playwright() as pw, tempfile.TemporaryDirectory() as profile:
            ctx = pw.chromium.launch_persistent_context(profile, executable_path=CHROMIUM, args=LAUNCH_ARGS,
                                                        headless=True, viewport={"width": 1100, "height": 1000})
            try:
                page = ctx.new_page()
                s = Site(url, view, fakes, page, logs)
                page.on("pageerror", lambda e: s.errors.append(f"pageerror: {e}"))
                page.on("console", lambda m: s.errors.append(f"console {m.type}: {m.text}")
                        if m.type in ("error", "warning") else None)
                # the browser is up: only now may this process open a session (no fork after it)
                with open_session(loopback_config(connect_ports=[zport])) as session:
                    s.session = session
                    page.goto(url)
                    yield s
            finally:
                ctx.close()
    finally:
        for p in fakes.values():
            stop_process(p)
        stop_process(view)


def _status(page: Any, sensor: str) -> str:
    return str(page.get_attribute(f'[data-sensor="{sensor}"]', "data-status"))


def _canvas(page: Any, sensor: str) -> str:
    return str(page.eval_on_selector(f'[data-sensor="{sensor}"] canvas', "c => c.toDataURL()"))


def test_the_page_names_each_live_sensor_with_its_figures(site: Site) -> None:
    page = site.page
    for sensor in ("left", "right"):
        page.wait_for_selector(f'[data-sensor="{sensor}"][data-status="live"]', timeout=20_000)
    assert page.text_content("#rig") == RIG and page.title() == f"inhand view: {RIG}"
    names = page.eval_on_selector_all("[data-sensor] .name", "els => els.map(e => e.textContent)")
    assert names == ["left", "right"]
    page.wait_for_function("() => [...document.querySelectorAll('[data-sensor] .stats')]"
                           ".every(e => e.textContent.includes('camera ok'))", timeout=10_000)
    for sensor in ("left", "right"):
        stats = page.text_content(f'[data-sensor="{sensor}"] .stats') or ""
        assert "pins 3" in stats and "/331" in stats and "Hz" in stats, stats
        rate = float(stats.split("rate ")[1].split(" Hz")[0])
        assert 60 < rate < 180, stats
    if os.environ.get("INHAND_VIEW_SCREENSHOT"):
        time.sleep(1.0)
        page.screenshot(path=os.environ["INHAND_VIEW_SCREENSHOT"], full_page=True)


def test_each_drawing_changes_as_its_pins_move(site: Site) -> None:
    page = site.page
    page.wait_for_selector('[data-sensor="right"][data-status="live"]', timeout=20_000)
    # with the reference fetched the pins are drawn as arrows, not dots only
    page.wait_for_function("() => document.querySelectorAll('[data-sensor]').length === 2", timeout=10_000)
    for sensor in ("left", "right"):
        drawn = f'[data-sensor="{sensor}"]'
        a = _canvas(page, sensor)
        n0, t0 = int(page.get_attribute(drawn, "data-drawn") or 0), time.monotonic()
        time.sleep(1.0)
        n1, t1 = int(page.get_attribute(drawn, "data-drawn") or 0), time.monotonic()
        b = _canvas(page, sensor)
        assert a != b, f"{sensor}: the drawing did not change in 1 s"
        rate = (n1 - n0) / (t1 - t0)
        assert 5 <= rate <= 24, (sensor, n0, n1, t1 - t0)  # about the view's 20 frames/s, never the edge's 120


def test_the_hub_panels_show_the_daemons_state_job_and_servos(site: Site) -> None:
    """This process plays the daemon: a manipulation's state with its posterior over several
    moves, its job status and the servos; the page shows each."""
    s = site.session
    pub_state = s.declare_publisher(keys.hub_state(RIG))
    pub_job = s.declare_publisher(keys.hub_job_status(RIG))
    pub_servos = s.declare_publisher(keys.hub_servos(RIG))
    try:
        classes = np.arange(40)
        for move in range(6):
            post = np.exp(-0.5 * ((classes - (15 + move)) / 2.0) ** 2).astype(np.float32)
            pub_state.put(wire.encode(wire.HubState(
                rig=RIG, time_ns=time.time_ns(), state="manipulating", epoch=10 + move, job="manipulate-1",
                units="deg", posterior=post / post.sum(), estimate=-5.0 + move, target=-4.5 + move,
                sensors={"left": "ok", "right": "ok"}, progress=move / 10, message=f"move {move + 1}/10")))
            pub_servos.put(wire.encode(wire.ServoStates(
                rig=RIG, time_ns=time.time_ns(), hand="gr2", roles=("left", "right"),
                position=np.array([1800 + 10 * move, 2300 - 10 * move], np.float32),
                norm=np.array([0.4 + 0.01 * move, 0.6 - 0.01 * move], np.float32),
                load=np.array([-0.12, 0.25], np.float32), ok=np.array([1, 1], np.uint8), grasped=True,
                class_position=15.0 + move, fresh=move % 2 == 0)))
            time.sleep(0.15)
        pub_job.put(wire.encode(wire.JobStatus(
            rig=RIG, time_ns=time.time_ns(), state="running", job_id="manipulate-1", kind="manipulate",
            progress=0.6, done=6, total=10, message="move 6/10: estimate 0.00, target 0.50")))
        page = site.page
        page.wait_for_function("() => document.querySelector('#hub-state').textContent.includes('manipulate-1')",
                               timeout=10_000)
        kv = page.text_content("#hub-state") or ""
        assert "manipulating" in kv and "running" in kv and "6/10" in kv, kv
        assert page.text_content("#job-message") == "move 6/10: estimate 0.00, target 0.50"
        width = page.eval_on_selector("#progress-bar", "e => e.style.width")
        assert width == "60%", width
        roles = page.eval_on_selector_all("#servos tbody tr td:first-child", "els => els.map(e => e.textContent)")
        assert roles == ["left", "right"]
        assert "-12.0 %" in (page.text_content("#servos tbody") or "")
        assert page.text_content("#servo-fresh") == "last reading"  # the last message repeated a reading
        blank = page.evaluate("() => { const c = document.createElement('canvas'); c.width = 480; c.height = 160;"
                              " return c.toDataURL(); }")
        for cid in ("posterior", "track"):
            assert page.eval_on_selector(f"#{cid}", "c => c.toDataURL()") != blank, cid
    finally:
        for p in (pub_state, pub_job, pub_servos):
            p.undeclare()


def test_a_stopped_sensor_shows_as_stopped_and_the_other_stays_live(site: Site) -> None:
    page = site.page
    page.wait_for_selector('[data-sensor="right"][data-status="live"]', timeout=20_000)
    assert stop_process(site.fakes["right"]) == 0
    page.wait_for_selector('[data-sensor="right"][data-status="stopped"]', timeout=10_000)
    assert (page.text_content('[data-sensor="right"] .badge') or "") == "stopped"
    assert _status(page, "left") == "live"
    a = _canvas(page, "right")
    time.sleep(0.4)
    assert _canvas(page, "right") == a  # nothing moves any more
    assert _canvas(page, "left") != a


def test_no_script_error_and_the_view_exits_0_on_sigterm(site: Site) -> None:
    # reached after every other test of the module: the page ran them all without an error
    assert site.errors == [], site.errors
    assert int(site.page.get_attribute('[data-sensor="left"]', "data-drawn") or 0) > 20
    rc = stop_process(site.view)
    text = (site.logs / "view.err").read_text()
    assert rc == 0 and "Traceback" not in text and "view stopped" in text, text
    site.page.wait_for_selector("#link.stopped", timeout=10_000)  # the page says it lost the stream
    time.sleep(0.5)
    # EventSource's reconnect attempts to a stopped server are network errors, not script errors
    assert [e for e in site.errors if "pageerror" in e] == [], site.errors
