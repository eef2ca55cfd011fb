"""Scenario files: TOML -> :class:`~sitl_bridge.scenario.Scenario`, validated at load time.

Degrees appear only here, at the edge (``from_deg``, ``amplitude_deg``, step angles) and are
converted to radians once. Every error names the file and the key, as one line
(:class:`ScenarioError`); an unknown key (with the closest known one suggested), a wrong
type or a bad value is an error. The checks common to every configuration file (size,
encoding, nesting, array and string sizes, types, NaN/inf, unknown keys) are
:mod:`sitl_bridge.schema`'s; this module holds what a scenario's keys mean and may be, one
loader per section (``_load_sim``, ``_load_payload``, ...), composed by
:func:`scenario_from_dict`.

Limits on the file itself: at most :data:`MAX_FILE_BYTES`, UTF-8 text without NUL bytes,
tables and arrays nested at most :data:`MAX_NESTING` deep, arrays of at most
:data:`MAX_ARRAY_ITEMS` items, strings of at most :data:`MAX_STRING_CHARS` characters;
``duration_s`` at most :data:`MAX_DURATION_S` and at most :data:`MAX_CONTROL_STEPS` control
steps (the run's trace is kept in memory). NaN and +-inf are refused in every numeric field.
The scenario ``name`` names the output folder ``runs/<name>-<controller>``, so it must be a
safe file-name component (:func:`check_name`).

The scenario model (:class:`Scenario` and its parts, :class:`ScenarioError`,
:func:`check_name`) lives in :mod:`sitl_bridge.scenario` and is importable from here too.
"""

from __future__ import annotations

import csv
import io
import math
from pathlib import Path

from sitl_bridge.core.controller import PAPER_B, PAPER_WC_RAD_S
from sitl_bridge.core.mpc import DEFAULT_HORIZON, DEFAULT_Q_ANGLE, DEFAULT_Q_RATE, DEFAULT_R
from sitl_bridge.core.params import NOMINAL
from sitl_bridge.core.profiles import StepsCommand, SweepCommand, TorqueWindow
from sitl_bridge.fileio import FileRefusedError, read_regular
from sitl_bridge.paths import scenarios_dir
from sitl_bridge.scenario import (
    AXIS_INDEX,
    CONTROLLERS,
    MAX_NAME_CHARS,
    TURBULENCE,
    ControllerConfig,
    PayloadConfig,
    Scenario,
    ScenarioError,
    SimConfig,
    WindConfig,
    check_name,
)
from sitl_bridge.schema import (
    MAX_ARRAY_ITEMS,
    MAX_NESTING,
    MAX_STRING_CHARS,
    Table,
    check_shape,
    is_number,
    is_real,
    read_toml,
    short,
)
from sitl_bridge.sim.realism import RealismConfig, RealismError, realism_from_dict

__all__ = [
    "AXIS_INDEX", "CONTROLLERS", "MAX_ARRAY_ITEMS", "MAX_CONTROL_STEPS", "MAX_DURATION_S", "MAX_FILE_BYTES", "MAX_NAME_CHARS",
    "MAX_NESTING", "MAX_STRING_CHARS", "MPC_HORIZON_MAX", "PROVENANCE_KEYS", "SERIES_COLUMNS", "TURBULENCE",
    "ControllerConfig", "PayloadConfig", "Scenario", "ScenarioError", "SimConfig", "WindConfig",
    "check_name", "load_scenario", "resolve_scenario_path", "scenario_from_dict",
]  # fmt: skip

#: Largest MPC horizon a scenario may ask for (the condensed QP is dense: N^2 / 2 entries).
MPC_HORIZON_MAX = 200
#: Largest scenario file read, bytes.
MAX_FILE_BYTES = 1 << 20
#: Longest scenario, s.
MAX_DURATION_S = 3600.0
#: Most control steps of a scenario (3600 s at 1 kHz); every step is a row of the trace.
MAX_CONTROL_STEPS = 3_600_000
#: Keys of a scenario's ``[provenance]`` table (strings): where a scenario made from a
#: recorded flight came from.
PROVENANCE_KEYS = ("source", "sha256", "format", "segment", "from_s", "to_s", "licence", "tool", "note")
#: Columns a series file may hold besides ``t_s`` (angles in degrees, thrust 0..1).
SERIES_COLUMNS = ("roll_deg", "pitch_deg", "yaw_deg", "thrust")
#: Largest series file, bytes (3.6 million rows of two numbers fit in about 90 MB).
MAX_SERIES_FILE_BYTES = 128 << 20

TOP_KEYS = ("name", "description", "duration_s", "seed", "sim", "payload", "disturbance", "wind", "command", "controller",
            "provenance", "realism", "twin")  # fmt: skip
SIM_KEYS = ("physics_rate_hz", "control_rate_hz", "initial_altitude_m", "initial_attitude_deg", "rotor_time_constant_s",
            "divergence_deg")  # fmt: skip
PAYLOAD_KEYS = ("mass_scale", "inertia_scale", "cg_offset_m", "inertia_axis_scale")
DISTURBANCE_KEYS = ("start_s", "end_s", "shape", "torque_nm")
WIND_KEYS = ("speed_m_s", "from_deg", "turbulence")
COMMAND_KEYS = ("axis", "kind", "steps", "start_s", "duration_s", "f0_hz", "f1_hz", "amplitude_deg", "file", "column")
CONTROLLER_KEYS = ("name", "wc", "b", "wc_yaw", "b_yaw", "td_wn", "policy",
                   "mpc_horizon", "mpc_pred_dt_s", "mpc_q_angle", "mpc_q_rate", "mpc_r", "mpc_td")  # fmt: skip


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
    data = _with_includes(path, read_toml(path, src, ScenarioError, "scenario", MAX_FILE_BYTES), src)
    for override in overrides:
        opath = Path(override)
        osrc = str(opath)
        if not opath.is_file():
            raise ScenarioError(f"{osrc}: override file not found")
        patch = read_toml(opath, osrc, ScenarioError, "scenario", MAX_FILE_BYTES)
        check_shape(patch, osrc, ScenarioError)
        data = _merge(data, patch)
    if not overrides:
        return scenario_from_dict(data, src)
    try:
        return scenario_from_dict(data, src)
    except ScenarioError as exc:
        raise ScenarioError(f"{exc} (with overrides {', '.join(str(o) for o in overrides)})") from None


#: Deepest chain of ``include`` files.
MAX_INCLUDE_DEPTH = 4


def _with_includes(path: Path, data: dict, src: str, depth: int = 0) -> dict:
    """``data`` merged over the fragment its ``include`` key names (a path relative to the file).

    A fragment (e.g. ``scenarios/presets/realistic.toml``) is a partial scenario: the including
    file's values win, tables merge key by key.
    """
    inc = data.pop("include", None)
    if inc is None:
        return data
    if not isinstance(inc, str):
        raise ScenarioError(f"{src}: include: expected a path string, got {type(inc).__name__}")
    if depth >= MAX_INCLUDE_DEPTH:
        raise ScenarioError(f"{src}: include: more than {MAX_INCLUDE_DEPTH} nested includes")
    ipath = (path.parent / inc).resolve()
    if not ipath.is_file():
        raise ScenarioError(f"{src}: include: {inc}: no such file (relative to {path.parent})")
    isrc = str(ipath)
    base = _with_includes(ipath, read_toml(ipath, isrc, ScenarioError, "scenario", MAX_FILE_BYTES), isrc, depth + 1)
    check_shape(base, isrc, ScenarioError)
    return _merge(base, data)


def _merge(base: dict, patch: dict) -> dict:
    """``patch`` over ``base``: tables merge recursively, other values replace."""
    out = dict(base)
    for key, value in patch.items():
        if isinstance(value, dict) and isinstance(out.get(key), dict):
            out[key] = _merge(out[key], value)
        else:
            out[key] = value
    return out


def scenario_from_dict(data: dict, src: str = "<memory>") -> Scenario:
    """Validate a parsed TOML document (see :func:`load_scenario`): one loader per section."""
    check_shape(data, src, ScenarioError)
    top = Table(data, "", src, TOP_KEYS, ScenarioError)
    name = top.get("name", str)
    why = check_name(name)
    if why:
        raise top.err("name", f"{why} (got {short(name)})")
    description = top.get("description", str, "")
    duration_s = top.get("duration_s", float, 5.0, lambda v: 0.0 < v <= MAX_DURATION_S, f"must be in (0, {MAX_DURATION_S:g}] s")
    seed = top.get("seed", int, 0, lambda s: 0 <= s < 2**32, "must be in 0..2^32-1")
    sim = _load_sim(top, duration_s)
    payload = _load_payload(top.table("payload", PAYLOAD_KEYS))
    disturbances = tuple(_load_disturbance(t) for t in top.tables("disturbance", DISTURBANCE_KEYS))
    wind = _load_wind(top.table("wind", WIND_KEYS))
    commands, thrust_steps = _load_commands(top.tables("command", COMMAND_KEYS), src)
    controller = _load_controller(top.table("controller", CONTROLLER_KEYS), sim.control_dt_s)
    provenance = _load_provenance(top.table("provenance", PROVENANCE_KEYS))
    realism = _load_realism(top, sim)
    scenario = Scenario(
        name=name,
        description=description,
        duration_s=duration_s,
        seed=seed,
        sim=sim,
        payload=payload,
        disturbances=disturbances,
        wind=wind,
        commands=commands,
        thrust_steps=thrust_steps,
        controller=controller,
        source=src,
        provenance=provenance,
        realism=realism,
    )
    return _with_twin(top, scenario, src)


def _with_twin(top: Table, scenario: Scenario, src: str) -> Scenario:
    """``twin = "NAME.twin.json"`` (relative to the file): the identified vehicle is the airframe."""
    value = top.get("twin", str, None)
    if value is None:
        return scenario
    from sitl_bridge.twin import TwinError, apply_twin, load_twin, resolve_twin_path

    try:
        return apply_twin(scenario, load_twin(resolve_twin_path(value, src)))
    except TwinError as exc:
        raise top.err("twin", str(exc)) from None


def _load_sim(top: Table, duration_s: float) -> SimConfig:
    """``[sim]``: rates (and the run's size in control steps, reported on ``duration_s``)."""
    s = top.table("sim", SIM_KEYS)
    phys = s.get("physics_rate_hz", int, 1000, lambda v: 50 <= v <= 10000, "must be in 50..10000")
    ctrl = s.get("control_rate_hz", int, phys, lambda v: 10 <= v <= phys, f"must be in 10..physics_rate_hz ({phys})")
    if phys % ctrl:
        raise s.err("control_rate_hz", f"physics_rate_hz ({phys}) must be a multiple of it (got {ctrl})")
    if duration_s * ctrl > MAX_CONTROL_STEPS:
        raise top.err(
            "duration_s",
            f"{duration_s:g} s at {ctrl} Hz is {duration_s * ctrl:.0f} control steps (at most {MAX_CONTROL_STEPS})",
        )
    return SimConfig(
        physics_rate_hz=phys,
        control_rate_hz=ctrl,
        initial_altitude_m=s.get("initial_altitude_m", float, 10.0, lambda v: 0.0 <= v <= 10000.0, "must be in 0..10000"),
        initial_attitude_rad=_initial_attitude(s),
        rotor_time_constant_s=s.get(
            "rotor_time_constant_s", float, NOMINAL.rotor_time_constant_s, lambda v: 0.0 < v <= 1.0, "must be in (0, 1]"
        ),
        divergence_deg=s.get("divergence_deg", float, 60.0, lambda v: 0.0 < v <= 180.0, "must be in (0, 180]"),
    )


def _initial_attitude(s: Table) -> tuple[float, float, float]:
    roll, pitch, yaw = s.vector("initial_attitude_deg", 3, (0.0, 0.0, 0.0))
    if abs(roll) > 60.0 or abs(pitch) > 60.0 or abs(yaw) > 360.0:
        raise s.err("initial_attitude_deg", "roll and pitch must be within +-60 deg, yaw within +-360 deg")
    return math.radians(roll), math.radians(pitch), math.radians(yaw)


def _load_payload(p: Table) -> PayloadConfig:
    """``[payload]``: k_m, k_J, CG offset (m, FRD)."""
    payload = PayloadConfig(
        mass_scale=p.get(
            "mass_scale", float, 1.0, lambda v: 0.2 <= v <= 2.2, "must be in 0.2..2.2 (the rotors lift 2.29 x nominal)"
        ),
        inertia_scale=p.get("inertia_scale", float, 1.0, lambda v: 0.2 <= v <= 5.0, "must be in 0.2..5"),
        cg_offset_m=p.vector("cg_offset_m", 3, [0.0, 0.0, 0.0]),
        inertia_axis_scale=tuple(p.vector("inertia_axis_scale", 3, [1.0, 1.0, 1.0])),
    )
    if max(abs(x) for x in payload.cg_offset_m) > 0.2:
        raise p.err("cg_offset_m", "each component must be within 0.2 m")
    if not all(0.2 <= payload.inertia_scale * k <= 5.0 for k in payload.inertia_axis_scale):
        raise p.err("inertia_axis_scale", "each factor times inertia_scale must be in 0.2..5 (Jxx, Jyy, Jzz apart)")
    return payload


def _load_disturbance(ds: Table) -> TorqueWindow:
    """One ``[[disturbance]]``: a body-torque window (s, N m, FRD)."""
    start = ds.get("start_s", float, check=lambda v: v >= 0, msg="must be >= 0")
    end = ds.get("end_s", float, check=lambda v: v > start, msg=f"must be > start_s ({start})")
    shape = ds.get("shape", str, "step", lambda v: v in ("step", "one-minus-cosine"), msg="must be 'step' or 'one-minus-cosine'")
    torque = ds.vector("torque_nm", 3)
    if max(abs(x) for x in torque) > 5.0:
        raise ds.err("torque_nm", "each component must be within 5 N m")
    return TorqueWindow(start, end, shape, torque)


def _load_wind(w: Table) -> WindConfig:
    """``[wind]``: steady wind (m/s, from deg -> rad) and turbulence level."""
    return WindConfig(
        speed_m_s=w.get("speed_m_s", float, 0.0, lambda v: 0.0 <= v <= 40.0, "must be in 0..40"),
        from_rad=math.radians(w.get("from_deg", float, 0.0, lambda v: -360.0 <= v <= 360.0, "must be in -360..360")),
        turbulence=w.get("turbulence", str, "none", lambda v: v in TURBULENCE, f"must be one of {', '.join(TURBULENCE)}"),
    )


def _load_commands(tables: list[Table], src: str) -> tuple[tuple[StepsCommand | SweepCommand, ...], tuple | None]:
    """Every ``[[command]]``: attitude profiles (rad) and the thrust steps (0..1) if any."""
    commands: list[StepsCommand | SweepCommand] = []
    thrust_steps = None
    for cs in tables:
        axis = cs.get("axis", str, check=lambda v: v in (*AXIS_INDEX, "thrust"), msg="must be roll, pitch, yaw or thrust")
        kind = cs.get(
            "kind", str, "steps", lambda v: v in ("steps", "sweep", "series"), msg="must be 'steps', 'sweep' or 'series'"
        )
        if kind == "sweep":
            if axis == "thrust":
                raise cs.err("kind", "thrust takes only 'steps' or 'series'")
            commands.append(_load_sweep(cs, AXIS_INDEX[axis]))
            continue
        pairs = _load_pairs(cs, kind, src)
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
    return tuple(commands), thrust_steps


def _load_pairs(cs: Table, kind: str, src: str) -> list[tuple[float, float]]:
    """``kind = "steps"`` or ``"series"``: checked [t_s, value] pairs, times non-decreasing."""
    raw = cs.get("steps", list) if kind == "steps" else _series_pairs(cs, src)
    pairs = []
    for j, pair in enumerate(raw):
        if not (isinstance(pair, list) and len(pair) == 2 and all(is_real(x) for x in pair)):
            raise cs.err("steps", f"item {j} must be a [t_s, value] pair of numbers, got {short(pair)}")
        if not all(is_number(x) for x in pair):
            raise cs.err("steps", f"item {j} must be finite, got {short(pair)}")
        pairs.append((float(pair[0]), float(pair[1])))
    if not pairs:
        raise cs.err("steps", "needs at least one [t_s, value] pair")
    if any(b[0] < a[0] for a, b in zip(pairs, pairs[1:])):
        raise cs.err("steps" if kind == "steps" else "file", "times must be non-decreasing")
    return pairs


def _load_sweep(cs: Table, axis: int) -> SweepCommand:
    """``kind = "sweep"``: a linear chirp (s, Hz, deg -> rad)."""
    start = cs.get("start_s", float, 0.0, lambda v: v >= 0, "must be >= 0")
    dur = cs.get("duration_s", float, check=_positive, msg="must be > 0")
    f0 = cs.get("f0_hz", float, check=lambda v: v >= 0, msg="must be >= 0")
    f1 = cs.get("f1_hz", float, check=lambda v: 0 <= v <= 100, msg="must be in 0..100")
    amp = cs.get("amplitude_deg", float, check=lambda v: 0 < v <= 45, msg="must be in (0, 45]")
    return SweepCommand(axis, start, dur, f0, f1, math.radians(amp))


def _load_controller(cc: Table, ctrl_dt_s: float) -> ControllerConfig:
    """``[controller]``: the controller's name and gains (rad/s, (rad/s^2)/N), MPC weights."""
    controller = ControllerConfig(
        named="name" in cc,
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
    return controller


def _load_realism(top: Table, sim: SimConfig) -> RealismConfig:
    """``[realism]``: sensors, estimator, delay, actuators, battery, events (``sitl_bridge.sim.realism``)."""
    src = top.src
    try:
        realism = realism_from_dict(top.get("realism", dict, {}), src)
    except RealismError as exc:
        raise ScenarioError(str(exc)) from None
    ctrl = sim.control_rate_hz
    if realism.imu is not None and ctrl % realism.imu.sample_rate_hz:
        raise ScenarioError(
            f"{src}: realism.imu.sample_rate_hz: control_rate_hz ({ctrl}) must be a multiple of it"
            f" (got {realism.imu.sample_rate_hz})"
        )
    return realism


def _load_provenance(section: Table) -> tuple[tuple[str, str], ...]:
    """``[provenance]``: where a scenario made from a recorded flight came from (strings)."""
    return tuple((key, section.get(key, str)) for key in PROVENANCE_KEYS if key in section)


def _series_pairs(section: Table, src: str) -> list[list[float]]:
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
