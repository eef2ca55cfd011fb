"""Command-line options shared by several commands, each defined once.

Argument types here check values at parse time (a bad value is one line, exit status 2,
before anything starts): finite positive durations and speeds, UDP ports, MAVLink addresses,
probabilities. What needs the file system (an output folder, a signing key, a free port) is
checked by the command before it starts anything.
"""

from __future__ import annotations

import argparse
import contextlib
import math
import re
import signal
from collections.abc import Iterator
from typing import NoReturn

from sitl_bridge.config import CONTROLLERS
from sitl_bridge.errors import UsageError

DEFAULT_SCENARIO = "paper-step"


class Parser(argparse.ArgumentParser):
    """An ArgumentParser whose errors raise :class:`UsageError` (one line, exit 2 in ``main``)."""

    def error(self, message: str) -> NoReturn:
        """Raise the parse error as a UsageError naming the flag: ``--speed must be ...``."""
        raise UsageError(re.sub(r"^argument ([^:]+): ", r"\1 ", message))


def positive_float(text: str) -> float:
    """A finite number > 0 (durations, speeds)."""
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be a number, got {text!r}") from None
    if not (math.isfinite(value) and value > 0.0):
        raise argparse.ArgumentTypeError(f"must be a positive finite number, got {text!r}")
    return value


def udp_port(text: str) -> int:
    """A UDP port number 1..65535."""
    try:
        value = int(text, 10)
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be a port number 1..65535, got {text!r}") from None
    if not 1 <= value <= 65535:
        raise argparse.ArgumentTypeError(f"must be a port number 1..65535, got {text!r}")
    return value


def probability(text: str) -> float:
    """A number in 0..1 (excluded 1): a loss rate."""
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be a number in 0..1, got {text!r}") from None
    if not (math.isfinite(value) and 0.0 <= value < 1.0):
        raise argparse.ArgumentTypeError(f"must be a number in 0..1 (1 excluded), got {text!r}")
    return value


def mavlink_url(text: str) -> str:
    """A MAVLink connection string ``SCHEME:HOST:PORT`` (checked by ``transport.addresses.parse_url``)."""
    from sitl_bridge.transport.addresses import LinkError, parse_url

    try:
        scheme, host, port = parse_url(text)
    except LinkError as exc:
        raise argparse.ArgumentTypeError(str(exc).replace("bad MAVLink address ", "", 1)) from None
    return f"{scheme}:{host}:{port}"


def add_scenario(parser: argparse.ArgumentParser, positional: bool = True) -> None:
    """The scenario to fly: a file or the name of a shipped scenario (default paper-step)."""
    help_text = f"scenario file or shipped name (default {DEFAULT_SCENARIO})"
    if positional:
        parser.add_argument("scenario", nargs="?", default=DEFAULT_SCENARIO, help=help_text)
    else:
        parser.add_argument("--scenario", default=DEFAULT_SCENARIO, help=help_text)


def add_override(parser: argparse.ArgumentParser) -> None:
    """``--override FILE`` (repeatable): partial scenario files merged over the scenario."""
    parser.add_argument("--override", action="append", default=None, metavar="FILE",
                        help="partial scenario merged over it, e.g. the identify.toml of `identify` (repeatable)")  # fmt: skip


def add_twin(parser: argparse.ArgumentParser) -> None:
    """``--twin FILE``: the identified vehicle (``identify``'s NAME.twin.json) is the airframe flown."""
    parser.add_argument("--twin", default=None, metavar="FILE",
                        help="fly the twin of a logged vehicle (the NAME.twin.json `identify` writes) instead of "
                             "the paper's airframe")  # fmt: skip


def with_twin(scenario, args: argparse.Namespace):  # noqa: ANN001, ANN201 - Scenario (config loads lazily)
    """``scenario`` flying ``--twin FILE`` when given (as ``evaluate --twin``: the twin is the airframe,
    the scenario's [payload] on top, the controller unchanged); a bad twin is one line (exit 2)."""
    if not getattr(args, "twin", None):
        return scenario
    from sitl_bridge.twin import apply_twin, load_twin

    return apply_twin(scenario, load_twin(args.twin))


def overrides(args: argparse.Namespace) -> tuple[str, ...]:
    """The ``--override`` files given (none: empty)."""
    return tuple(getattr(args, "override", None) or ())


def add_controller(parser: argparse.ArgumentParser) -> None:
    """``--controller`` and ``--policy``."""
    parser.add_argument("--controller", default=None, help=f"{', '.join(CONTROLLERS)} (default: best available)")
    parser.add_argument("--policy", default=None, help="policy folder or name for ddpg-adrc (default policies/ddpg-adrc)")


def add_duration(parser: argparse.ArgumentParser) -> None:
    """``--duration``: override the scenario duration."""
    parser.add_argument("--duration", type=positive_float, default=None, help="override the scenario duration, s")


#: trace.csv rate of an open-ended flight (``up --no-pilot`` without ``--duration``), Hz:
#: about 250 MB an hour instead of 2.4 GB at 1 kHz.
OPEN_ENDED_TRACE_HZ = 100.0


def add_trace_hz(parser: argparse.ArgumentParser, default_text: str) -> None:
    """``--trace-hz``: rows of trace.csv per second of simulation time."""
    parser.add_argument("--trace-hz", type=positive_float, default=None, metavar="HZ",
                        help=f"rows of trace.csv per simulated second, a divisor of the control rate (default "
                             f"{default_text}); the summary always uses every step")  # fmt: skip


def add_out(parser: argparse.ArgumentParser, default_text: str) -> None:
    """``--out``: the output folder."""
    parser.add_argument("--out", default=None, help=f"output folder (default {default_text})")


def add_pace(parser: argparse.ArgumentParser) -> None:
    """``--realtime``, ``--speed``, ``--no-lockstep``."""
    parser.add_argument("--realtime", action="store_true", help="pace the simulation to wall clock (x --speed)")
    parser.add_argument("--speed", type=positive_float, default=None, help="real-time factor wanted (implies --realtime)")
    parser.add_argument(
        "--no-lockstep",
        dest="lockstep",
        action="store_false",
        help="with --realtime: hold the last command when an answer is late",
    )


def add_exposure(parser: argparse.ArgumentParser, signing: bool = True) -> None:
    """``--allow-remote`` (and ``--signing-key``)."""
    parser.add_argument("--allow-remote", action="store_true",
                        help="accept non-loopback addresses (reachable from other hosts: use --signing-key)")  # fmt: skip
    if signing:
        parser.add_argument("--signing-key", metavar="FILE", default=None,
                            help="MAVLink 2 signing key of the ground-station links: 64 hex digits or a passphrase, one "
                                 "line (unsigned, wrongly signed and replayed commands are dropped)")  # fmt: skip


def signing_key(args: argparse.Namespace):  # noqa: ANN201 - SigningKey, imported lazily (pymavlink)
    """The key of ``--signing-key`` (None without it); a bad file is a UsageError."""
    if getattr(args, "signing_key", None) is None:
        return None
    from sitl_bridge.transport.addresses import LinkError
    from sitl_bridge.transport.signing import SigningKey

    try:
        return SigningKey.from_file(args.signing_key)
    except LinkError as exc:
        raise UsageError(str(exc)) from None


def param_assignment(text: str) -> tuple[str, float]:
    """``NAME=VALUE`` with a finite number."""
    name, sep, value = text.partition("=")
    try:
        number = float(value)
    except ValueError:
        number = math.nan
    if not sep or not name or not math.isfinite(number):
        raise argparse.ArgumentTypeError(f"must be NAME=NUMBER, got {text!r}")
    return name.strip().upper(), number


def add_param(parser: argparse.ArgumentParser) -> None:
    """``--param NAME=VALUE`` (repeatable): start values of autopilot parameters."""
    parser.add_argument("--param", type=param_assignment, action="append", default=None, metavar="NAME=VALUE",
                        help="start value of an autopilot parameter, e.g. SR_ATT_HZ=250 (repeatable)")  # fmt: skip


def pace(args: argparse.Namespace) -> tuple[bool, float]:
    """(realtime, speed) from the pacing options."""
    speed = 1.0 if args.speed is None else float(args.speed)
    return bool(args.realtime or args.speed is not None), speed


def positive_int(text: str) -> int:
    """An integer >= 1 (worker counts, run counts)."""
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be an integer, got {text!r}") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be >= 1, got {text!r}")
    return value


def add_parallel(parser: argparse.ArgumentParser) -> None:
    """``--jobs``, ``--executor``, ``--address``, ``--no-progress``: running many flights."""
    parser.add_argument("--jobs", type=positive_int, default=1, help="worker processes (default 1: this process)")
    parser.add_argument("--executor", choices=("local", "ray"), default="local", help="local processes or Ray (default local)")
    parser.add_argument("--address", default=None, help="with --executor ray: an existing cluster (default: start a local one)")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")


@contextlib.contextmanager
def sigterm_as_interrupt() -> Iterator[None]:
    """Within the block SIGTERM raises KeyboardInterrupt, as Ctrl-C does (main thread only).

    A command that stops cleanly on Ctrl-C (workers stopped, what finished kept) then does
    the same for ``kill``, a service manager or a batch system.
    """

    def handler(signum: int, frame: object) -> None:
        raise KeyboardInterrupt

    try:
        previous = signal.signal(signal.SIGTERM, handler)
    except ValueError:  # not the main thread: leave SIGTERM alone
        yield
        return
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, previous)
