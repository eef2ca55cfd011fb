"""Command line: ``sitl-bridge run|sim|controller|up|train|evaluate ...``.

The edge of the program: parses arguments, prints tables, maps errors to exit codes (2 for
bad input such as a malformed scenario or policy, one line, no traceback).
"""

from __future__ import annotations

import argparse
import logging
import sys
from pathlib import Path

from sitl_bridge.config import ScenarioError, load_scenario

log = logging.getLogger("sitl_bridge")

DEFAULT_SCENARIO = "paper-step"


class UsageError(Exception):
    """Bad input from the user; printed as one line, exit status 2."""


def resolve_controller(sc, name: str | None, policy: str | None):
    """Build the controller a command asks for; ``name=None`` means the best available.

    The best available is ``ddpg-adrc`` with the shipped policy when it loads, else the
    scenario's own controller.
    """
    from sitl_bridge.config import CONTROLLERS
    from sitl_bridge.runner import make_controller

    if name is not None and name not in CONTROLLERS:
        raise UsageError(f"unknown controller {name!r} (choose from {', '.join(CONTROLLERS)})")
    if name is None:
        name = sc.controller.name
        if name == "adrc" and policy is None:
            try:
                from sitl_bridge.policy import default_policy_dir

                if default_policy_dir().is_dir():
                    name = "ddpg-adrc"
            except ImportError:
                pass
    if name == "ddpg-adrc":
        try:
            from sitl_bridge.policy import PolicyError, load_scheduler
        except ImportError as exc:
            raise UsageError(f"controller ddpg-adrc is not available: {exc}") from None
        try:
            scheduler = load_scheduler(policy or sc.controller.policy, sc)
        except PolicyError as exc:
            raise UsageError(str(exc)) from None
        return make_controller(sc, "ddpg-adrc", scheduler)
    return make_controller(sc, name)


def cmd_run(args: argparse.Namespace) -> int:
    """``sitl-bridge run``: fly a scenario and write its files."""
    from sitl_bridge.output import metrics_table, write_run
    from sitl_bridge.runner import default_out_dir, run_inprocess

    sc = load_scenario(args.scenario)
    if args.transport == "mavlink":
        try:
            from sitl_bridge.transport.processes import run_lockstep
        except ImportError as exc:
            raise UsageError(f"MAVLink transport not available: {exc}") from None
        ctrl_name = resolve_controller(sc, args.controller, args.policy).name  # fail here, not in a child
        out = Path(args.out) if args.out else default_out_dir(sc, ctrl_name)
        result = run_lockstep(sc, controller_name=ctrl_name, policy=args.policy, out_dir=out)
    else:
        ctrl = resolve_controller(sc, args.controller, args.policy)
        result = run_inprocess(sc, ctrl)
        out = Path(args.out) if args.out else default_out_dir(sc, ctrl.name)
    summary = write_run(result, out)
    print(metrics_table(summary))
    print(f"wrote {out}/summary.json, trace.csv, response.png")
    if result.diverged:
        print(f"run diverged: {result.reason}", file=sys.stderr)
        return 1
    return 0


def build_parser() -> argparse.ArgumentParser:
    """The argparse tree of every subcommand."""
    p = argparse.ArgumentParser(prog="sitl-bridge", description=__doc__.splitlines()[0])
    p.add_argument("-v", "--verbose", action="store_true", help="debug logging")
    sub = p.add_subparsers(dest="command", required=True)
    r = sub.add_parser("run", help="fly a scenario (in-process or over MAVLink) and write its files")
    r.add_argument("scenario", nargs="?", default=DEFAULT_SCENARIO, help="scenario file or shipped name (default paper-step)")
    r.add_argument("--controller", default=None, help="adrc, pid or ddpg-adrc (default: best available)")
    r.add_argument("--policy", default=None, help="policy folder for ddpg-adrc (default policies/ddpg-adrc)")
    r.add_argument("--out", default=None, help="output folder (default runs/<scenario>-<controller>)")
    r.add_argument("--transport", choices=("inprocess", "mavlink"), default="inprocess")
    r.set_defaults(func=cmd_run)
    try:
        from sitl_bridge.transport.processes import add_subcommands
    except ImportError:
        pass
    else:
        add_subcommands(sub)
    try:
        from sitl_bridge.rl.cli import add_subcommands as add_rl
    except ImportError:
        pass
    else:
        add_rl(sub)
    return p


def main(argv: list[str] | None = None) -> int:
    """Entry point of the ``sitl-bridge`` console script."""
    parser = build_parser()
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.DEBUG if args.verbose else logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    try:
        return int(args.func(args) or 0)
    except (ScenarioError, UsageError) as exc:
        print(f"sitl-bridge: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("sitl-bridge: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
