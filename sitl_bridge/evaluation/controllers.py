"""Controller keys of the evaluation and what each one sets in a scenario's [controller].

A key names a controller and its constant gains, the same in results.json, runs.csv and the
report:

* ``adrc-b<B>`` -- fixed-gain ADRC, b = B (rad/s^2)/N, w_c = 22.2 rad/s (the paper's);
* ``adrc-b<B>-wc<W>`` -- fixed-gain ADRC with w_c = W rad/s;
* ``adrc-best`` -- fixed-gain ADRC with the gains found by :mod:`.search` (given explicitly);
* ``adrc-rbest`` -- fixed-gain ADRC with the realistic world's best constant (tuned on the
  realistic validation campaign, :mod:`.headroom`; given explicitly);
* ``mpc-b<B>`` -- the linear MPC on y'' = b u with b = B;
* ``pid`` -- the cascaded PID baseline;
* ``ddpg-adrc`` -- ADRC with gains from the DDPG policy (the scenario's or a given policy).

Roll and pitch take the key's b and w_c; yaw keeps the scenario's own gains.
"""

from __future__ import annotations

import dataclasses
import math
import re
from dataclasses import dataclass

from sitl_bridge.config import Scenario
from sitl_bridge.core.controller import PAPER_WC_RAD_S
from sitl_bridge.errors import UsageError

BEST_KEY = "adrc-best"
#: The best constant of the realistic world (issue 18), tuned on the realistic validation campaign.
RBEST_KEY = "adrc-rbest"
_ADRC = re.compile(r"^adrc-b(\d+(?:\.\d+)?)(?:-wc(\d+(?:\.\d+)?))?$")
_MPC = re.compile(r"^mpc-b(\d+(?:\.\d+)?)$")
#: Range of b and w_c a key may ask for (the scenario schema's).
B_RANGE = (0.1, 1000.0)
WC_RANGE = (0.5, 200.0)


@dataclass(frozen=True)
class ControllerChoice:
    """What a controller key stands for.

    Attributes
    ----------
    key : str
        The key (``adrc-b12``, ``mpc-b13``, ...).
    name : str
        Controller name of the scenario schema (``adrc``, ``mpc``, ``pid``, ``ddpg-adrc``).
    b : float or None
        Model gain of roll and pitch, (rad/s^2)/N; None keeps the scenario's.
    wc_rad_s : float or None
        ADRC bandwidth of roll and pitch, rad/s; None keeps the scenario's.
    """

    key: str
    name: str
    b: float | None = None
    wc_rad_s: float | None = None

    def controller_table(self, base: dict | None = None) -> dict:
        """The scenario-file [controller] table for this choice, on top of ``base``."""
        table = dict(base or {})
        table["name"] = self.name
        if self.b is not None:
            table["b"] = float(self.b)
        if self.wc_rad_s is not None:
            table["wc"] = float(self.wc_rad_s)
        return table

    def apply(self, scenario: Scenario) -> Scenario:
        """The scenario with this controller choice in its [controller]."""
        cfg = dataclasses.replace(
            scenario.controller,
            name=self.name,
            b=scenario.controller.b if self.b is None else float(self.b),
            wc=scenario.controller.wc if self.wc_rad_s is None else float(self.wc_rad_s),
        )
        return dataclasses.replace(scenario, controller=cfg)


def _number(text: str, what: str, key: str, lo_hi: tuple[float, float]) -> float:
    v = float(text)
    if not (math.isfinite(v) and lo_hi[0] <= v <= lo_hi[1]):
        raise UsageError(f"controller {key!r}: {what} must be in {lo_hi[0]:g}..{lo_hi[1]:g}")
    return v


def is_fixed_adrc(key: str) -> bool:
    """True for the fixed-ADRC keys ``adrc-b<B>`` and ``adrc-b<B>-wc<W>`` (not ``adrc-best``)."""
    return _ADRC.match(key) is not None


def adrc_key(b: float, wc_rad_s: float = PAPER_WC_RAD_S) -> str:
    """The key of a fixed ADRC: ``adrc-b12`` (w_c 22.2) or ``adrc-b14-wc30``."""
    kb = f"{b:g}"
    return f"adrc-b{kb}" if wc_rad_s == PAPER_WC_RAD_S else f"adrc-b{kb}-wc{wc_rad_s:g}"


def parse_controller(
    key: str, best: tuple[float, float] | None = None, rbest: tuple[float, float] | None = None
) -> ControllerChoice:
    """The choice a key stands for.

    Parameters
    ----------
    key : str
        See the module docstring.
    best : (b, w_c in rad/s), optional
        Gains of ``adrc-best``; required when ``key`` is ``adrc-best``.
    rbest : (b, w_c in rad/s), optional
        Gains of ``adrc-rbest``; required when ``key`` is ``adrc-rbest``.

    Raises
    ------
    UsageError
        Unknown key, a gain out of range, or ``adrc-best`` without gains.
    """
    if key == "pid":
        return ControllerChoice(key, "pid")
    if key == "ddpg-adrc":
        return ControllerChoice(key, "ddpg-adrc")
    if key == BEST_KEY:
        if best is None:
            raise UsageError("controller 'adrc-best' needs its gains (b, wc) or a search")
        return ControllerChoice(key, "adrc", float(best[0]), float(best[1]))
    if key == RBEST_KEY:
        if rbest is None:
            raise UsageError("controller 'adrc-rbest' needs its gains (b, wc)")
        return ControllerChoice(key, "adrc", float(rbest[0]), float(rbest[1]))
    m = _ADRC.match(key)
    if m:
        b = _number(m.group(1), "b", key, B_RANGE)
        wc = _number(m.group(2), "wc", key, WC_RANGE) if m.group(2) else PAPER_WC_RAD_S
        return ControllerChoice(key, "adrc", b, wc)
    m = _MPC.match(key)
    if m:
        return ControllerChoice(key, "mpc", _number(m.group(1), "b", key, B_RANGE), None)
    raise UsageError(
        f"unknown controller key {key!r} (use adrc-b<B>, adrc-b<B>-wc<W>, adrc-best, adrc-rbest, mpc-b<B>, pid or ddpg-adrc)"
    )
