"""Command line: ``sitl-bridge run|sim|controller|up|train|evaluate|campaign ...``.

The edge of the program: parses arguments (one module per group of commands), prints
tables, maps errors to exit codes (2 for bad input such as a malformed scenario, policy or
flag value: one line, no traceback; 1 for a run that diverged or failed; 130 when
interrupted). Library code below it never imports it.
"""

from __future__ import annotations

import logging
import sys

from sitl_bridge.cli import options
from sitl_bridge.config import ScenarioError
from sitl_bridge.errors import UsageError
from sitl_bridge.flights.errors import FlightLogError
from sitl_bridge.policy import PolicyError

log = logging.getLogger("sitl_bridge")


def build_parser() -> options.Parser:
    """The argparse tree of every subcommand."""
    from sitl_bridge.cli import evaluate, flights, rl, run, sitl

    parser = options.Parser(prog="sitl-bridge", description=__doc__.splitlines()[0])
    parser.add_argument("-v", "--verbose", action="store_true", help="debug logging")
    sub = parser.add_subparsers(dest="command", required=True, parser_class=options.Parser)
    run.register(sub)
    sitl.register(sub)
    rl.register(sub)
    evaluate.register(sub)
    flights.register(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    """Entry point of the ``sitl-bridge`` console script."""
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
        logging.basicConfig(level=logging.DEBUG if args.verbose else logging.INFO, format="%(levelname)s %(name)s: %(message)s")
        return int(args.func(args) or 0)
    except (ScenarioError, UsageError, PolicyError, FlightLogError) as exc:
        print(f"sitl-bridge: error: {exc}", file=sys.stderr)
        return 2
    except OSError as exc:  # a full disk, a file that vanished: one line, what was written stays
        where = f"{exc.filename}: " if exc.filename else ""
        print(f"sitl-bridge: error: {where}{exc.strerror or exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("sitl-bridge: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
