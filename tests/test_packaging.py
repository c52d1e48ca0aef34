"""The distribution installs one package, ``inhand``, and a sensor's Pi never imports the twin."""

from __future__ import annotations

import json
import re
import shutil
import signal
import subprocess
import sys
import textwrap
import time
import tomllib
from importlib import metadata
from pathlib import Path

import pytest

from tests.conftest import REPO, free_loopback_port

pytestmark = pytest.mark.system  # processes, Zenoh sessions or a pty: not in make test-fast


PYPROJECT = tomllib.loads((REPO / "pyproject.toml").read_text())


def _run(code: str, cwd: Path) -> str:
    r = subprocess.run([sys.executable, "-c", textwrap.dedent(code)], cwd=cwd, capture_output=True,
                       text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    return r.stdout


def test_every_package_folder_is_installed_under_inhand() -> None:
    setuptools = PYPROJECT["tool"]["setuptools"]
    mapping: dict[str, str] = setuptools["package-dir"]
    assert all(name == "inhand" or name.startswith("inhand.") for name in mapping)
    found = set()
    for name, folder in mapping.items():
        for init in (REPO / folder).rglob("__init__.py"):
            rel = init.parent.relative_to(REPO / folder)
            found.add(".".join([name, *rel.parts]))
    assert found == set(setuptools["packages"]), "pyproject.toml's packages must list every package folder"


def test_inhand_imports_from_anywhere_and_nothing_bare(tmp_path: Path) -> None:
    out = _run("""
        import importlib.util
        import inhand, inhand.common.wire, inhand.edge.cli, inhand.hub.cli, inhand.twin.run
        import inhand.experiments.demo
        print(inhand.__version__)
        print(sorted(n for n in ("common", "edge", "hub", "twin", "experiments")
                     if importlib.util.find_spec(n) is not None))
    """, tmp_path)
    version, bare = out.splitlines()
    assert version == PYPROJECT["project"]["version"]
    assert bare == "[]"


def test_the_edge_agent_runs_without_the_twin_or_the_hub(tmp_path: Path) -> None:
    """What a Pi's ``pip install .[edge]`` runs: the agent with a real camera's config, built up
    to its frame source, imports nothing of the twin, the hub or the hub's extra dependencies."""
    extra = {r.split(">")[0].split("[")[0] for r in PYPROJECT["project"]["optional-dependencies"]["edge"]}
    assert not extra & {"dynamixel-sdk", "matplotlib"}
    out = _run(f"""
        import sys
        from inhand.edge import agent, cli
        from inhand.edge.config import load_edge_config
        from inhand.edge.sources import make_source
        cfg = load_edge_config({str(REPO / "deploy/rigs/gr2/edge-left-opencv.toml")!r})
        source = make_source(cfg.source, rig=cfg.rig, sensor=cfg.sensor)
        print(type(source).__name__)
        print(sorted({{m.split(".")[0] if not m.startswith("inhand.") else ".".join(m.split(".")[:2])
                      for m in sys.modules}} & {{"inhand.twin", "inhand.hub", "inhand.experiments",
                                                "dynamixel_sdk", "matplotlib"}}))
    """, tmp_path)
    kind, pulled = out.splitlines()
    assert kind == "OpenCVCamera"
    assert pulled == "[]"


def test_the_product_offers_the_papers_method_and_the_improved_one(tmp_path: Path) -> None:
    out = _run("""
        from inhand.hub.perception.improved import METHODS
        print(sorted(METHODS))
        import inhand.experiments.ablations
        print(len(METHODS))
    """, tmp_path)
    product, with_ablations = out.splitlines()
    assert product == "['improved', 'improved-knn', 'paper']"
    assert int(with_ablations) > 2


def _requirement_name(req: str) -> str:
    return re.split(r"[\s<>=!~;\[(]", req.strip(), maxsplit=1)[0].lower().replace("_", "-")


def _closure(names: set[str]) -> list[metadata.Distribution]:
    """The installed distributions ``names`` need, with what they need in turn (extras aside)."""
    seen: dict[str, metadata.Distribution] = {}
    todo = list(names)
    while todo:
        name = todo.pop()
        if name in seen:
            continue
        dist = metadata.distribution(name)
        seen[name] = dist
        todo += [_requirement_name(r) for r in dist.requires or [] if "extra ==" not in r]
    return list(seen.values())


def test_a_fresh_venv_with_only_the_edge_extras_runs_the_agent(tmp_path: Path, real_data: Path) -> None:
    """A Pi's ``pip install .[edge]``, offline: a new venv holding only the edge extras'
    distributions (linked from this one) and inhand installed from the source tree by pip.
    There the edge programs run on a real frame, and the hub's dependencies are absent."""
    venv = tmp_path / "pi"
    subprocess.run([sys.executable, "-m", "venv", "--without-pip", str(venv)], check=True, timeout=60)
    (site,) = (venv / "lib").glob("python3*/site-packages")
    wanted = {_requirement_name(r) for r in PYPROJECT["project"]["optional-dependencies"]["edge"]}
    build = {"setuptools", "wheel"}  # what pip needs to build the wheel without an index
    for dist in _closure(wanted | build):
        tops = {Path(str(f)).parts[0] for f in dist.files or [] if not str(f).startswith("..")}
        for top in tops:
            src = Path(str(dist.locate_file(top)))
            if src.exists() and not (site / top).exists():
                (site / top).symlink_to(src)
    pip = subprocess.run([sys.executable, "-m", "pip", "--python", str(venv / "bin" / "python"), "install",
                          "--no-deps", "--no-build-isolation", "--no-index", "--quiet", str(REPO)],
                         capture_output=True, text=True, timeout=300, cwd=tmp_path)
    assert pip.returncode == 0, pip.stdout + pip.stderr
    frame = sorted((real_data / "frames_bw").glob("*.png"))[0]
    detect = subprocess.run([str(venv / "bin" / "inhand-edge"), "detect", str(frame), "--json"],
                            capture_output=True, text=True, timeout=120, cwd=tmp_path)
    assert detect.returncode == 0, detect.stderr
    assert len(json.loads(detect.stdout)[str(frame)]["pins"]) > 100  # a 127-pin TacTip
    probe = subprocess.run([str(venv / "bin" / "python"), "-c", textwrap.dedent(f"""
        import importlib.util, sys
        from inhand.edge import agent, cli
        from inhand.edge.config import load_edge_config
        from inhand.edge.sources import make_source
        cfg = load_edge_config({str(REPO / "deploy/rigs/gr2/edge-left-opencv.toml")!r})
        print(type(make_source(cfg.source, rig=cfg.rig, sensor=cfg.sensor)).__name__)
        print(sorted(m for m in ("dynamixel_sdk", "matplotlib") if importlib.util.find_spec(m)))
        print(sorted(m for m in sys.modules if m.startswith(("inhand.twin", "inhand.hub"))))
        print(agent.__file__)
    """)], capture_output=True, text=True, timeout=120, cwd=tmp_path)
    assert probe.returncode == 0, probe.stderr
    kind, hub_deps, pulled, where = probe.stdout.splitlines()
    assert (kind, hub_deps, pulled) == ("OpenCVCamera", "[]", "[]")
    assert where.startswith(str(site)), where  # the installed copy, not the source tree

    # The agent itself, with the twin, the hub and the research taken out of the install: it
    # captures (real frames replayed), detects, tracks and publishes, then stops on SIGTERM.
    for part in ("twin", "hub", "experiments"):
        shutil.rmtree(site / "inhand" / part)
    cfg = tmp_path / "edge.toml"
    cfg.write_text(f'rig = "m2"\nsensor = "thumb"\n[source]\nkind = "images"\n'
                   f'[source.images]\nfolder = "{real_data / "frames_bw"}"\nfps = 20.0\nloop = true\n'
                   f'[calibrate]\nat_start = true\nframes = 5\n'
                   f'[zenoh]\nmode = "peer"\nlisten = ["tcp/127.0.0.1:{free_loopback_port()}"]\n')
    log = tmp_path / "agent.log"
    with log.open("wb") as f:
        agent_proc = subprocess.Popen([str(venv / "bin" / "inhand-edge"), "run", "--config", str(cfg)],
                                      cwd=tmp_path, stdout=f, stderr=subprocess.STDOUT,
                                      env={"PATH": "/usr/bin:/bin", "ZENOH_CONFIG": ""})
        try:
            deadline = time.monotonic() + 60
            while "; publishing on" not in log.read_text() and time.monotonic() < deadline:
                assert agent_proc.poll() is None, log.read_text()
                time.sleep(0.2)
            time.sleep(1.0)
        finally:
            agent_proc.send_signal(signal.SIGTERM)
            code = agent_proc.wait(30)
    text = log.read_text()
    assert code == 0, text
    stopped = re.search(r"agent m2/thumb: stopped after (\d+) frames", text)
    assert stopped and int(stopped.group(1)) > 5, text
