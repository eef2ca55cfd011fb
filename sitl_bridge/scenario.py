"""What a scenario is: frozen dataclasses in SI units (the file format is :mod:`sitl_bridge.config`).

A :class:`Scenario` holds its parts (:class:`SimConfig`, :class:`PayloadConfig`,
:class:`WindConfig`, :class:`ControllerConfig`, command profiles, torque windows) with
angles in radians and rates as integers; :func:`check_name` says whether a scenario name is
a safe file-name component (it names the output folder ``runs/<name>-<controller>``).
"""

from __future__ import annotations

from dataclasses import dataclass, field

from sitl_bridge.core.controller import PAPER_B, PAPER_WC_RAD_S
from sitl_bridge.core.mpc import DEFAULT_HORIZON, DEFAULT_Q_ANGLE, DEFAULT_Q_RATE, DEFAULT_R
from sitl_bridge.core.params import NOMINAL
from sitl_bridge.core.profiles import StepsCommand, SweepCommand, TorqueWindow
from sitl_bridge.schema import SchemaError
from sitl_bridge.sim.realism import RealismConfig
from sitl_bridge.twin import VehicleTwin

AXIS_INDEX = {"roll": 0, "pitch": 1, "yaw": 2}
TURBULENCE = ("none", "light", "moderate", "severe")
CONTROLLERS = ("adrc", "pid", "mpc", "ddpg-adrc")
#: Longest scenario name (it becomes a folder name).
MAX_NAME_CHARS = 64
_NAME_FORBIDDEN = set('/\\<>:"|?*')


class ScenarioError(SchemaError):
    """A scenario file is malformed; the message is one line naming file and key."""


def check_name(name: str) -> str | None:
    """Why ``name`` is not a safe file-name component, or None if it is.

    Refused: empty or blank, longer than :data:`MAX_NAME_CHARS`, a leading dot, ``..``,
    path separators ``/`` and ``\\``, NUL and other control characters, and the characters
    Windows refuses in file names (``<>:"|?*``), leading or trailing blanks.
    """
    if not name.strip():
        return "must not be empty"
    if len(name) > MAX_NAME_CHARS:
        return f"must be at most {MAX_NAME_CHARS} characters (got {len(name)})"
    if name != name.strip():
        return "must not start or end with blanks"
    if name.startswith("."):
        return "must not start with a dot"
    if ".." in name:
        return "must not contain '..'"
    bad = sorted({c for c in name if c in _NAME_FORBIDDEN or ord(c) < 32 or ord(c) == 127})
    if bad:
        return f"must be a file-name component: no {' '.join(repr(c) for c in bad)} (it names the output folder)"
    return None


@dataclass(frozen=True)
class SimConfig:
    """Rates (Hz, integers; physics a multiple of control), start height (m) and attitude (rad,
    ZYX roll/pitch/yaw; ``initial_attitude_deg`` in the file), rotor lag (s)."""

    physics_rate_hz: int = 1000
    control_rate_hz: int = 1000
    initial_altitude_m: float = 10.0
    initial_attitude_rad: tuple[float, float, float] = (0.0, 0.0, 0.0)
    rotor_time_constant_s: float = NOMINAL.rotor_time_constant_s
    divergence_deg: float = 60.0

    @property
    def control_dt_s(self) -> float:
        """Control step, s."""
        return 1.0 / self.control_rate_hz

    @property
    def substeps(self) -> int:
        """Physics steps per control step."""
        return self.physics_rate_hz // self.control_rate_hz


@dataclass(frozen=True)
class PayloadConfig:
    """k_m, k_J and CG offset (m, FRD) of the payload; ``inertia_axis_scale`` multiplies
    Jxx, Jyy, Jzz apart, on top of k_J."""

    mass_scale: float = 1.0
    inertia_scale: float = 1.0
    cg_offset_m: tuple[float, float, float] = (0.0, 0.0, 0.0)
    inertia_axis_scale: tuple[float, float, float] = (1.0, 1.0, 1.0)


@dataclass(frozen=True)
class WindConfig:
    """Steady wind (m/s, blowing from ``from_rad``, rad from north) and turbulence level."""

    speed_m_s: float = 0.0
    from_rad: float = 0.0
    turbulence: str = "none"


@dataclass(frozen=True)
class ControllerConfig:
    """Controller choice and fixed gains (b in (rad/s^2)/N, w_c in rad/s).

    ``b`` and ``b_yaw`` are the model gains of ``adrc`` and ``mpc`` alike. The ``mpc_*``
    keys set :class:`~sitl_bridge.core.controller.MpcGains`: horizon (moves), prediction
    step (s, None = control step), weights q_angle (1/(rad^2 s)), q_rate (1/((rad/s)^2 s)),
    r (on (u/u_max)^2, 1/s), and whether to track the TD output. ``named``: the file's
    ``[controller]`` table gives ``name`` (then that controller flies unless a command line
    says otherwise; "best available" is only for a scenario that names none).
    """

    name: str = "adrc"
    wc: float = PAPER_WC_RAD_S
    b: float = PAPER_B
    wc_yaw: float = 10.0
    b_yaw: float = NOMINAL.b_yaw
    td_wn: float = 20.0
    policy: str | None = None
    mpc_horizon: int = DEFAULT_HORIZON
    mpc_pred_dt_s: float | None = None
    mpc_q_angle: float = DEFAULT_Q_ANGLE
    mpc_q_rate: float = DEFAULT_Q_RATE
    mpc_r: float = DEFAULT_R
    mpc_td: bool = False
    named: bool = False


@dataclass(frozen=True)
class Scenario:
    """A complete scenario. ``commands`` are per-axis profiles; ``thrust`` steps are 0..1."""

    name: str
    description: str = ""
    duration_s: float = 5.0
    seed: int = 0
    sim: SimConfig = field(default_factory=SimConfig)
    payload: PayloadConfig = field(default_factory=PayloadConfig)
    disturbances: tuple[TorqueWindow, ...] = ()
    wind: WindConfig = field(default_factory=WindConfig)
    commands: tuple[StepsCommand | SweepCommand, ...] = ()
    thrust_steps: tuple[tuple[float, float], ...] | None = None
    controller: ControllerConfig = field(default_factory=ControllerConfig)
    source: str = "<memory>"
    provenance: tuple[tuple[str, str], ...] = ()
    realism: RealismConfig = field(default_factory=RealismConfig)
    twin: VehicleTwin | None = None  # the airframe flown (None: Table 1's); [payload] scales multiply it

    @property
    def commanded_axes(self) -> tuple[int, ...]:
        """Indices (0 roll, 1 pitch, 2 yaw) of the axes with a command, sorted."""
        return tuple(sorted({c.axis for c in self.commands}))

    @property
    def n_control_steps(self) -> int:
        """Number of control steps in the scenario."""
        return int(round(self.duration_s * self.sim.control_rate_hz))
