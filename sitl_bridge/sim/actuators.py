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
Deterministic: no randomness. Plain floats over four rotors (cheaper than numpy here).
"""

from __future__ import annotations

import math
from bisect import bisect_left as _bisect_left
from dataclasses import dataclass

from sitl_bridge.core.params import NOMINAL

#: Quantisation steps across the ESC's throttle range, per protocol (0: none).
ESC_STEPS = {"ideal": 0, "pwm": 1000, "dshot": 1999}
#: Rotors driven.
N_ROTORS = 4

#: Resting voltage of one LiPo cell against state of charge (0..1), V: a typical published
#: open-circuit curve (hobby LiPo discharge charts; 4.20 V full, 3.70 V near the middle of the
#: plateau is the "nominal" cell voltage; below 10 % the voltage falls steeply).
LIPO_SOC = (0.0, 0.05, 0.10, 0.20, 0.30, 0.40, 0.50, 0.60, 0.70, 0.80, 0.90, 1.00)
LIPO_OCV_V = (3.27, 3.61, 3.69, 3.73, 3.77, 3.79, 3.82, 3.87, 3.92, 3.97, 4.10, 4.20)

_sqrt = math.sqrt
#: 1.5 * 2^52: ``(y + M) - M`` is ``round(y)`` (half to even) for ``|y| < 2^51``.
_ROUND_MAGIC = 1.5 * 2.0**52
#: How far :meth:`Actuators._pipeline` goes: the normalised commands, the ESC throttles, a step.
_COMMAND, _THROTTLE, _SPIN = 0, 1, 2


def thrust_fraction(throttle: float, factor: float) -> float:
    """Thrust curve: ESC throttle (0..1) -> fraction of the maximum thrust (0..1).

    Parameters
    ----------
    throttle : float
        ESC throttle ``x``, 0..1.
    factor : float
        Curve factor ``a`` in [0, 1]: PX4 ``THR_MDL_FAC`` or ArduPilot ``MOT_THST_EXPO``;
        0 is linear, 1 quadratic.

    Returns
    -------
    float
        ``(1 - a) x + a x^2``.
    """
    return (1.0 - factor) * throttle + factor * throttle * throttle


def throttle_for_thrust(thrust: float, factor: float) -> float:
    """Inverse of :func:`thrust_fraction` on [0, 1]: the throttle that gives a thrust fraction.

    Parameters
    ----------
    thrust : float
        Wanted fraction of the maximum thrust; clipped to [0, 1].
    factor : float
        Curve factor ``a`` in [0, 1].

    Returns
    -------
    float
        ``x`` with ``(1 - a) x + a x^2 = thrust``: ``(-(1 - a) + sqrt((1 - a)^2 + 4 a T)) / (2 a)``,
        written in the form that stays exact as ``a -> 0``.
    """
    t = thrust if thrust > 0.0 else 0.0  # min(1, max(0, thrust)), NaN -> 0
    t = t if t < 1.0 else 1.0
    if factor == 0.0:  # linear: the root below is 2 t / (1 + sqrt(1)) = t exactly
        return t
    lin = 1.0 - factor
    # 2T / (lin + sqrt(lin^2 + 4 a T)) is the same root without the cancellation at small a.
    den = lin + math.sqrt(lin * lin + 4.0 * factor * t)
    return 0.0 if den == 0.0 else 2.0 * t / den


def _lipo_segment(s: float) -> tuple[float, float, float, float, float, float]:
    """The piece of :data:`LIPO_OCV_V` that holds a state of charge ``s`` in [0, 1].

    Returns ``(lo, hi, s0, v0, dv, ds)``: the piece covers ``lo < s <= hi`` (``lo`` is -inf
    for the first), and the voltage on it is ``v0 + dv * (s - s0) / ds``
    (:func:`lipo_ocv_cell_v`). The last point (s = 1) is the degenerate piece (1, 1].
    """
    i = _bisect_left(LIPO_SOC, s, 1)  # the first i >= 1 with s <= LIPO_SOC[i]
    if i == len(LIPO_SOC):  # s > 1: not after the callers' clip
        return (LIPO_SOC[-1], math.inf, LIPO_SOC[-1], LIPO_OCV_V[-1], 0.0, 1.0)
    s0, s1 = LIPO_SOC[i - 1], LIPO_SOC[i]
    v0, v1 = LIPO_OCV_V[i - 1], LIPO_OCV_V[i]
    return (-math.inf if i == 1 else s0, s1, s0, v0, v1 - v0, s1 - s0)


def lipo_ocv_cell_v(soc: float) -> float:
    """Open-circuit voltage of one LiPo cell at a state of charge (0..1, clipped), V (linear in :data:`LIPO_OCV_V`)."""
    s = soc if soc > 0.0 else 0.0  # min(1, max(0, soc)), NaN -> 0
    s = s if s < 1.0 else 1.0
    _lo, _hi, s0, v0, dv, ds = _lipo_segment(s)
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


class Battery:
    """State of one pack: state of charge, terminal voltage, current.

    Parameters
    ----------
    config : BatteryConfig
        The pack.
    """

    def __init__(self, config: BatteryConfig) -> None:
        self.config = config
        #: State of charge, 0..1.
        self.soc = config.initial_soc
        #: Terminal voltage of the last step, V.
        self.voltage_v = config.cells * lipo_ocv_cell_v(self.soc)
        #: Current of the last step, A.
        self.current_a = 0.0
        self._four_r = 4.0 * config.internal_resistance_ohm
        self._charge_as = 3600.0 * config.capacity_ah  # capacity, A s
        self._cells = config.cells
        self._segment = _lipo_segment(self.soc)  # the OCV curve's piece at soc, looked up when soc leaves it

    @property
    def open_circuit_v(self) -> float:
        """Open-circuit voltage at the present state of charge, V."""
        return self.config.cells * lipo_ocv_cell_v(self.soc)

    def step(self, power_w: float, dt_s: float) -> float:
        """Draw an electrical power for one step and return the terminal voltage, V.

        Parameters
        ----------
        power_w : float
            Electrical power drawn, W (>= 0).
        dt_s : float
            Step, s.

        Returns
        -------
        float
            Terminal voltage ``V = (E + sqrt(E^2 - 4 R P)) / 2`` (the root of ``V = E - R P / V``
            near E, with E = :attr:`open_circuit_v`); past the pack's maximum power ``E^2 / 4R``
            it stays at ``E / 2``.
        """
        soc = self.soc  # in [0, 1]: lipo_ocv_cell_v's clip changes nothing
        lo, hi, s0, v0, dv, ds = self._segment
        if not lo < soc <= hi:
            lo, hi, s0, v0, dv, ds = self._segment = _lipo_segment(soc)
        e = self._cells * (v0 + dv * (soc - s0) / ds)  # lipo_ocv_cell_v(soc) on its piece
        disc = e * e - self._four_r * power_w
        v = 0.5 * (e + _sqrt(disc)) if disc > 0.0 else 0.5 * e
        i = power_w / v if v > 0.0 else 0.0
        self.voltage_v = v
        self.current_a = i
        soc -= i * dt_s / self._charge_as
        self.soc = soc if soc > 0.0 else 0.0  # max(0, soc)
        return v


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


class Actuators:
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
        self._a_up = math.exp(-dt_s / config.tau_up_s) if config.tau_up_s > 0.0 else 0.0
        self._a_down = math.exp(-dt_s / config.tau_down_s) if config.tau_down_s > 0.0 else 0.0
        self._max_step = config.slew_limit_rad_s2 * dt_s
        self._n_steps = ESC_STEPS[config.esc_protocol]
        self._cm = cm_nm_per_rad2_s2
        self._factor = config.thrust_curve_factor
        self._linear = 1.0 - config.thrust_curve_factor
        self._idle = config.idle_throttle
        self._span = 1.0 - config.idle_throttle
        self._efficiency = battery.motor_efficiency if battery is not None else 1.0
        #: The pack, or None.
        self.battery = Battery(battery) if battery is not None else None
        self._v_ref = battery.full_voltage_v if battery is not None else 1.0
        w0 = config.idle_speed_rad_s
        #: Rotor speeds, rad/s.
        self.rotor_rad_s = [float(w) for w in initial_rad_s] if initial_rad_s is not None else [w0] * N_ROTORS
        if len(self.rotor_rad_s) != N_ROTORS:
            raise ValueError(f"initial_rad_s must have {N_ROTORS} values")
        # The constants of _pipeline, unpacked there at once (it runs every physics step).
        self._constants = (
            config.max_speed_rad_s, self._factor, self._idle, self._span, float(self._n_steps),
            self._a_up, self._a_down, self._max_step, self._max_step != math.inf,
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
        return self._pipeline((command,), False, _THROTTLE)[0]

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
        return self._pipeline(commands, False, _THROTTLE)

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
        return self._pipeline((speed_rad_s,), True, _COMMAND)[0]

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
        return self._pipeline(speeds_rad_s, True, _COMMAND)

    def step(self, commands) -> list[float]:
        """Advance one step with normalised commands and return the rotor speeds, rad/s.

        Parameters
        ----------
        commands : sequence of 4 float
            Normalised command per rotor, 0..1 (clipped; NaN is 0).

        Returns
        -------
        list of 4 float
            Rotor speeds at the end of the step, rad/s (the same list object every call).
        """
        return self._pipeline(commands, False, _SPIN)

    def step_speed(self, speeds_rad_s) -> list[float]:
        """Advance one step with rotor-speed commands (rad/s) through :meth:`commands_for_speeds`.

        Parameters
        ----------
        speeds_rad_s : sequence of 4 float
            Wanted rotor speeds, rad/s, as the controller's mixer computes them.

        Returns
        -------
        list of 4 float
            Rotor speeds at the end of the step, rad/s (the same list object every call).
        """
        return self._pipeline(speeds_rad_s, True, _SPIN)

    def _pipeline(self, values, from_speed: bool, stage: int) -> list[float]:
        """Steps 1 to 6 of the module docstring, per rotor, up to ``stage``: the one implementation.

        ``values`` are rotor-speed commands (rad/s; ``from_speed``: the mixer's inverse first)
        or normalised commands. ``stage`` :data:`_COMMAND` returns the normalised commands,
        :data:`_THROTTLE` the ESC throttles, :data:`_SPIN` advances the rotors (and the
        battery) one step and returns their speeds, rad/s (:attr:`rotor_rad_s`, the same list
        object every call; ``values`` then holds the four rotors').
        """
        w_max, a, idle, span, n, a_up, a_down, lim, slew = self._constants
        spin = stage == _SPIN
        commands_only = stage == _COMMAND
        magic, sqrt = _ROUND_MAGIC, _sqrt
        if spin:
            bat = self.battery
            w_top = w_max if bat is None else w_max * bat.voltage_v / self._v_ref
            w = self.rotor_rad_s
        out = [] if not spin else w
        i = 0
        for v in values:
            if from_speed:
                # the thrust fraction (v / w_max)^2 >= 0, clipped to 1, then its throttle
                t = (v / w_max) ** 2 if v > 0.0 else 0.0  # NaN -> 0
                t = t if t < 1.0 else 1.0
                if a:
                    t = throttle_for_thrust(t, a)
                u = (t - idle) / span
                u = (u if u < 1.0 else 1.0) if u > 0.0 else 0.0  # clipped to [0, 1]
            else:
                u = (1.0 if v > 1.0 else v) if v > 0.0 else 0.0  # clipped to [0, 1], NaN -> 0
            if commands_only:
                out.append(u)
                continue
            x = idle + span * u
            if n:
                # round(x n) / n: 0 <= x n <= 1999, where adding and taking away 1.5 2^52 rounds
                # half to even as round() does, and the integral float divides as the int would
                x = ((x * n + magic) - magic) / n
            if not spin:
                out.append(x)
                continue
            ss = w_top * sqrt(thrust_fraction(x, a) if a else x)  # thrust ~ w^2; linear: the fraction is x
            wi = w[i]
            nxt = ss + (wi - ss) * (a_up if ss > wi else a_down)
            if slew:
                d = nxt - wi
                if d > lim:
                    nxt = wi + lim
                elif d < -lim:
                    nxt = wi - lim
            w[i] = nxt
            i += 1
        if spin and bat is not None:
            mech = self._cm * (w[0] ** 3 + w[1] ** 3 + w[2] ** 3 + w[3] ** 3)
            bat.step(mech / self._efficiency, self.dt_s)
        return out
