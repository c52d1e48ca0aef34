"""Both command-line programs: real --help for every subcommand, clear errors without tracebacks."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

from inhand.edge.cli import COMMANDS as EDGE
from inhand.hub.cli import COMMANDS as HUB

pytestmark = pytest.mark.system  # processes, Zenoh sessions or a pty: not in make test-fast


def _run(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, *args], capture_output=True, text=True, timeout=60)


# Every subcommand's --help in one process (a process per command costs a second each): the
# modules are imported as `inhand-edge CMD --help` imports them, and argparse exits 0.
_HELP_ALL = """
import contextlib, io, json, sys
from {module} import COMMANDS, main
out = {{}}
for argv in [["--help"]] + [[c.name, "--help"] for c in COMMANDS]:
    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        try:
            main(argv)
            code = 0
        except SystemExit as exc:
            code = exc.code
    out[" ".join(argv)] = [code, buf.getvalue()]
print(json.dumps(out))
"""


@pytest.mark.parametrize(("module", "commands"), [("inhand.edge.cli", EDGE), ("inhand.hub.cli", HUB)])
def test_help_lists_and_describes_every_command(module: str, commands) -> None:
    r = _run("-c", _HELP_ALL.format(module=module))
    assert r.returncode == 0, r.stderr
    helps = json.loads(r.stdout.strip().splitlines()[-1])
    code, top = helps.pop("--help")
    assert code == 0
    for cmd in commands:
        assert cmd.name in top
        code, sub = helps[f"{cmd.name} --help"]
        assert code == 0, (cmd.name, sub)
        assert "usage:" in sub and len(sub) > 200, cmd.name


def test_user_error_is_one_clear_line() -> None:
    r = _run("-m", "inhand.edge.cli", "fake", "--sensor", "bad/name", "--duration", "0")
    assert r.returncode == 2
    assert "inhand-edge: error: sensor 'bad/name' is not a valid name" in r.stderr
    assert "Traceback" not in r.stderr
