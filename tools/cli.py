"""The ``absim`` command: one module per subcommand, each with ``add_subparser``."""

from __future__ import annotations

import argparse
import sys
import traceback

from dbc.errors import AbsimError
from tools import nodes, paper, replay_cli, run, slip_table, view

SUBCOMMANDS = (run, nodes, replay_cli, view, paper, slip_table)


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="absim", description="absim: an ECU emulator for anti-lock braking research.")
    ap.add_argument("--debug", action="store_true", help="show the traceback of an error")
    sub = ap.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for module in SUBCOMMANDS:
        module.add_subparser(sub)
    return ap


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return int(args.handler(args) or 0)
    except (AbsimError, OSError) as e:
        if args.debug:
            traceback.print_exc()
        print(f"absim {args.command}: error: {e}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print(f"absim {args.command}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
