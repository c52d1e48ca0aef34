"""Both command-line programs: real --help for every subcommand, clear errors without tracebacks."""

from __future__ import annotations

import subprocess
import sys

import pytest

from inhand.edge.cli import COMMANDS as EDGE
from inhand.hub.cli import COMMANDS as HUB

pytestmark = pytest.mark.system  # processes, Zenoh sessions or a pty: not in make test-fast



def _run(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, *args], capture_output=True, text=True, timeout=60)


@pytest.mark.parametrize(("module", "commands"), [("inhand.edge.cli", EDGE), ("inhand.hub.cli", HUB)])
def test_help_lists_and_describes_every_command(module: str, commands) -> None:
    top = _run("-m", module, "--help")
    assert top.returncode == 0
    for cmd in commands:
        assert cmd.name in top.stdout
        sub = _run("-m", module, cmd.name, "--help")
        assert sub.returncode == 0, sub.stderr
        assert "usage:" in sub.stdout and len(sub.stdout) > 200


def test_user_error_is_one_clear_line() -> None:
    r = _run("-m", "inhand.edge.cli", "fake", "--sensor", "bad/name", "--duration", "0")
    assert r.returncode == 2
    assert "inhand-edge: error: sensor 'bad/name' is not a valid name" in r.stderr
    assert "Traceback" not in r.stderr
