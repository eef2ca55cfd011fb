"""Scenario files: TOML -> frozen dataclasses, validated at load time.

Degrees appear only here, at the edge (``from_deg``, ``amplitude_deg``, step angles) and are
converted to radians once. Every error names the file and the key, as one line
(:class:`ScenarioError`); an unknown key (with the closest known one suggested), a wrong
type or a bad value is an error.

Limits on the file itself, checked before or while parsing so that a hostile or broken file
costs neither memory nor time: at most :data:`MAX_FILE_BYTES`, UTF-8 text without NUL bytes,
tables and arrays nested at most :data:`MAX_NESTING` deep, arrays of at most
:data:`MAX_ARRAY_ITEMS` items, strings of at most :data:`MAX_STRING_CHARS` characters;
``duration_s`` at most :data:`MAX_DURATION_S` and at most :data:`MAX_CONTROL_STEPS` control
steps (the run's trace is kept in memory). NaN and +-inf are refused in every numeric field.
The scenario ``name`` names the output folder ``runs/<name>-<controller>``, so it must be a
safe file-name component (:func:`check_name`).
"""

from __future__ import annotations

import csv
import difflib
import io
import math
import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from sitl_bridge.core.controller import PAPER_B, PAPER_WC_RAD_S
from sitl_bridge.core.mpc import DEFAULT_HORIZON, DEFAULT_Q_ANGLE, DEFAULT_Q_RATE, DEFAULT_R
from sitl_bridge.core.params import NOMINAL
from sitl_bridge.core.profiles import StepsCommand, SweepCommand, TorqueWindow
from sitl_bridge.fileio import FileRefusedError, read_regular
from sitl_bridge.paths import scenarios_dir

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover - Python 3.10
    import tomli as tomllib

AXIS_INDEX = {"roll": 0, "pitch": 1, "yaw": 2}
TURBULENCE = ("none", "light", "moderate", "severe")
CONTROLLERS = ("adrc", "pid", "mpc", "ddpg-adrc")
#: Largest MPC horizon a scenario may ask for (the condensed QP is dense: N^2 / 2 entries).
MPC_HORIZON_MAX = 200


#: Largest scenario file read, bytes.
MAX_FILE_BYTES = 1 << 20
#: Deepest nesting of tables and arrays (the schema needs 3: command -> steps -> pair).
MAX_NESTING = 8
#: Most items in one array (a 1 kHz step list of an hour would be 3.6 M: use a sweep).
MAX_ARRAY_ITEMS = 10_000
#: Longest string value, characters.
MAX_STRING_CHARS = 4096
#: Longest scenario, s.
MAX_DURATION_S = 3600.0
#: Most control steps of a scenario (3600 s at 1 kHz); every step is a row of the trace.
MAX_CONTROL_STEPS = 3_600_000
#: Longest scenario name (it becomes a folder name).
MAX_NAME_CHARS = 64
_NAME_FORBIDDEN = set('/\\<>:"|?*')


class ScenarioError(ValueError):
    """A scenario file is malformed; the message is one line naming file and key."""

    def __init__(self, message: str) -> None:
        super().__init__(" ".join(str(message).split()) if ("\n" in message or "\r" in message) else message)


def _short(v: Any, limit: int = 60) -> str:
    """repr of a value for a message, cut to ``limit`` characters."""
    r = repr(v)
    return r if len(r) <= limit else r[: limit - 3] + "..."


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
    """k_m, k_J and CG offset (m, FRD) of the payload."""

    mass_scale: float = 1.0
    inertia_scale: float = 1.0
    cg_offset_m: tuple[float, float, float] = (0.0, 0.0, 0.0)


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
    r (on (u/u_max)^2, 1/s), and whether to track the TD output.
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

    @property
    def commanded_axes(self) -> tuple[int, ...]:
        """Indices (0 roll, 1 pitch, 2 yaw) of the axes with a command, sorted."""
        return tuple(sorted({c.axis for c in self.commands}))

    @property
    def n_control_steps(self) -> int:
        """Number of control steps in the scenario."""
        return int(round(self.duration_s * self.sim.control_rate_hz))


class _Section:
    """Typed access to one TOML table with a fixed set of known keys.

    Unknown keys are refused at once, before any key is read, so that a misspelt key is
    reported as itself (with the closest known key suggested) rather than as the key it
    replaced being missing.
    """

    def __init__(self, data: Any, where: str, src: str, known: tuple[str, ...]) -> None:
        if not isinstance(data, dict):
            raise ScenarioError(f"{src}: {where or 'top level'}: expected a table, got {type(data).__name__}")
        self.data = data
        self.where = where
        self.src = src
        self.known = known
        self.used: set[str] = set()
        unknown = [k for k in data if k not in known]
        if unknown:
            key = unknown[0]
            close = difflib.get_close_matches(key, known, n=1, cutoff=0.6)
            hint = f" (did you mean {close[0]!r}?)" if close else f" (known: {', '.join(known)})"
            raise self.err(key if len(key) <= 40 else key[:37] + "...", "unknown key" + hint)

    def err(self, key: str, msg: str) -> ScenarioError:
        loc = f"{self.where}.{key}" if self.where else key
        return ScenarioError(f"{self.src}: {loc}: {msg}")

    def get(self, key: str, kind: type | tuple, default: Any = ..., check=None, msg: str = "") -> Any:
        assert key in self.known, f"schema bug: {key!r} not declared for {self.where or 'top level'}"
        self.used.add(key)
        if key not in self.data:
            if default is ...:
                raise self.err(key, "required key is missing")
            return default
        v = self.data[key]
        if kind is float and isinstance(v, int) and not isinstance(v, bool):
            try:
                v = float(v)
            except OverflowError:
                raise self.err(key, f"number too large ({len(str(abs(v)))} digits)") from None
        if not isinstance(v, kind) or (isinstance(v, bool) and kind is not bool):
            want = kind.__name__ if isinstance(kind, type) else "/".join(k.__name__ for k in kind)
            raise self.err(key, f"expected {want}, got {type(v).__name__} {_short(v)}")
        if isinstance(v, float) and not math.isfinite(v):
            raise self.err(key, f"must be finite, got {v!r}")
        if check is not None and not check(v):
            raise self.err(key, f"{msg} (got {_short(v)})")
        return v

    def vector3(self, key: str, default: Any = ...) -> tuple[float, float, float]:
        v = self.get(key, list, default)
        if not (isinstance(v, (list, tuple)) and len(v) == 3 and all(_is_real(x) for x in v)):
            raise self.err(key, f"expected 3 numbers, got {_short(v)}")
        if not all(_is_num(x) for x in v):
            raise self.err(key, f"every component must be finite, got {_short(v)}")
        return (float(v[0]), float(v[1]), float(v[2]))

    def finish(self) -> None:
        """Nothing left to check (unknown keys are refused on construction); kept for clarity."""
        assert self.used <= set(self.known)


def _is_real(x: Any) -> bool:
    """An int or float (not a bool), finite or not."""
    return isinstance(x, (int, float)) and not isinstance(x, bool)


def _is_num(x: Any) -> bool:
    """A finite int or float (not a bool) that fits a float."""
    if not _is_real(x):
        return False
    try:
        return math.isfinite(float(x))
    except OverflowError:
        return False


def _check_shape(data: Any, src: str) -> None:
    """Refuse deep nesting, huge arrays and huge strings (iteratively: no recursion)."""
    stack: list[tuple[Any, str, int]] = [(data, "", 0)]
    while stack:
        v, where, depth = stack.pop()
        loc = where or "top level"
        if isinstance(v, dict):
            if depth >= MAX_NESTING:
                raise ScenarioError(f"{src}: {loc}: nested deeper than {MAX_NESTING} levels")
            for k, x in v.items():
                stack.append((x, f"{where}.{k}" if where else str(k), depth + 1))
        elif isinstance(v, list):
            if depth >= MAX_NESTING:
                raise ScenarioError(f"{src}: {loc}: nested deeper than {MAX_NESTING} levels")
            if len(v) > MAX_ARRAY_ITEMS:
                raise ScenarioError(f"{src}: {loc}: array of {len(v)} items (at most {MAX_ARRAY_ITEMS})")
            for i, x in enumerate(v):
                stack.append((x, f"{where}[{i}]", depth + 1))
        elif isinstance(v, str) and len(v) > MAX_STRING_CHARS:
            raise ScenarioError(f"{src}: {loc}: string of {len(v)} characters (at most {MAX_STRING_CHARS})")


def _positive(x: float) -> bool:
    return x > 0


def resolve_scenario_path(name_or_path: str | Path) -> Path:
    """A path to a TOML file, or the name of a shipped scenario (``paper-step``)."""
    p = Path(name_or_path)
    if p.suffix == ".toml" or p.exists():
        if not p.is_file():
            raise ScenarioError(f"{p}: no such scenario file")
        return p
    shipped = scenarios_dir() / f"{name_or_path}.toml"
    if shipped.is_file():
        return shipped
    names = ", ".join(sorted(x.stem for x in scenarios_dir().glob("*.toml")))
    raise ScenarioError(f"{name_or_path}: not a file and not a shipped scenario ({names})")


def load_scenario(name_or_path: str | Path, overrides: tuple[str | Path, ...] = ()) -> Scenario:
    """Load and validate a scenario file or shipped scenario name.

    ``overrides`` are partial scenario files (e.g. the ``identify.toml`` of
    ``sitl-bridge identify``) merged over it in order: tables merge key by key, every other
    value replaces the scenario's; the result is validated as a whole, and an error names
    the overrides too.
    """
    path = resolve_scenario_path(name_or_path)
    src = str(path)
    data = _read_toml(path, src)
    for override in overrides:
        opath = Path(override)
        osrc = str(opath)
        if not opath.is_file():
            raise ScenarioError(f"{osrc}: override file not found")
        patch = _read_toml(opath, osrc)
        _check_shape(patch, osrc)
        data = _merge(data, patch)
    if not overrides:
        return scenario_from_dict(data, src)
    try:
        return scenario_from_dict(data, src)
    except ScenarioError as exc:
        raise ScenarioError(f"{exc} (with overrides {', '.join(str(o) for o in overrides)})") from None


def _merge(base: dict, patch: dict) -> dict:
    """``patch`` over ``base``: tables merge recursively, other values replace."""
    out = dict(base)
    for key, value in patch.items():
        if isinstance(value, dict) and isinstance(out.get(key), dict):
            out[key] = _merge(out[key], value)
        else:
            out[key] = value
    return out


def _read_toml(path: Path, src: str) -> dict:
    """A TOML file's document, refusing files that are too large, binary or not UTF-8."""
    try:
        with path.open("rb") as fh:
            raw = fh.read(MAX_FILE_BYTES + 1)
    except OSError as exc:
        raise ScenarioError(f"{src}: cannot read: {exc.strerror or exc}") from None
    if len(raw) > MAX_FILE_BYTES:
        raise ScenarioError(f"{src}: file larger than {MAX_FILE_BYTES} bytes: not a scenario")
    if raw[:2] in (b"\xff\xfe", b"\xfe\xff"):
        raise ScenarioError(f"{src}: not UTF-8 text (UTF-16/32 byte-order mark): save the file as UTF-8")
    nul = raw.find(b"\0")
    if nul >= 0:
        raise ScenarioError(f"{src}: binary file (NUL byte at offset {nul}): not a scenario")
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise ScenarioError(f"{src}: not UTF-8 text (byte 0x{raw[exc.start]:02x} at offset {exc.start})") from None
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ScenarioError(f"{src}: invalid TOML: {exc}") from None
    except RecursionError:
        raise ScenarioError(f"{src}: invalid TOML: nested too deeply") from None
    return data


def scenario_from_dict(data: dict, src: str = "<memory>") -> Scenario:
    """Validate a parsed TOML document (see :func:`load_scenario`)."""
    _check_shape(data, src)
    top = _Section(
        data,
        "",
        src,
        (
            "name", "description", "duration_s", "seed", "sim", "payload", "disturbance", "wind", "command", "controller",
            "provenance",
        ),
    )
    name = top.get("name", str)
    why = check_name(name)
    if why:
        raise top.err("name", f"{why} (got {_short(name)})")
    description = top.get("description", str, "")
    duration_s = top.get("duration_s", float, 5.0, lambda v: 0.0 < v <= MAX_DURATION_S, f"must be in (0, {MAX_DURATION_S:g}] s")
    seed = top.get("seed", int, 0, lambda s: 0 <= s < 2**32, "must be in 0..2^32-1")

    s = _Section(
        top.get("sim", dict, {}),
        "sim",
        src,
        (
            "physics_rate_hz", "control_rate_hz", "initial_altitude_m", "initial_attitude_deg", "rotor_time_constant_s",
            "divergence_deg",
        ),
    )
    phys = s.get("physics_rate_hz", int, 1000, lambda v: 50 <= v <= 10000, "must be in 50..10000")
    ctrl = s.get("control_rate_hz", int, phys, lambda v: 10 <= v <= phys, f"must be in 10..physics_rate_hz ({phys})")
    if phys % ctrl:
        raise s.err("control_rate_hz", f"physics_rate_hz ({phys}) must be a multiple of it (got {ctrl})")
    ctrl_dt_s = 1.0 / ctrl
    if duration_s * ctrl > MAX_CONTROL_STEPS:
        raise top.err(
            "duration_s",
            f"{duration_s:g} s at {ctrl} Hz is {duration_s * ctrl:.0f} control steps (at most {MAX_CONTROL_STEPS})",
        )
    sim = SimConfig(
        physics_rate_hz=phys,
        control_rate_hz=ctrl,
        initial_altitude_m=s.get("initial_altitude_m", float, 10.0, lambda v: 0.0 <= v <= 10000.0, "must be in 0..10000"),
        initial_attitude_rad=_initial_attitude(s),
        rotor_time_constant_s=s.get(
            "rotor_time_constant_s", float, NOMINAL.rotor_time_constant_s, lambda v: 0.0 < v <= 1.0, "must be in (0, 1]"
        ),
        divergence_deg=s.get("divergence_deg", float, 60.0, lambda v: 0.0 < v <= 180.0, "must be in (0, 180]"),
    )
    s.finish()

    p = _Section(top.get("payload", dict, {}), "payload", src, ("mass_scale", "inertia_scale", "cg_offset_m"))
    payload = PayloadConfig(
        mass_scale=p.get(
            "mass_scale", float, 1.0, lambda v: 0.2 <= v <= 2.2, "must be in 0.2..2.2 (the rotors lift 2.29 x nominal)"
        ),
        inertia_scale=p.get("inertia_scale", float, 1.0, lambda v: 0.2 <= v <= 5.0, "must be in 0.2..5"),
        cg_offset_m=p.vector3("cg_offset_m", [0.0, 0.0, 0.0]),
    )
    if max(abs(x) for x in payload.cg_offset_m) > 0.2:
        raise p.err("cg_offset_m", "each component must be within 0.2 m")
    p.finish()

    dists = []
    for i, d in enumerate(top.get("disturbance", list, [])):
        ds = _Section(d, f"disturbance[{i}]", src, ("start_s", "end_s", "shape", "torque_nm"))
        start = ds.get("start_s", float, check=lambda v: v >= 0, msg="must be >= 0")
        end = ds.get("end_s", float, check=lambda v, s0=start: v > s0, msg=f"must be > start_s ({start})")
        shape = ds.get(
            "shape", str, "step", lambda v: v in ("step", "one-minus-cosine"), msg="must be 'step' or 'one-minus-cosine'"
        )
        torque = ds.vector3("torque_nm")
        if max(abs(x) for x in torque) > 5.0:
            raise ds.err("torque_nm", "each component must be within 5 N m")
        ds.finish()
        dists.append(TorqueWindow(start, end, shape, torque))

    w = _Section(top.get("wind", dict, {}), "wind", src, ("speed_m_s", "from_deg", "turbulence"))
    wind = WindConfig(
        speed_m_s=w.get("speed_m_s", float, 0.0, lambda v: 0.0 <= v <= 40.0, "must be in 0..40"),
        from_rad=math.radians(w.get("from_deg", float, 0.0, lambda v: -360.0 <= v <= 360.0, "must be in -360..360")),
        turbulence=w.get("turbulence", str, "none", lambda v: v in TURBULENCE, f"must be one of {', '.join(TURBULENCE)}"),
    )
    w.finish()

    commands: list = []
    thrust_steps = None
    for i, c in enumerate(top.get("command", list, [])):
        cs = _Section(
            c,
            f"command[{i}]",
            src,
            ("axis", "kind", "steps", "start_s", "duration_s", "f0_hz", "f1_hz", "amplitude_deg", "file", "column"),
        )
        axis = cs.get("axis", str, check=lambda v: v in (*AXIS_INDEX, "thrust"), msg="must be roll, pitch, yaw or thrust")
        kind = cs.get(
            "kind", str, "steps", lambda v: v in ("steps", "sweep", "series"), msg="must be 'steps', 'sweep' or 'series'"
        )
        if kind in ("steps", "series"):
            raw = cs.get("steps", list) if kind == "steps" else _series_pairs(cs, src)
            pairs = []
            for j, pair in enumerate(raw):
                if not (isinstance(pair, list) and len(pair) == 2 and all(_is_real(x) for x in pair)):
                    raise cs.err("steps", f"item {j} must be a [t_s, value] pair of numbers, got {_short(pair)}")
                if not all(_is_num(x) for x in pair):
                    raise cs.err("steps", f"item {j} must be finite, got {_short(pair)}")
                pairs.append((float(pair[0]), float(pair[1])))
            if not pairs:
                raise cs.err("steps", "needs at least one [t_s, value] pair")
            if any(b[0] < a[0] for a, b in zip(pairs, pairs[1:])):
                raise cs.err("steps" if kind == "steps" else "file", "times must be non-decreasing")
            if axis == "thrust":
                if thrust_steps is not None:
                    raise cs.err("axis", "thrust is commanded twice")
                if not all(0.0 <= v <= 1.0 for _, v in pairs):
                    raise cs.err("steps", "thrust values are fractions in 0..1")
                thrust_steps = tuple(pairs)
            else:
                limit_deg = 360.0 if axis == "yaw" else 90.0
                if not all(abs(v) <= limit_deg for _, v in pairs):
                    raise cs.err("steps" if kind == "steps" else "file", f"{axis} angles must be within +-{limit_deg:g} deg")
                commands.append(StepsCommand(AXIS_INDEX[axis], tuple((t, math.radians(v)) for t, v in pairs)))
        else:
            if axis == "thrust":
                raise cs.err("kind", "thrust takes only 'steps' or 'series'")
            start = cs.get("start_s", float, 0.0, lambda v: v >= 0, "must be >= 0")
            dur = cs.get("duration_s", float, check=_positive, msg="must be > 0")
            f0 = cs.get("f0_hz", float, check=lambda v: v >= 0, msg="must be >= 0")
            f1 = cs.get("f1_hz", float, check=lambda v: 0 <= v <= 100, msg="must be in 0..100")
            amp = cs.get("amplitude_deg", float, check=lambda v: 0 < v <= 45, msg="must be in (0, 45]")
            commands.append(SweepCommand(AXIS_INDEX[axis], start, dur, f0, f1, math.radians(amp)))
        cs.finish()

    cc = _Section(
        top.get("controller", dict, {}),
        "controller",
        src,
        (
            "name", "wc", "b", "wc_yaw", "b_yaw", "td_wn", "policy",
            "mpc_horizon", "mpc_pred_dt_s", "mpc_q_angle", "mpc_q_rate", "mpc_r", "mpc_td",
        ),
    )  # fmt: skip
    controller = ControllerConfig(
        name=cc.get("name", str, "adrc", lambda v: v in CONTROLLERS, f"must be one of {', '.join(CONTROLLERS)}"),
        wc=cc.get("wc", float, PAPER_WC_RAD_S, lambda v: 0.5 <= v <= 200, "must be in 0.5..200 rad/s"),
        b=cc.get("b", float, PAPER_B, lambda v: 0.1 <= v <= 1000, "must be in 0.1..1000"),
        wc_yaw=cc.get("wc_yaw", float, 10.0, lambda v: 0.5 <= v <= 200, "must be in 0.5..200 rad/s"),
        b_yaw=cc.get("b_yaw", float, NOMINAL.b_yaw, lambda v: 0.1 <= v <= 1000, "must be in 0.1..1000"),
        td_wn=cc.get("td_wn", float, 20.0, lambda v: 0.5 <= v <= 500, "must be in 0.5..500 rad/s"),
        policy=cc.get("policy", str, None),
        mpc_horizon=cc.get(
            "mpc_horizon",
            int,
            DEFAULT_HORIZON,
            lambda v: 1 <= v <= MPC_HORIZON_MAX,
            f"must be an integer in 1..{MPC_HORIZON_MAX}",
        ),
        mpc_pred_dt_s=cc.get(
            "mpc_pred_dt_s",
            float,
            None,
            lambda v: ctrl_dt_s - 1e-12 <= v <= 0.1,
            f"must be in control step ({ctrl_dt_s:g} s)..0.1 s",
        ),
        mpc_q_angle=cc.get("mpc_q_angle", float, DEFAULT_Q_ANGLE, lambda v: 0.0 <= v <= 1e9, "must be in 0..1e9"),
        mpc_q_rate=cc.get("mpc_q_rate", float, DEFAULT_Q_RATE, lambda v: 0.0 <= v <= 1e9, "must be in 0..1e9"),
        mpc_r=cc.get("mpc_r", float, DEFAULT_R, lambda v: 1e-9 <= v <= 1e9, "must be in 1e-9..1e9 (> 0)"),
        mpc_td=cc.get("mpc_td", bool, False),
    )
    if controller.mpc_q_angle == 0.0:
        raise cc.err("mpc_q_angle", "must be > 0 (with no angle weight the MPC does not track)")
    cc.finish()
    provenance = _provenance(top, src)
    top.finish()
    return Scenario(
        name=name,
        description=description,
        duration_s=duration_s,
        seed=seed,
        sim=sim,
        payload=payload,
        disturbances=tuple(dists),
        wind=wind,
        commands=tuple(commands),
        thrust_steps=thrust_steps,
        controller=controller,
        source=src,
        provenance=provenance,
    )


#: Keys of a scenario's ``[provenance]`` table (strings): where a scenario made from a
#: recorded flight came from.
PROVENANCE_KEYS = ("source", "sha256", "format", "segment", "from_s", "to_s", "licence", "tool", "note")
#: Columns a series file may hold besides ``t_s`` (angles in degrees, thrust 0..1).
SERIES_COLUMNS = ("roll_deg", "pitch_deg", "yaw_deg", "thrust")
#: Largest series file, bytes (3.6 million rows of two numbers fit in about 90 MB).
MAX_SERIES_FILE_BYTES = 128 << 20


def _initial_attitude(section: _Section) -> tuple[float, float, float]:
    roll, pitch, yaw = section.vector3("initial_attitude_deg", (0.0, 0.0, 0.0))
    if abs(roll) > 60.0 or abs(pitch) > 60.0 or abs(yaw) > 360.0:
        raise section.err("initial_attitude_deg", "roll and pitch must be within +-60 deg, yaw within +-360 deg")
    return math.radians(roll), math.radians(pitch), math.radians(yaw)


def _series_pairs(section: _Section, src: str) -> list[list[float]]:
    """``kind = "series"``: [t_s, value] pairs read from a side CSV (``file``, ``column``).

    The file (relative to the scenario file's folder) has a header line with ``t_s`` and the
    columns of :data:`SERIES_COLUMNS`; values are held at their previous value between
    samples, like steps.
    """
    name = section.get("file", str)
    column = section.get("column", str, check=lambda v: v in SERIES_COLUMNS, msg=f"must be one of {', '.join(SERIES_COLUMNS)}")
    base = Path(src).parent if src != "<memory>" else Path.cwd()
    path = (base / name).resolve()
    try:
        # a regular file of bounded size only: a FIFO would hang the load, /dev/zero never end
        text = read_regular(path, MAX_SERIES_FILE_BYTES).decode("utf-8")
        reader = csv.reader(io.StringIO(text, newline=""))
        header = next(reader, None)
        if header is None or "t_s" not in header or column not in header:
            raise section.err("file", f"{path}: needs a header with t_s and {column}")
        it, iv = header.index("t_s"), header.index(column)
        pairs = []
        for line_no, row in enumerate(reader, start=2):
            if len(pairs) >= MAX_CONTROL_STEPS:
                raise section.err("file", f"{path}: more than {MAX_CONTROL_STEPS} samples")
            try:
                pairs.append([float(row[it]), float(row[iv])])
            except (IndexError, ValueError):
                raise section.err("file", f"{path}:{line_no}: not two numbers in columns t_s and {column}") from None
    except FileRefusedError as exc:
        raise section.err("file", str(exc)) from None
    except OSError as exc:
        raise section.err("file", f"cannot read {path}: {exc.strerror or exc}") from None
    except UnicodeDecodeError:
        raise section.err("file", f"{path}: not UTF-8 text") from None
    except csv.Error as exc:
        raise section.err("file", f"{path}: {exc}") from None
    return pairs


def _provenance(top: _Section, src: str) -> tuple[tuple[str, str], ...]:
    table = top.get("provenance", dict, {})
    section = _Section(table, "provenance", src, PROVENANCE_KEYS)
    out = tuple((key, section.get(key, str)) for key in PROVENANCE_KEYS if key in table)
    section.finish()
    return out
