"""The distribution installs one package, ``inhand``, and a sensor's Pi never imports the twin."""

from __future__ import annotations

import subprocess
import sys
import textwrap
import tomllib
from pathlib import Path

import pytest

from tests.conftest import REPO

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
        cfg = load_edge_config({str(REPO / "deploy/edge/pi-camera.toml")!r})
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
    assert product == "['improved', 'paper']"
    assert int(with_ablations) > 2
