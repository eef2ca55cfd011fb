"""Per-rotor actuators: ESC command resolution, thrust curve, idle, motor lag and slew, battery.

This module owns what happens between the mixer's per-rotor command and the rotor speed the
FDM turns into thrust (``C_T w^2``) and reaction torque (``C_M w^2``). Per step of ``dt``:

1. **Command**: a normalised command ``u`` in [0, 1] per rotor (or a rotor-speed command,
   turned into ``u`` by :meth:`Actuators.command_for_speed`, the mixer's inverse).
2. **ESC throttle**: ``x = idle + (1 - idle) u``; ``idle`` is the throttle of an armed rotor
   at zero command (ArduPilot ``MOT_SPIN_MIN``, default 0.15; PX4 sets it with the PWM/DShot
   minimum). Then ``x`` is quantised to the ESC protocol's resolution (:data:`ESC_STEPS`):
   PWM 1000-2000 us in 1 us steps (1000 steps), DShot's throttle values 48..2047 (2000 levels,
   1999 steps: of the 2048 11-bit values, 0-47 are commands), or ``ideal`` (no quantisation).
3. **Thrust curve**: thrust fraction ``T = (1 - a) x + a x^2`` of the maximum thrust, the
   shape both autopilots assume: PX4's ``THR_MDL_FAC`` (default 0, linear) and ArduPilot's
   ``MOT_THST_EXPO`` (default 0.65). :func:`thrust_fraction` and its inverse
   :func:`throttle_for_thrust` (what a mixer applies to linearise the thrust).
4. **Steady rotor speed** ``w_ss = w_max(V) sqrt(T)``: thrust goes with ``w^2``; the top speed
   goes with the battery's terminal voltage, ``w_max(V) = w_max_ref V / V_ref`` (a brushless
   motor's speed constant), with ``V_ref`` the full, unloaded pack voltage.
5. **Motor lag**: first order towards ``w_ss`` in its exact discrete form,
   ``w_{k+1} = w_ss + (w_k - w_ss) exp(-dt / tau)``, with ``tau = tau_up`` when ``w_ss > w_k``
   and ``tau_down`` otherwise (rotors_simulator's motor model, used by PX4's Gazebo iris:
   ``timeConstantUp`` 0.0125 s, ``timeConstantDown`` 0.025 s); then a slew limit
   ``|w_{k+1} - w_k| <= slew dt``.
6. **Battery** (optional): electrical power ``P = sum C_M w^3 / eta`` (aerodynamic torque times
   speed over the motor-and-ESC efficiency) is drawn from a pack of open-circuit voltage
   ``E(SoC) = cells * ocv_cell(SoC)`` and internal resistance ``R``: the terminal voltage
   solves ``V = E - R P / V``, the current is ``I = P / V``, and the state of charge falls by
   ``I dt / (3600 capacity_ah)``. The voltage of step k sets the top speed of step k + 1.

No autopilot voltage compensation (ArduPilot ``MOT_BAT_VOLT_MAX``) is modelled: as the pack
sags the same command gives less thrust, which an integrator or an observer must take up.
Deterministic: no randomness. Steps 1 to 6 are compiled (:mod:`sitl_bridge.sim._kernels`,
Cython): they run once per physics step.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from sitl_bridge.core.compiled import load_kernels
from sitl_bridge.core.params import NOMINAL

_k = load_kernels("sitl_bridge.sim._kernels")
COMMAND, THROTTLE, LIPO_OCV_V, LIPO_SOC = _k.COMMAND, _k.THROTTLE, _k.LIPO_OCV_V, _k.LIPO_SOC
ActuatorCore, BatteryCore = _k.ActuatorCore, _k.BatteryCore
lipo_segment, throttle_for_thrust, thrust_fraction = _k.lipo_segment, _k.throttle_for_thrust, _k.thrust_fraction

__all__ = [
    "ESC_STEPS", "LIPO_OCV_V", "LIPO_SOC", "N_ROTORS", "ActuatorConfig", "Actuators", "Battery", "BatteryConfig",
    "lipo_ocv_cell_v", "throttle_for_thrust", "thrust_fraction",
]  # fmt: skip

#: Quantisation steps across the ESC's throttle range, per protocol (0: none).
ESC_STEPS = {"ideal": 0, "pwm": 1000, "dshot": 1999}
#: Rotors driven.
N_ROTORS = 4

def lipo_ocv_cell_v(soc: float) -> float:
    """Open-circuit voltage of one LiPo cell at a state of charge (0..1, clipped), V (linear in :data:`LIPO_OCV_V`)."""
    s = soc if soc > 0.0 else 0.0  # min(1, max(0, soc)), NaN -> 0
    s = s if s < 1.0 else 1.0
    _lo, _hi, s0, v0, dv, ds = lipo_segment(s)
    return v0 + dv * (s - s0) / ds


@dataclass(frozen=True)
class BatteryConfig:
    """A LiPo pack.

    Attributes
    ----------
    cells : int
        Cells in series (4 for a 4S pack).
    capacity_ah : float
        Capacity, A h.
    internal_resistance_ohm : float
        Resistance of the whole pack (cells, wires, connector), ohm.
    initial_soc : float
        State of charge at the start, 0..1.
    motor_efficiency : float
        Motor and ESC efficiency, mechanical over electrical power, (0, 1].
    """

    cells: int = 4
    capacity_ah: float = 5.0
    internal_resistance_ohm: float = 0.04
    initial_soc: float = 1.0
    motor_efficiency: float = 0.7

    def __post_init__(self) -> None:
        if isinstance(self.cells, bool) or not isinstance(self.cells, int) or self.cells < 1:
            raise ValueError(f"cells must be an integer >= 1, got {self.cells!r}")
        if not (math.isfinite(self.capacity_ah) and self.capacity_ah > 0.0):
            raise ValueError(f"capacity_ah must be > 0, got {self.capacity_ah!r}")
        if not (math.isfinite(self.internal_resistance_ohm) and self.internal_resistance_ohm >= 0.0):
            raise ValueError(f"internal_resistance_ohm must be >= 0, got {self.internal_resistance_ohm!r}")
        if not (math.isfinite(self.initial_soc) and 0.0 <= self.initial_soc <= 1.0):
            raise ValueError(f"initial_soc must be in [0, 1], got {self.initial_soc!r}")
        if not (math.isfinite(self.motor_efficiency) and 0.0 < self.motor_efficiency <= 1.0):
            raise ValueError(f"motor_efficiency must be in (0, 1], got {self.motor_efficiency!r}")

    @property
    def full_voltage_v(self) -> float:
        """Open-circuit voltage of the full pack, V (16.8 for 4S)."""
        return self.cells * LIPO_OCV_V[-1]


class Battery(BatteryCore):
    """State of one pack: state of charge, terminal voltage, current.

    Parameters
    ----------
    config : BatteryConfig
        The pack.

    Attributes
    ----------
    soc : float
        State of charge, 0..1.
    voltage_v : float
        Terminal voltage of the last step, V.
    current_a : float
        Current of the last step, A.

    Notes
    -----
    ``step(power_w, dt_s)`` draws an electrical power (W) for one step and returns the
    terminal voltage (V); it and the state are compiled
    (:class:`~sitl_bridge.sim._kernels.BatteryCore`).
    """

    def __init__(self, config: BatteryConfig) -> None:
        self.config = config
        soc = config.initial_soc
        self.configure(config.cells, config.internal_resistance_ohm, config.capacity_ah, soc,
                       config.cells * lipo_ocv_cell_v(soc))  # fmt: skip

    @property
    def open_circuit_v(self) -> float:
        """Open-circuit voltage at the present state of charge, V."""
        return self.config.cells * lipo_ocv_cell_v(self.soc)


@dataclass(frozen=True)
class ActuatorConfig:
    """ESC, motor and propeller of each rotor (all four alike).

    Attributes
    ----------
    tau_up_s, tau_down_s : float
        Time constants of the rotor speed spinning up and down, s (0: no lag). Defaults:
        PX4 Gazebo iris (rotors_simulator ``timeConstantUp`` / ``timeConstantDown``).
    slew_limit_rad_s2 : float
        Largest rate of change of the rotor speed, rad/s^2 (inf: none).
    esc_protocol : str
        ``"ideal"``, ``"pwm"`` (1000-2000 us, 1 us steps) or ``"dshot"`` (2000 throttle levels).
    thrust_curve_factor : float
        ``a`` of :func:`thrust_fraction`, [0, 1] (PX4 ``THR_MDL_FAC``, ArduPilot ``MOT_THST_EXPO``).
    idle_throttle : float
        ESC throttle at zero command, [0, 1) (ArduPilot ``MOT_SPIN_MIN``).
    max_speed_rad_s : float
        Rotor speed at full throttle and the reference voltage, rad/s (Table 1's model: 800).
    """

    tau_up_s: float = 0.0125
    tau_down_s: float = 0.025
    slew_limit_rad_s2: float = math.inf
    esc_protocol: str = "ideal"
    thrust_curve_factor: float = 0.0
    idle_throttle: float = 0.0
    max_speed_rad_s: float = NOMINAL.rotor_max_rad_s

    def __post_init__(self) -> None:
        for name in ("tau_up_s", "tau_down_s"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0.0):
                raise ValueError(f"{name} must be a finite time >= 0 s, got {v!r}")
        if not (self.slew_limit_rad_s2 > 0.0):  # inf allowed, NaN refused
            raise ValueError(f"slew_limit_rad_s2 must be > 0 (inf for none), got {self.slew_limit_rad_s2!r}")
        if self.esc_protocol not in ESC_STEPS:
            raise ValueError(f"esc_protocol must be one of {', '.join(ESC_STEPS)}, got {self.esc_protocol!r}")
        if not (math.isfinite(self.thrust_curve_factor) and 0.0 <= self.thrust_curve_factor <= 1.0):
            raise ValueError(f"thrust_curve_factor must be in [0, 1], got {self.thrust_curve_factor!r}")
        if not (math.isfinite(self.idle_throttle) and 0.0 <= self.idle_throttle < 1.0):
            raise ValueError(f"idle_throttle must be in [0, 1), got {self.idle_throttle!r}")
        if not (math.isfinite(self.max_speed_rad_s) and self.max_speed_rad_s > 0.0):
            raise ValueError(f"max_speed_rad_s must be > 0, got {self.max_speed_rad_s!r}")

    @property
    def idle_speed_rad_s(self) -> float:
        """Steady rotor speed at zero command and the reference voltage, rad/s."""
        return self.max_speed_rad_s * math.sqrt(thrust_fraction(self.idle_throttle, self.thrust_curve_factor))

    @property
    def command_step(self) -> float:
        """Smallest change of ESC throttle the protocol carries (0 for ``ideal``)."""
        n = ESC_STEPS[self.esc_protocol]
        return 1.0 / n if n else 0.0


class Actuators(ActuatorCore):
    """Four rotors with their ESCs and, optionally, the battery they share.

    Parameters
    ----------
    config : ActuatorConfig
        ESC, motor and propeller.
    dt_s : float
        Step, s (the physics step).
    battery : BatteryConfig, optional
        The pack; without one the voltage stays at the reference and nothing sags.
    initial_rad_s : sequence of 4 float, optional
        Rotor speeds at the start, rad/s (default: idle).
    cm_nm_per_rad2_s2 : float
        Reaction-torque coefficient for the battery's load, N m/(rad/s)^2 (Table 1).

    Notes
    -----
    The pipeline is compiled (:class:`~sitl_bridge.sim._kernels.ActuatorCore`), with its
    steps: ``step(commands)`` (four normalised commands), ``step_speed(speeds_rad_s)`` (four
    rotor-speed commands through the mixer's inverse) and ``step_speeds(w1, w2, w3, w4)``
    (the same, as arguments) advance one step and return the four rotor speeds, rad/s;
    ``rotor_rad_s`` is the present speeds (a list).
    """

    def __init__(
        self,
        config: ActuatorConfig,
        dt_s: float,
        battery: BatteryConfig | None = None,
        initial_rad_s=None,
        cm_nm_per_rad2_s2: float = NOMINAL.cm_nm_per_rad2_s2,
    ) -> None:
        if not (math.isfinite(dt_s) and dt_s > 0.0):
            raise ValueError(f"dt_s must be > 0, got {dt_s!r}")
        self.config = config
        self.dt_s = dt_s
        #: The pack, or None.
        self.battery = Battery(battery) if battery is not None else None
        self._v_ref = battery.full_voltage_v if battery is not None else 1.0
        w0 = config.idle_speed_rad_s
        rotors = [float(w) for w in initial_rad_s] if initial_rad_s is not None else [w0] * N_ROTORS
        if len(rotors) != N_ROTORS:
            raise ValueError(f"initial_rad_s must have {N_ROTORS} values")
        self.configure(
            config.max_speed_rad_s, config.thrust_curve_factor, config.idle_throttle, float(ESC_STEPS[config.esc_protocol]),
            math.exp(-dt_s / config.tau_up_s) if config.tau_up_s > 0.0 else 0.0,
            math.exp(-dt_s / config.tau_down_s) if config.tau_down_s > 0.0 else 0.0,
            config.slew_limit_rad_s2 * dt_s, cm_nm_per_rad2_s2,
            battery.motor_efficiency if battery is not None else 1.0, dt_s, self._v_ref, self.battery, rotors,
        )  # fmt: skip

    @property
    def max_speed_now_rad_s(self) -> float:
        """Top rotor speed at the present terminal voltage, rad/s."""
        if self.battery is None:
            return self.config.max_speed_rad_s
        return self.config.max_speed_rad_s * self.battery.voltage_v / self._v_ref

    def throttle(self, command: float) -> float:
        """ESC throttle the wire carries for a normalised command (idle mapping and quantisation).

        Parameters
        ----------
        command : float
            Normalised command, clipped to [0, 1].

        Returns
        -------
        float
            Throttle ``x`` in [idle, 1], rounded to the protocol's steps (:meth:`throttles`).
        """
        return self.stages((command,), False, THROTTLE)[0]

    def throttles(self, commands) -> list[float]:
        """ESC throttle of each command: ``idle + (1 - idle) u``, rounded to the protocol's steps.

        Parameters
        ----------
        commands : sequence of float
            Normalised commands, clipped to [0, 1] (NaN is 0).

        Returns
        -------
        list of float
            Throttle ``x`` per command, in [idle, 1].
        """
        return self.stages(commands, False, THROTTLE)

    def command_for_speed(self, speed_rad_s: float) -> float:
        """The mixer's inverse: normalised command for a wanted steady rotor speed at the reference voltage.

        Parameters
        ----------
        speed_rad_s : float
            Wanted rotor speed, rad/s.

        Returns
        -------
        float
            Command in [0, 1] (0 below idle, 1 above the top speed; :meth:`commands_for_speeds`).
        """
        return self.stages((speed_rad_s,), True, COMMAND)[0]

    def commands_for_speeds(self, speeds_rad_s) -> list[float]:
        """The mixer's inverse per rotor: ``u = (x - idle) / (1 - idle)`` with ``x`` the throttle of
        the thrust fraction ``(w / w_max)^2`` (:func:`throttle_for_thrust`), clipped to [0, 1].

        Parameters
        ----------
        speeds_rad_s : sequence of float
            Wanted steady rotor speeds at the reference voltage, rad/s.

        Returns
        -------
        list of float
            Normalised command per speed, in [0, 1].
        """
        return self.stages(speeds_rad_s, True, COMMAND)
