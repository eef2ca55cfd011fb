"""Command line: ``sitl-bridge run|sim|controller|up|train|evaluate|campaign ...``.

The edge of the program: parses arguments (one module per group of commands), prints
tables, maps errors to exit codes (2 for bad input such as a malformed scenario, policy or
flag value: one line, no traceback; 1 for a run that diverged or failed; 130 when
interrupted; 141 when the reader of standard output went away, e.g. ``| head``, after the
command's files were written). Library code below it never imports it.
"""

from __future__ import annotations

import logging
import os
import sys

from sitl_bridge import __version__
from sitl_bridge.cli import options
from sitl_bridge.config import ScenarioError
from sitl_bridge.errors import UsageError
from sitl_bridge.flights.errors import FlightLogError
from sitl_bridge.policy import PolicyError

log = logging.getLogger("sitl_bridge")

#: What ``sitl-bridge --help`` says first (plain text: argparse shows it as it is).
DESCRIPTION = (
    "Fly a simulated quadrotor (JSBSim) with an ADRC attitude controller whose gains come from a DDPG "
    "policy, in-process or behind MAVLink for a ground station; evaluate it against the paper, run "
    "Monte Carlo campaigns, replay recorded flights."
)
#: Exit status when standard output is closed under us (128 + SIGPIPE, as a shell reports it).
EXIT_BROKEN_PIPE = 141


def build_parser() -> options.Parser:
    """The argparse tree of every subcommand."""
    from sitl_bridge.cli import evaluate, flights, rl, run, sitl

    parser = options.Parser(prog="sitl-bridge", description=DESCRIPTION,
                            epilog="`sitl-bridge COMMAND --help` describes each command.")  # fmt: skip
    parser.add_argument("-v", "--verbose", action="store_true", help="debug logging")
    parser.add_argument("--version", action="version", version=f"%(prog)s {__version__}")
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
        code = int(args.func(args) or 0)
        sys.stdout.flush()  # a closed pipe shows here, inside the handler below, not at exit
        return code
    except (ScenarioError, UsageError, PolicyError, FlightLogError) as exc:
        print(f"sitl-bridge: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("sitl-bridge: interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:  # before OSError, of which it is one
        _silence_stdout()
        return EXIT_BROKEN_PIPE
    except OSError as exc:  # a full disk, a file that vanished: one line, what was written stays
        where = f"{exc.filename}: " if exc.filename else ""
        print(f"sitl-bridge: error: {where}{exc.strerror or exc}", file=sys.stderr)
        return 2


def _silence_stdout() -> None:
    """Point standard output at /dev/null, so the interpreter's final flush cannot fail again.

    The reader of a pipe went away (``sitl-bridge run | head -5``); what the command writes to
    files is written before it prints, so nothing is lost.
    """
    try:
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
        os.close(devnull)
    except (OSError, ValueError):  # no file descriptor behind sys.stdout (an embedding caller)
        pass


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
