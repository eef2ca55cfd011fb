"""JSBSim flight dynamics of the X quadrotor, in SI units.

This is the only module of the project that imports :mod:`jsbsim`, knows JSBSim property
names, feet, lbf and slugs. Everything it hands out is SI and radians, world frame NED, body
frame FRD (see :mod:`sitl_bridge.core.types`).

The plant is ``aircraft/quadrotor/quadrotor.xml`` (see :func:`sitl_bridge.paths.aircraft_dir`).
A bare ``fdm.run()`` of that model already contains the rotor model: command clip to
[0, 800] rad/s, first-order rotor lag (exact discrete solution, time constant settable at run
time), thrust ``C_T w^2`` at each rotor, yaw reaction torque ``C_M (w2^2 + w4^2 - w1^2 -
w3^2)``, the rotors' gyroscopic moment ``[J_r q Omega, -J_r p Omega, 0]`` and an external
disturbance torque. Per step Python only writes the four rotor commands (and the
disturbance torque when it changes) and reads the state.

JSBSim properties used as the model's interface (all defined in the XML):

``fcs/rotorN-cmd-rad_sec`` (N = 1..4)
    Rotor speed command, rad/s.
``propulsion/rotorN-rad_sec``
    Rotor speed after clip and lag, rad/s; it is also the lag's state.
``fcs/rotor-tau-sec``
    Rotor time constant, s.
``fcs/dist-moment-{x,y,z}-nm``
    Disturbance torque, N m, body FRD.
``model/ct-n-per-rad2_s2``, ``model/cm-nm-per-rad2_s2``, ``model/jr-kg_m2``, ``model/arm-m``,
``model/rotor-max-rad_sec``, ``model/drag-n-per-m_s``
    The plant's constants (read-only by convention).

Payload scenarios (mass scale, inertia scale, CG offset) cannot be applied through JSBSim
1.3.3 properties (the mass properties are read-only and the model has no point masses), so
for a non-nominal payload the model XML is rewritten with the scaled mass balance into a
temporary folder at construction, which :meth:`QuadrotorFDM.close` removes.

A payload picked up or dropped during a flight (``FDMConfig.payload_slot``) is one point mass
added to that rewritten model (weight 0 at the geometric centre); JSBSim recomputes mass, CG
and inertia from its point masses every frame, so :meth:`QuadrotorFDM.set_payload` writing
``inertia/pointmass-weight-lbs`` and ``inertia/pointmass-location-{X,Y,Z}-inches`` is a real
change of the plant. The nominal model (no slot) has no point mass at all.
"""

from __future__ import annotations

import logging
import math
import shutil
import tempfile
import weakref
import xml.etree.ElementTree as ET
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import jsbsim

from sitl_bridge.core.frames import euler_to_quat
from sitl_bridge.core.params import NOMINAL, QuadrotorParams
from sitl_bridge.core.types import VehicleState
from sitl_bridge.paths import aircraft_dir

__all__ = [
    "FDMConfig",
    "QuadrotorFDM",
    "FT_TO_M",
    "N_TO_LBF",
    "NM_TO_LBFFT",
    "SLUG_TO_KG",
    "SLUGFT2_TO_KGM2",
    "KT_TO_M_S",
    "TURBULENCE_LEVELS",
]

_LOG = logging.getLogger(__name__)
_new_tuple = tuple.__new__

#: Feet to metres (exact).
FT_TO_M = 0.3048
#: Newtons to pounds-force.
N_TO_LBF = 0.224808943
#: Newton metres to pound-force feet.
NM_TO_LBFFT = 0.737562149
#: Slugs to kilograms.
SLUG_TO_KG = 14.5939029
#: Slug square feet to kilogram square metres.
SLUGFT2_TO_KGM2 = 1.35581795
#: Knots to metres per second (exact).
KT_TO_M_S = 1852.0 / 3600.0

MODEL_NAME = "quadrotor"
#: Name of the point mass of ``FDMConfig.payload_slot``.
PAYLOAD_NAME = "payload"
#: Kilograms to pounds (mass; JSBSim's point mass weights are in lbs).
KG_TO_LB = 1.0 / 0.45359237
#: Metres to inches (exact).
M_TO_IN = 1.0 / 0.0254
# Properties of point mass 0 (JSBSim's index [0] is the bare name).
_PAYLOAD_WEIGHT = "inertia/pointmass-weight-lbs"
_PAYLOAD_LOCATION = tuple(f"inertia/pointmass-location-{a}-inches" for a in "XYZ")

#: Turbulence level -> (JSBSim Milspec severity index, wind speed at 20 ft AGL in knots).
#: MIL-F-8785C low-altitude model: light = probability of exceedance 1e-2 with W20 = 15 kt,
#: moderate = 1e-3 with 30 kt, severe = 1e-5 with 45 kt.
TURBULENCE_LEVELS: dict[str, tuple[int, float]] = {
    "none": (0, 0.0),
    "light": (3, 15.0),
    "moderate": (4, 30.0),
    "severe": (6, 45.0),
}
#: JSBSim's ``atmosphere/turb-type`` value of the Milspec (Dryden) turbulence model.
_TURB_TYPE_MILSPEC = 3

_ROTOR_CMD = tuple(f"fcs/rotor{i}-cmd-rad_sec" for i in range(1, 5))
_ROTOR_SPEED = tuple(f"propulsion/rotor{i}-rad_sec" for i in range(1, 5))
_DIST = ("fcs/dist-moment-x-nm", "fcs/dist-moment-y-nm", "fcs/dist-moment-z-nm")

# State properties, read in this order by QuadrotorFDM.state().
_STATE_PROPS = (
    "simulation/sim-time-sec",
    "position/from-start-neu-n-ft",
    "position/from-start-neu-e-ft",
    "position/h-agl-ft",
    "velocities/v-north-fps",
    "velocities/v-east-fps",
    "velocities/v-down-fps",
    "attitude/phi-rad",
    "attitude/theta-rad",
    "attitude/psi-rad",
    "velocities/p-rad_sec",
    "velocities/q-rad_sec",
    "velocities/r-rad_sec",
    "accelerations/a-pilot-x-ft_sec2",
    "accelerations/a-pilot-y-ft_sec2",
    "accelerations/a-pilot-z-ft_sec2",
    *_ROTOR_SPEED,
)


@dataclass(frozen=True)
class FDMConfig:
    """Configuration of one simulated flight.

    Attributes
    ----------
    physics_rate_hz : int
        Physics steps per second (JSBSim ``dt = 1 / physics_rate_hz``).
    initial_altitude_m : float
        Initial height of the CG above the ground, m.
    initial_attitude_rad : tuple of 3 float
        Initial roll, pitch, yaw (ZYX Euler), rad; at rest.
    initial_rotor_rad_s : float or None
        Initial speed (and command) of all four rotors, rad/s; ``None`` means the hover
        speed for the scaled mass and JSBSim's local gravity.
    mass_scale : float
        Payload mass scale k_m (plant mass = k_m * 1.4 kg).
    inertia_scale : float
        Payload inertia scale k_J applied to Jxx, Jyy, Jzz.
    inertia_axis_scale : tuple of 3 float
        Factors on Jxx, Jyy, Jzz on top of ``inertia_scale`` (a twin's per-axis b: roll, pitch
        and yaw inertia identified apart); the products of inertia take the geometric mean of
        their two axes' factors. (1, 1, 1): the tensor scaled as a whole, as before.
    cg_offset_m : tuple of 3 float
        CG position relative to the geometric centre (rotor plane centre), m, body FRD.
    rotor_time_constant_s : float
        First-order rotor lag time constant, s (> 0).
    wind_speed_m_s : float
        Steady horizontal wind speed, m/s.
    wind_from_rad : float
        Direction the wind blows FROM, rad clockwise from north (0: from the north, so it
        pushes the vehicle south).
    turbulence : str
        ``"none"``, ``"light"``, ``"moderate"`` or ``"severe"`` (Milspec/Dryden, see
        :data:`TURBULENCE_LEVELS`).
    seed : int
        Seed of JSBSim's random generator (turbulence); same seed, same trace.
    payload_slot : bool
        Give the model one point mass (weight 0 until :meth:`QuadrotorFDM.set_payload`), for
        payloads picked up or dropped during a flight. False: the model as before, bit for bit.
    """

    physics_rate_hz: int = 1000
    initial_altitude_m: float = 10.0
    initial_attitude_rad: tuple[float, float, float] = (0.0, 0.0, 0.0)
    initial_rotor_rad_s: float | None = None
    mass_scale: float = 1.0
    inertia_scale: float = 1.0
    cg_offset_m: tuple[float, float, float] = (0.0, 0.0, 0.0)
    rotor_time_constant_s: float = 0.0125
    wind_speed_m_s: float = 0.0
    wind_from_rad: float = 0.0
    turbulence: str = "none"
    seed: int = 0
    payload_slot: bool = False
    inertia_axis_scale: tuple[float, float, float] = (1.0, 1.0, 1.0)

    def __post_init__(self) -> None:
        if self.physics_rate_hz <= 0:
            raise ValueError("physics_rate_hz must be positive")
        if self.mass_scale <= 0.0 or self.inertia_scale <= 0.0:
            raise ValueError("mass_scale and inertia_scale must be positive")
        if self.rotor_time_constant_s <= 0.0:
            raise ValueError("rotor_time_constant_s must be positive")
        if self.turbulence not in TURBULENCE_LEVELS:
            raise ValueError(f"turbulence must be one of {sorted(TURBULENCE_LEVELS)}")
        if len(self.cg_offset_m) != 3:
            raise ValueError("cg_offset_m must have three components")
        if len(self.inertia_axis_scale) != 3 or not all(k > 0.0 for k in self.inertia_axis_scale):
            raise ValueError("inertia_axis_scale must have three positive components")

    @property
    def is_nominal_payload(self) -> bool:
        """True when the mass balance of the XML model is used unchanged."""
        return (self.mass_scale == 1.0 and self.inertia_scale == 1.0 and tuple(self.cg_offset_m) == (0.0, 0.0, 0.0)
                and tuple(self.inertia_axis_scale) == (1.0, 1.0, 1.0))  # fmt: skip

    @property
    def inertia_factors(self) -> tuple[float, float, float]:
        """Plant Jxx, Jyy, Jzz over the model's: ``inertia_scale`` times each axis' factor."""
        kx, ky, kz = (float(k) for k in self.inertia_axis_scale)
        return self.inertia_scale * kx, self.inertia_scale * ky, self.inertia_scale * kz

    @property
    def rewrites_model(self) -> bool:
        """True when the FDM flies a rewritten copy of the XML model (payload or payload slot)."""
        return self.payload_slot or not self.is_nominal_payload


def _write_scaled_model(src: Path, dst_aircraft_dir: Path, config: FDMConfig) -> None:
    """Write a copy of the model with the payload's mass balance.

    Parameters
    ----------
    src : pathlib.Path
        The nominal ``quadrotor.xml``.
    dst_aircraft_dir : pathlib.Path
        Aircraft folder to write ``quadrotor/quadrotor.xml`` into.
    config : FDMConfig
        Supplies mass scale, inertia scale and CG offset (m, FRD).
    """
    tree = ET.parse(src)
    mb = tree.getroot().find("mass_balance")
    if mb is None:
        raise ValueError(f"{src} has no <mass_balance>")
    kx, ky, kz = (float(k) for k in config.inertia_axis_scale)
    factors = {"ixx": kx, "iyy": ky, "izz": kz, "ixy": math.sqrt(kx * ky), "ixz": math.sqrt(kx * kz),
               "iyz": math.sqrt(ky * kz)}  # fmt: skip
    for tag, k in factors.items():
        el = mb.find(tag)
        if el is not None and el.text is not None:
            el.text = repr(float(el.text) * config.inertia_scale * k)
    wt = mb.find("emptywt")
    if wt is None or wt.text is None:
        raise ValueError(f"{src} has no <emptywt>")
    wt.text = repr(float(wt.text) * config.mass_scale)
    cg = mb.find("location")
    if cg is None or cg.get("unit", "IN").upper() != "M":
        raise ValueError(f"{src}: the CG <location> must be given in M")
    fx, fy, fz = (float(c) for c in config.cg_offset_m)
    # FRD body -> JSBSim structural frame (X aft, Y right, Z up).
    for axis, value in (("x", -fx), ("y", fy), ("z", -fz)):
        el = cg.find(axis)
        if el is None:
            raise ValueError(f"{src}: CG location lacks <{axis}>")
        el.text = repr(float(el.text or 0.0) + value)
    if config.payload_slot:
        pm = ET.SubElement(mb, "pointmass", name=PAYLOAD_NAME)
        ET.SubElement(pm, "weight", unit="LBS").text = "0"
        loc = ET.SubElement(pm, "location", unit="IN")
        for axis in ("x", "y", "z"):
            ET.SubElement(loc, axis).text = "0"
    out = dst_aircraft_dir / MODEL_NAME
    out.mkdir(parents=True, exist_ok=True)
    tree.write(out / f"{MODEL_NAME}.xml", encoding="utf-8", xml_declaration=True)


class QuadrotorFDM:
    """The quadrotor plant: JSBSim stepping with SI inputs and outputs.

    Parameters
    ----------
    config : FDMConfig
        Rates, initial conditions, payload, rotor time constant, wind and turbulence.
    params : QuadrotorParams
        The nominal parameters (the controller's model). The plant's constants live in the
        XML; they are compared with ``params`` at construction and a difference is logged as
        a warning (payload scales excepted). ``params`` does not change the plant.

    Notes
    -----
    Rotor numbering (FRD): 1 rear-right, 2 rear-left, 3 front-left, 4 front-right; 2 and 4
    spin counter-clockwise seen from above. A JSBSim ``run()`` advances ``1 /
    physics_rate_hz`` s. The wind only acts through a linear in-plane drag of 0.2 N/(m/s)
    through the CG: it pushes the vehicle but applies no attitude torque.

    JSBSim's ``run()`` integrates first the accelerations of the previous frame, so an input
    written before step k shows in the state read after step k + 1. The specific force
    (``ax/ay/az``) is JSBSim's ``accelerations/a-pilot-*`` at the EYEPOINT, the geometric
    centre (with a CG offset the accelerometer stays at the frame centre). The quaternion is
    computed from JSBSim's Euler angles (1.3.3 exposes no quaternion property). Positions
    are JSBSim's ``position/from-start-neu-*`` (north, east) and ``-h-agl`` (down).
    The initial point is latitude 0, longitude 0, ground at sea level, heading north.

    Attributes
    ----------
    state : callable
        ``state()`` -> :class:`~sitl_bridge.core.types.VehicleState`: the current state, SI.
    advance : callable
        ``advance(w1, w2, w3, w4, n=1)`` -> VehicleState: rotor speed commands (rad/s), ``n``
        physics steps, then ``state()``. Both are :func:`_plant_io`'s, the one state read.
    advance_speeds : callable
        ``advance`` writing the rotor speeds themselves (command and lag state), for an
        actuator model that computes the speeds (``sim.actuators``): the FDM's lag is skipped.
    """

    def __init__(self, config: FDMConfig = FDMConfig(), params: QuadrotorParams = NOMINAL) -> None:
        self._config = config
        self._params = params
        self._tmpdir: Path | None = None
        src_dir = aircraft_dir()
        src = src_dir / MODEL_NAME / f"{MODEL_NAME}.xml"
        if not src.is_file():
            raise FileNotFoundError(f"JSBSim model not found: {src}")
        if not config.rewrites_model:
            model_dir = src_dir
        else:
            self._tmpdir = Path(tempfile.mkdtemp(prefix="sitl_bridge_fdm_"))
            # Removed by close(), or when the object is collected, or at interpreter exit.
            self._cleanup = weakref.finalize(self, shutil.rmtree, self._tmpdir, True)
            model_dir = self._tmpdir / "aircraft"
            _write_scaled_model(src, model_dir, config)
            _LOG.debug("scaled model written to %s", model_dir)

        jsbsim.FGJSBBase().debug_lvl = 0
        fdm = jsbsim.FGFDMExec(str(model_dir), None)
        fdm.set_debug_level(0)
        # The model needs no engine or system files: point those paths at the model folder.
        fdm.set_aircraft_path(str(model_dir))
        fdm.set_engine_path(str(model_dir))
        fdm.set_systems_path(str(model_dir))
        fdm.disable_output()
        self._dt = 1.0 / config.physics_rate_hz
        fdm.set_dt(self._dt)  # before load_model, so FCS components use this step
        if not fdm.load_model(MODEL_NAME):
            raise RuntimeError(f"JSBSim could not load {src}")
        self._fdm = fdm

        pm = fdm.get_property_manager()
        self._state_nodes = tuple(pm.get_node(p, False) for p in _STATE_PROPS)
        self._cmd_nodes = tuple(pm.get_node(p, False) for p in _ROTOR_CMD)
        self._speed_nodes = tuple(pm.get_node(p, False) for p in _ROTOR_SPEED)
        self._dist_nodes = tuple(pm.get_node(p, False) for p in _DIST)
        if any(n is None for n in (*self._state_nodes, *self._cmd_nodes, *self._dist_nodes)):
            raise RuntimeError("JSBSim model lacks an interface property")
        # Bound methods looked up once: state() and set_rotor_commands() run every step.
        self._state_getters = tuple(n.get_double_value for n in self._state_nodes)
        self._cmd_setters = tuple(n.set_double_value for n in self._cmd_nodes)
        self._run = fdm.run
        self.state, self.advance = _plant_io(self._state_getters, self._cmd_setters, self._run)
        speed_setters = tuple(n.set_double_value for n in self._speed_nodes)
        both = tuple(zip(self._cmd_setters, speed_setters))
        self.advance_speeds = _plant_io(self._state_getters, tuple(_both(a, b) for a, b in both), self._run)[1]

        # First initialisation with the rotors off: JSBSim's mass properties are valid only
        # after it, and it measures the local effective gravity (gravitation + centrifugal)
        # at the initial point; the hover speed follows from it.
        self._initialise(0.0)
        self._ct_n = float(fdm["model/ct-n-per-rad2_s2"])
        self._mass_kg = float(fdm["inertia/mass-slugs"]) * SLUG_TO_KG
        self._inertia = (
            float(fdm["inertia/ixx-slugs_ft2"]) * SLUGFT2_TO_KGM2,
            float(fdm["inertia/iyy-slugs_ft2"]) * SLUGFT2_TO_KGM2,
            float(fdm["inertia/izz-slugs_ft2"]) * SLUGFT2_TO_KGM2,
        )
        self._check_params()
        udot = float(fdm["accelerations/udot-ft_sec2"]) - float(fdm["accelerations/a-pilot-x-ft_sec2"])
        vdot = float(fdm["accelerations/vdot-ft_sec2"]) - float(fdm["accelerations/a-pilot-y-ft_sec2"])
        wdot = float(fdm["accelerations/wdot-ft_sec2"]) - float(fdm["accelerations/a-pilot-z-ft_sec2"])
        self._gravity = math.sqrt(udot * udot + vdot * vdot + wdot * wdot) * FT_TO_M
        self._hover = math.sqrt(self._mass_kg * self._gravity / (4.0 * self._ct_n))
        self.reset()

    # ----------------------------------------------------------------------------- setup
    def _check_params(self) -> None:
        """Log a warning where the plant's constants differ from the nominal ``params``."""
        p, c, f = self._params, self._config, self._fdm
        pairs = {
            "mass_kg": (self._mass_kg, p.mass_kg * c.mass_scale),
            "jxx_kg_m2": (self._inertia[0], p.jxx_kg_m2 * c.inertia_factors[0]),
            "jyy_kg_m2": (self._inertia[1], p.jyy_kg_m2 * c.inertia_factors[1]),
            "jzz_kg_m2": (self._inertia[2], p.jzz_kg_m2 * c.inertia_factors[2]),
            "ct_n_per_rad2_s2": (self._ct_n, p.ct_n_per_rad2_s2),
            "cm_nm_per_rad2_s2": (float(f["model/cm-nm-per-rad2_s2"]), p.cm_nm_per_rad2_s2),
            "jr_kg_m2": (float(f["model/jr-kg_m2"]), p.jr_kg_m2),
            "arm_m": (float(f["model/arm-m"]), p.arm_m),
            "rotor_max_rad_s": (float(f["model/rotor-max-rad_sec"]), p.rotor_max_rad_s),
        }
        for name, (plant, nominal) in pairs.items():
            if not math.isclose(plant, nominal, rel_tol=1e-6):
                _LOG.warning("plant %s = %.6g differs from params %.6g", name, plant, nominal)

    def _initialise(self, rotor_rad_s: float) -> None:
        """Load initial conditions, atmosphere and rotor state, and run JSBSim's IC."""
        c, f = self._config, self._fdm
        if c.payload_slot:
            self.set_payload(0.0, (0.0, 0.0, 0.0))  # a reset flies without the payload
        f["ic/lat-geod-deg"] = 0.0
        f["ic/long-gc-deg"] = 0.0
        f["ic/terrain-elevation-ft"] = 0.0
        f["ic/h-agl-ft"] = c.initial_altitude_m / FT_TO_M
        for name, angle_rad in zip(("phi-rad", "theta-rad", "psi-true-rad"), c.initial_attitude_rad):
            f[f"ic/{name}"] = angle_rad
        for name in ("u-fps", "v-fps", "w-fps", "p-rad_sec", "q-rad_sec", "r-rad_sec"):
            f[f"ic/{name}"] = 0.0
        # Re-initialise every JSBSim model (this also clears the turbulence filter states,
        # which run_ic alone keeps), then set the rotor state and run the IC again.
        f.reset_to_initial_conditions(0)
        f["fcs/rotor-tau-sec"] = c.rotor_time_constant_s
        self._write_rotors(rotor_rad_s)
        for node in self._dist_nodes:
            node.set_double_value(0.0)
        if not f.run_ic():
            raise RuntimeError("JSBSim rejected the initial conditions")
        f.set_sim_time(0.0)
        # Atmosphere after run_ic (JSBSim's IC clears the winds), so the vehicle starts at
        # rest relative to the ground and the random generator restarts from the seed.
        # Wind: NED components of the air velocity; "from north" blows towards the south.
        wind_fps = c.wind_speed_m_s / FT_TO_M
        f["atmosphere/wind-north-fps"] = -wind_fps * math.cos(c.wind_from_rad)
        f["atmosphere/wind-east-fps"] = -wind_fps * math.sin(c.wind_from_rad)
        f["atmosphere/wind-down-fps"] = 0.0
        severity, w20_kt = TURBULENCE_LEVELS[c.turbulence]
        f["atmosphere/turb-type"] = _TURB_TYPE_MILSPEC if severity else 0
        f["atmosphere/turbulence/milspec/severity"] = severity
        f["atmosphere/turbulence/milspec/windspeed_at_20ft_AGL-fps"] = w20_kt * KT_TO_M_S / FT_TO_M
        f["simulation/randomseed"] = c.seed
        f["atmosphere/randomseed"] = c.seed

    def _write_rotors(self, rotor_rad_s: float) -> None:
        """Set commands and lag states of all rotors to one speed, rad/s."""
        w = min(max(rotor_rad_s, 0.0), self._params.rotor_max_rad_s)
        for cmd, speed in zip(self._cmd_nodes, self._speed_nodes, strict=True):
            cmd.set_double_value(w)
            speed.set_double_value(w)

    # ------------------------------------------------------------------------ public API
    def reset(self) -> VehicleState:
        """Go back to the initial conditions: level, at rest, rotors at the initial speed.

        Returns
        -------
        VehicleState
            The initial state.
        """
        w0 = self._config.initial_rotor_rad_s
        self._initialise(self._hover if w0 is None else float(w0))
        return self.state()

    def set_rotor_commands(self, w1: float, w2: float, w3: float, w4: float) -> None:
        """Set the four rotor speed commands (JSBSim clips them to [0, 800]).

        Parameters
        ----------
        w1, w2, w3, w4 : float
            Rotor speed commands, rad/s, rotors 1..4.
        """
        s1, s2, s3, s4 = self._cmd_setters
        s1(w1)
        s2(w2)
        s3(w3)
        s4(w4)

    def set_wind(self, speed_m_s: float, from_rad: float) -> None:
        """Change the steady wind now (a gust front): ``speed_m_s`` from ``from_rad`` (clockwise from north)."""
        fps = speed_m_s / FT_TO_M
        self._fdm["atmosphere/wind-north-fps"] = -fps * math.cos(from_rad)
        self._fdm["atmosphere/wind-east-fps"] = -fps * math.sin(from_rad)

    def set_payload(self, mass_kg: float, offset_m: tuple[float, float, float] = (0.0, 0.0, 0.0)) -> None:
        """Carry a payload from now on (a pick-up), or none (``mass_kg`` 0: dropped).

        JSBSim recomputes mass, CG and inertia (the payload as a point mass) at its next frame.
        Needs ``FDMConfig.payload_slot``; ``reset()`` removes the payload.

        Parameters
        ----------
        mass_kg : float
            Payload mass, kg (>= 0).
        offset_m : tuple of 3 float
            Where it sits relative to the geometric centre (rotor plane centre), m, body FRD.
        """
        if not self._config.payload_slot:
            raise RuntimeError("set_payload needs FDMConfig(payload_slot=True)")
        if not (mass_kg >= 0.0 and math.isfinite(mass_kg)):
            raise ValueError(f"payload mass must be >= 0 kg (got {mass_kg})")
        f = self._fdm
        fx, fy, fz = (float(c) for c in offset_m)
        # FRD body -> JSBSim structural frame (X aft, Y right, Z up), inches.
        for prop, value in zip(_PAYLOAD_LOCATION, (-fx, fy, -fz), strict=True):
            f[prop] = value * M_TO_IN
        f[_PAYLOAD_WEIGHT] = mass_kg * KG_TO_LB

    def mass_properties(self) -> tuple[float, tuple[float, float, float], tuple[float, float, float]]:
        """Mass, principal inertias about the CG and CG position as JSBSim has them now.

        Returns
        -------
        mass_kg : float
        inertia_kg_m2 : tuple of 3 float
            Jxx, Jyy, Jzz about the current CG, kg m^2.
        cg_m : tuple of 3 float
            CG relative to the geometric centre, m, body FRD.
        """
        f = self._fdm
        inertia = tuple(float(f[f"inertia/{a}-slugs_ft2"]) * SLUGFT2_TO_KGM2 for a in ("ixx", "iyy", "izz"))
        cx, cy, cz = (float(f[f"inertia/cg-{a}-in"]) / M_TO_IN for a in "xyz")
        return float(f["inertia/mass-slugs"]) * SLUG_TO_KG, inertia, (-cx, cy, -cz)  # type: ignore[return-value]

    def set_rotor_speeds(self, w1: float, w2: float, w3: float, w4: float) -> None:
        """Set rotor speeds and commands at once, skipping the lag (e.g. for tests).

        Parameters
        ----------
        w1, w2, w3, w4 : float
            Rotor speeds, rad/s; written both as command and as lag state.
        """
        self.set_rotor_commands(w1, w2, w3, w4)
        for node, w in zip(self._speed_nodes, (w1, w2, w3, w4), strict=True):
            node.set_double_value(min(max(w, 0.0), self._params.rotor_max_rad_s))

    def set_rotor_time_constant(self, tau_s: float) -> None:
        """Change the rotor lag time constant at run time.

        Parameters
        ----------
        tau_s : float
            Time constant, s (> 0). ``reset()`` restores the configured value.
        """
        if tau_s <= 0.0:
            raise ValueError("tau_s must be positive")
        self._fdm["fcs/rotor-tau-sec"] = tau_s

    def set_disturbance_torque(self, mx_nm: float, my_nm: float, mz_nm: float) -> None:
        """Set the external disturbance torque M_e, held until changed.

        Parameters
        ----------
        mx_nm, my_nm, mz_nm : float
            Torque about body FRD x, y, z, N m.
        """
        nx, ny, nz = self._dist_nodes
        nx.set_double_value(mx_nm)
        ny.set_double_value(my_nm)
        nz.set_double_value(mz_nm)

    def step(self, n: int = 1) -> None:
        """Advance ``n`` physics steps of ``dt_s`` each.

        Parameters
        ----------
        n : int
            Number of steps.
        """
        run = self._run
        if n == 1:
            run()
            return
        for _ in range(n):
            run()

    @property
    def config(self) -> FDMConfig:
        """The configuration this plant was built with."""
        return self._config

    @property
    def t_s(self) -> float:
        """Simulation time, s."""
        return float(self._state_nodes[0].get_double_value())

    @property
    def dt_s(self) -> float:
        """Physics step, s."""
        return self._dt

    @property
    def hover_rotor_rad_s(self) -> float:
        """Rotor speed at which the four rotors carry the plant's weight, rad/s.

        Uses the (scaled) plant mass and JSBSim's local effective gravity at the start point.
        """
        return self._hover

    @property
    def mass_kg(self) -> float:
        """Plant mass as JSBSim has it, kg."""
        return self._mass_kg

    @property
    def inertia_kg_m2(self) -> tuple[float, float, float]:
        """Plant principal inertias (Jxx, Jyy, Jzz) as JSBSim has them, kg m^2."""
        return self._inertia

    @property
    def gravity_m_s2(self) -> float:
        """JSBSim's effective gravity (gravitation + centrifugal) at the start point, m/s^2."""
        return self._gravity

    @property
    def jsbsim_exec(self) -> jsbsim.FGFDMExec:
        """The underlying ``FGFDMExec`` (for diagnostics; units are JSBSim's)."""
        return self._fdm

    def close(self) -> None:
        """Release JSBSim and remove the temporary scaled model, if any."""
        self._fdm = None  # type: ignore[assignment]
        self._run = None  # type: ignore[assignment]  # it holds the FGFDMExec
        if self._tmpdir is not None:
            self._cleanup()
            self._tmpdir = None

    def __enter__(self) -> QuadrotorFDM:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def _plant_io(
    getters: tuple, setters: tuple, run: Callable[[], object]
) -> tuple[Callable[[], VehicleState], Callable[..., VehicleState]]:
    """The plant's per-step interface, on JSBSim's cached property nodes: ``(state, advance)``.

    ``state()`` reads the vehicle state in SI units (:class:`~sitl_bridge.core.types.
    VehicleState`; JSBSim's feet, ft/s and ft/s^2 converted here, yaw from [0, 2 pi) to
    (-pi, pi], the quaternion from the Euler angles). ``advance(w1, w2, w3, w4, n=1)`` sets
    the four rotor speed commands (rad/s), runs ``n`` physics steps and returns ``state()``.
    These are the one state read of the project: the in-process loop and the simulator
    process both call them every step. Invalid after :meth:`QuadrotorFDM.close`.
    """
    (g_t, g_n, g_e, g_h, g_vn, g_ve, g_vd, g_phi, g_theta, g_psi, g_p, g_q, g_r, g_ax, g_ay, g_az,
     g_w1, g_w2, g_w3, g_w4) = getters  # fmt: skip
    s1, s2, s3, s4 = setters
    ft, pi, two_pi = FT_TO_M, math.pi, 2.0 * math.pi
    new, vs = _new_tuple, VehicleState

    def state() -> VehicleState:
        # 20 cached getters called one by one (cheaper than a comprehension: this runs every step)
        t, n_ft, e_ft, h_ft, vn, ve, vd = g_t(), g_n(), g_e(), g_h(), g_vn(), g_ve(), g_vd()
        phi, theta, psi, p, q, r = g_phi(), g_theta(), g_psi(), g_p(), g_q(), g_r()
        ax, ay, az, w1, w2, w3, w4 = g_ax(), g_ay(), g_az(), g_w1(), g_w2(), g_w3(), g_w4()
        if psi > pi:
            psi -= two_pi
        qw, qx, qy, qz = euler_to_quat(phi, theta, psi)
        alt = h_ft * ft
        return new(vs, (
            t, n_ft * ft, e_ft * ft, -alt, vn * ft, ve * ft, vd * ft,
            qw, qx, qy, qz, phi, theta, psi, p, q, r,
            ax * ft, ay * ft, az * ft, w1, w2, w3, w4, alt,
        ))  # fmt: skip

    def advance(w1: float, w2: float, w3: float, w4: float, n: int = 1) -> VehicleState:
        s1(w1)
        s2(w2)
        s3(w3)
        s4(w4)
        if n == 1:
            run()
        else:
            for _ in range(n):
                run()
        return state()

    return state, advance


def _both(set_command: Callable[[float], object], set_speed: Callable[[float], object]) -> Callable[[float], None]:
    """A setter writing a rotor's command and its lag state (the speed) at once."""

    def setter(w: float) -> None:
        set_command(w)
        set_speed(w)

    return setter
