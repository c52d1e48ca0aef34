"""The shape every inhand command-line program shares: subcommands from a table.

Each subcommand lives in the module that owns the concept and exposes
``add_arguments(parser)`` and ``main(args) -> int``. The table is explicit (no registration by
import side effect), and only the module of the command being run is imported: a service
such as ``inhand-edge run`` must not fail to start because an unrelated tool cannot import.
"""

from __future__ import annotations

import argparse
import importlib
import logging
import sys
from collections.abc import Sequence
from dataclasses import dataclass

from inhand.common import __version__
from inhand.common.errors import InhandError
from inhand.common.logs import setup_logging

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class Command:
    name: str
    module: str
    help: str


def build_parser(prog: str, description: str, commands: Sequence[Command],
                 selected: str | None = None) -> argparse.ArgumentParser:
    """The parser; with ``selected``, only that command's module is imported (others get
    their one-line help, enough for the top-level ``--help``)."""
    parser = argparse.ArgumentParser(prog=prog, description=description)
    parser.add_argument("--version", action="version", version=f"%(prog)s {__version__}")
    parser.add_argument(
        "--log-level", default=None, metavar="LEVEL",
        help="DEBUG, INFO (default, or $INHAND_LOG), WARNING, ERROR",
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    for cmd in commands:
        if selected is not None and cmd.name != selected:
            sub.add_parser(cmd.name, help=cmd.help)
            continue
        mod = importlib.import_module(cmd.module)
        p = sub.add_parser(
            cmd.name, help=cmd.help, description=(mod.__doc__ or cmd.help).strip(),
            formatter_class=argparse.RawDescriptionHelpFormatter,
        )
        mod.add_arguments(p)
        p.set_defaults(_main=mod.main)
    return parser


def run(prog: str, description: str, commands: Sequence[Command], argv: Sequence[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    names = {c.name for c in commands}
    selected = next((a for a in argv if a in names), "")
    parser = build_parser(prog, description, commands, selected)
    args = parser.parse_args(argv)
    setup_logging(args.log_level)
    try:
        return int(args._main(args) or 0)
    except KeyboardInterrupt:
        return 130
    except (InhandError, ConnectionError, FileNotFoundError) as exc:
        # Errors a user can fix: one clear line, no traceback.
        print(f"{prog}: error: {exc}", file=sys.stderr)
        return 2
