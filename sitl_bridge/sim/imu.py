"""The IMU error model: what a MEMS gyro and accelerometer report of the true body motion.

This module owns the simulated inertial sensor, between the FDM's true body rates and
specific force (FRD, SI) and what the simulator sends in HIL_SENSOR. Per axis and sensor:

    y_k = x(t_k) + b_on + b_k + sigma_d w_k + v_k

* ``x(t_k)``: the true value, sampled at the IMU rate and held between samples
  (sample-and-hold: the physics may run faster than the sensor);
* ``b_on``: turn-on bias, drawn once per run, N(0, sigma_on^2);
* ``b_k``: bias instability, a first-order Gauss-Markov process in its exact discrete form
  (Maybeck 1979, eq. 4-114): ``b_k = phi b_{k-1} + sigma_bd n_k`` with
  ``phi = exp(-dt / tau)`` and ``sigma_bd = sigma_b sqrt(tau / 2 (1 - exp(-2 dt / tau)))``,
  where ``sigma_b`` is the random-walk density (unit/s/sqrt(Hz)) and ``tau`` the correlation
  time; its stationary standard deviation is ``sigma_b sqrt(tau / 2)``;
* ``sigma_d w_k``: white noise, ``sigma_d = N / sqrt(dt)`` for a noise density ``N``
  (unit/sqrt(Hz), the plugin's "two-sided" density: the one-sided PSD is ``2 N^2``);
* ``v_k``: optional vibration at the rotor frequencies (below).

This is the model, the discretisation and the default values of the IMU plugin of RotorS
(ethz-asl/rotors_simulator, ``rotors_gazebo_plugins/include/rotors_gazebo_plugins/gazebo_imu_plugin.h``)
and of PX4's Gazebo classic plugins (PX4/PX4-SITL_gazebo-classic, ``include/gazebo_imu_plugin.h``,
``src/gazebo_imu_plugin.cpp``, ``ImuPlugin::addNoise``), whose defaults are those of an Analog
Devices ADIS16448:

=====================================  =========================  ==========================
quantity                               plugin constant            value here (SI)
=====================================  =========================  ==========================
gyro noise density                     2 * 35 / 3600 deg/s/rtHz   3.3937e-4 rad/s/sqrt(Hz)
gyro random walk                       2 * 4 / 3600 deg/s^2/rtHz  3.8785e-5 rad/s^2/sqrt(Hz)
gyro bias correlation time             1000 s                     1000 s
gyro turn-on bias sigma                0.5 deg/s                  8.7266e-3 rad/s
accelerometer noise density            2 * 2.0e-3                 4.0e-3 m/s^2/sqrt(Hz)
accelerometer random walk              2 * 3.0e-3                 6.0e-3 m/s^3/sqrt(Hz)
accelerometer bias correlation time    300 s                      300 s
accelerometer turn-on bias sigma       20.0e-3 * 9.8              0.196 m/s^2
=====================================  =========================  ==========================

(PX4's ``addNoise`` leaves the turn-on bias out; RotorS adds it. It is here, and a zero
sigma switches it off.) The default sample rate, 250 Hz, is PX4 Gazebo classic's: its worlds
step physics every 4 ms and the IMU plugin publishes once a step.

Vibration (off by default): each rotor ``i`` turning at ``omega_i`` (rad/s) with phase
``phi_i`` (the integral of ``omega_i``, advanced every physics step) adds, on axis ``j``,

    v_j = sum_i omega_i^2 (A1_j s_j(phi_i) + A2_j s_j(2 phi_i))

with ``s_x = cos`` and ``s_y = s_z = sin`` (an imbalance force turns in the rotor plane, so
x and y are 90 degrees apart; z is the out-of-plane part). ``A1`` is the once-per-revolution
(imbalance) amplitude, ``A2`` the twice-per-revolution (two-blade pass) amplitude, per
(rad/s)^2 of rotor speed: rad/s per (rad/s)^2 for the gyro, m/s^2 per (rad/s)^2 for the
accelerometer. To give an amplitude ``a`` at the hover speed ``omega_h``, use
``A = a / omega_h^2`` (:meth:`ImuConfig.vibration_per_rad2_s2`). The phases start at random
values. The sensor has no anti-aliasing filter: vibration above half the sample rate aliases,
as it does in a sensor whose internal low-pass is set wide.

Randomness comes only from the ``numpy.random.Generator`` passed in. Fixed draw order:

1. at construction: 3 gyro turn-on biases (x, y, z), 3 accelerometer turn-on biases, then
   4 rotor phases (uniform in [0, 2 pi)), the last only if vibration is on;
2. then, per IMU sample, 12 standard normals in this order: gyro bias drive (x, y, z), gyro
   white noise (x, y, z), accelerometer bias drive (x, y, z), accelerometer white noise
   (x, y, z). They are drawn :data:`BLOCK_SAMPLES` samples at a time, which yields the same
   numbers as drawing 12 per sample.

The draws do not depend on which terms are zero, so switching one term off leaves the
others' sequences as they were. Two models built with equal seeds and fed equal inputs give
bit-identical outputs.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields

import numpy as np

from sitl_bridge.core.compiled import load_kernels

_k = load_kernels("sitl_bridge.sim._kernels")
ImuCore, ar1_filter = _k.ImuCore, _k.ar1_filter

#: IMU samples whose random numbers are drawn (and whose noise is computed) at once.
BLOCK_SAMPLES = 1024
#: Rotors of the vehicle (vibration sources).
N_ROTORS = 4

_DEG = math.pi / 180.0
#: ADIS16448 defaults of the RotorS / PX4 Gazebo IMU plugin (see the module docstring), SI.
ADIS16448_GYRO_NOISE_DENSITY = 2.0 * 35.0 / 3600.0 * _DEG  # rad/s/sqrt(Hz)
ADIS16448_GYRO_RANDOM_WALK = 2.0 * 4.0 / 3600.0 * _DEG  # rad/s^2/sqrt(Hz)
ADIS16448_GYRO_BIAS_CORRELATION_TIME_S = 1.0e3
ADIS16448_GYRO_TURN_ON_BIAS_SIGMA = 0.5 * _DEG  # rad/s
ADIS16448_ACCEL_NOISE_DENSITY = 2.0 * 2.0e-3  # m/s^2/sqrt(Hz)
ADIS16448_ACCEL_RANDOM_WALK = 2.0 * 3.0e-3  # m/s^3/sqrt(Hz)
ADIS16448_ACCEL_BIAS_CORRELATION_TIME_S = 300.0
ADIS16448_ACCEL_TURN_ON_BIAS_SIGMA = 20.0e-3 * 9.8  # m/s^2 (the plugin's 9.8)
#: PX4 Gazebo classic's physics step, 4 ms: the rate its IMU plugin publishes at, Hz.
PX4_GAZEBO_IMU_RATE_HZ = 250

Vector3 = tuple[float, float, float]
_ZERO3: Vector3 = (0.0, 0.0, 0.0)


@dataclass(frozen=True)
class ImuConfig:
    """Parameters of the gyro and accelerometer error model (defaults: ADIS16448, see module).

    Attributes
    ----------
    sample_rate_hz : int
        IMU output rate, Hz; the physics rate must be a multiple of it.
    gyro_noise_density_rad_s_sqrt_hz : float
        Gyro white-noise density N, rad/s/sqrt(Hz).
    gyro_random_walk_rad_s2_sqrt_hz : float
        Gyro bias random-walk density sigma_b, rad/s^2/sqrt(Hz).
    gyro_bias_correlation_time_s : float
        Gyro bias correlation time tau, s (> 0).
    gyro_turn_on_bias_sigma_rad_s : float
        Standard deviation of the gyro turn-on bias, rad/s.
    accel_noise_density_m_s2_sqrt_hz : float
        Accelerometer white-noise density, m/s^2/sqrt(Hz).
    accel_random_walk_m_s3_sqrt_hz : float
        Accelerometer bias random-walk density, m/s^3/sqrt(Hz).
    accel_bias_correlation_time_s : float
        Accelerometer bias correlation time, s (> 0).
    accel_turn_on_bias_sigma_m_s2 : float
        Standard deviation of the accelerometer turn-on bias, m/s^2.
    gyro_vibration_1x_per_rad2_s2, gyro_vibration_2x_per_rad2_s2 : tuple of 3 float
        Gyro vibration amplitude per axis (FRD) at once and twice the rotor frequency,
        rad/s per (rad/s)^2 of rotor speed.
    accel_vibration_1x_per_rad2_s2, accel_vibration_2x_per_rad2_s2 : tuple of 3 float
        Accelerometer vibration amplitude per axis, m/s^2 per (rad/s)^2 of rotor speed.
    """

    sample_rate_hz: int = PX4_GAZEBO_IMU_RATE_HZ
    gyro_noise_density_rad_s_sqrt_hz: float = ADIS16448_GYRO_NOISE_DENSITY
    gyro_random_walk_rad_s2_sqrt_hz: float = ADIS16448_GYRO_RANDOM_WALK
    gyro_bias_correlation_time_s: float = ADIS16448_GYRO_BIAS_CORRELATION_TIME_S
    gyro_turn_on_bias_sigma_rad_s: float = ADIS16448_GYRO_TURN_ON_BIAS_SIGMA
    accel_noise_density_m_s2_sqrt_hz: float = ADIS16448_ACCEL_NOISE_DENSITY
    accel_random_walk_m_s3_sqrt_hz: float = ADIS16448_ACCEL_RANDOM_WALK
    accel_bias_correlation_time_s: float = ADIS16448_ACCEL_BIAS_CORRELATION_TIME_S
    accel_turn_on_bias_sigma_m_s2: float = ADIS16448_ACCEL_TURN_ON_BIAS_SIGMA
    gyro_vibration_1x_per_rad2_s2: Vector3 = _ZERO3
    gyro_vibration_2x_per_rad2_s2: Vector3 = _ZERO3
    accel_vibration_1x_per_rad2_s2: Vector3 = _ZERO3
    accel_vibration_2x_per_rad2_s2: Vector3 = _ZERO3

    def __post_init__(self) -> None:
        if isinstance(self.sample_rate_hz, bool) or not isinstance(self.sample_rate_hz, int) or self.sample_rate_hz <= 0:
            raise ValueError(f"sample_rate_hz must be a positive integer, got {self.sample_rate_hz!r}")
        for f in fields(self):
            v = getattr(self, f.name)
            if f.name == "sample_rate_hz":
                continue
            if f.name.endswith("per_rad2_s2"):
                if len(v) != 3 or not all(math.isfinite(float(x)) and float(x) >= 0.0 for x in v):
                    raise ValueError(f"{f.name} must be 3 finite amplitudes >= 0, got {v!r}")
                object.__setattr__(self, f.name, tuple(float(x) for x in v))
            elif f.name.endswith("correlation_time_s"):
                if not (math.isfinite(v) and v > 0.0):
                    raise ValueError(f"{f.name} must be a finite time > 0 s, got {v!r}")
            elif not (math.isfinite(v) and v >= 0.0):
                raise ValueError(f"{f.name} must be finite and >= 0, got {v!r}")

    @property
    def vibration_on(self) -> bool:
        """Whether any vibration amplitude is non-zero."""
        return any(
            any(a)
            for a in (
                self.gyro_vibration_1x_per_rad2_s2,
                self.gyro_vibration_2x_per_rad2_s2,
                self.accel_vibration_1x_per_rad2_s2,
                self.accel_vibration_2x_per_rad2_s2,
            )
        )

    @staticmethod
    def vibration_per_rad2_s2(amplitude: Vector3, rotor_rad_s: float) -> Vector3:
        """Amplitude per (rad/s)^2 that gives ``amplitude`` (per rotor) at rotor speed ``rotor_rad_s``.

        Parameters
        ----------
        amplitude : tuple of 3 float
            Wanted amplitude per axis of one rotor's contribution, rad/s or m/s^2.
        rotor_rad_s : float
            Rotor speed at which it is wanted (e.g. the hover speed), rad/s.

        Returns
        -------
        tuple of 3 float
            The coefficients for the ``*_vibration_*_per_rad2_s2`` fields.
        """
        if not rotor_rad_s > 0.0:
            raise ValueError(f"rotor_rad_s must be > 0, got {rotor_rad_s!r}")
        w2 = rotor_rad_s * rotor_rad_s
        return (amplitude[0] / w2, amplitude[1] / w2, amplitude[2] / w2)

    def discrete(self) -> dict[str, float]:
        """Discrete-time coefficients at :attr:`sample_rate_hz` (see the module docstring).

        Returns
        -------
        dict
            ``gyro_white_sigma`` (rad/s), ``gyro_bias_phi``, ``gyro_bias_sigma`` (rad/s),
            ``accel_white_sigma`` (m/s^2), ``accel_bias_phi``, ``accel_bias_sigma`` (m/s^2).
        """
        dt = 1.0 / self.sample_rate_hz
        out = {}
        gyro = (self.gyro_noise_density_rad_s_sqrt_hz, self.gyro_random_walk_rad_s2_sqrt_hz, self.gyro_bias_correlation_time_s)
        accel = (self.accel_noise_density_m_s2_sqrt_hz, self.accel_random_walk_m_s3_sqrt_hz, self.accel_bias_correlation_time_s)
        for name, (n, rw, tau) in (("gyro", gyro), ("accel", accel)):
            out[f"{name}_white_sigma"] = n / math.sqrt(dt)
            out[f"{name}_bias_phi"] = math.exp(-dt / tau)
            # -expm1(-x) = 1 - exp(-x) without cancellation for dt << tau.
            out[f"{name}_bias_sigma"] = rw * math.sqrt(0.5 * tau * -math.expm1(-2.0 * dt / tau))
        return out


class ImuModel(ImuCore):
    """Gyro and accelerometer of one vehicle, stepped once per physics step.

    Parameters
    ----------
    config : ImuConfig
        The error model.
    physics_rate_hz : int
        Rate at which :meth:`step` is called, Hz; a multiple of ``config.sample_rate_hz``.
    rng : numpy.random.Generator
        The only source of randomness (see the module docstring for the draw order).

    Notes
    -----
    Physics step 0 is a sample; then every ``physics_rate_hz / sample_rate_hz`` steps.
    Between samples ``step`` returns the held sample. ``step(gyro_rad_s, accel_m_s2,
    rotor_rad_s=None) -> (gyro, accel)`` (tuples of 3 float) and ``samples`` (the IMU samples
    taken so far) are compiled (:class:`~sitl_bridge.sim._kernels.ImuCore`, which documents
    them); the noise is drawn and filtered here, :data:`BLOCK_SAMPLES` samples at a time.
    """

    def __init__(self, config: ImuConfig, physics_rate_hz: int, rng: np.random.Generator) -> None:
        if isinstance(physics_rate_hz, bool) or not isinstance(physics_rate_hz, int) or physics_rate_hz <= 0:
            raise ValueError(f"physics_rate_hz must be a positive integer, got {physics_rate_hz!r}")
        if physics_rate_hz % config.sample_rate_hz:
            raise ValueError(
                f"physics rate {physics_rate_hz} Hz is not a multiple of the IMU sample rate {config.sample_rate_hz} Hz"
            )
        self.config = config
        self._rng = rng
        d = config.discrete()
        self._phi = np.array([d["gyro_bias_phi"]] * 3 + [d["accel_bias_phi"]] * 3)
        self._bias_sigma = np.array([d["gyro_bias_sigma"]] * 3 + [d["accel_bias_sigma"]] * 3)
        self._white_sigma = np.array([d["gyro_white_sigma"]] * 3 + [d["accel_white_sigma"]] * 3)
        # Draw order 1: turn-on biases, then rotor phases.
        g_on = rng.standard_normal(3) * config.gyro_turn_on_bias_sigma_rad_s
        a_on = rng.standard_normal(3) * config.accel_turn_on_bias_sigma_m_s2
        #: Turn-on bias of the gyro (rad/s) and the accelerometer (m/s^2), FRD, shape (6,).
        self.turn_on_bias = np.concatenate([g_on, a_on])
        phases = a1 = a2 = None
        if config.vibration_on:
            phases = [float(x) for x in rng.uniform(0.0, 2.0 * math.pi, N_ROTORS)]
            a1 = config.gyro_vibration_1x_per_rad2_s2 + config.accel_vibration_1x_per_rad2_s2
            a2 = config.gyro_vibration_2x_per_rad2_s2 + config.accel_vibration_2x_per_rad2_s2
        self.configure(physics_rate_hz // config.sample_rate_hz, 1.0 / physics_rate_hz, phases, a1, a2)
        self._bias = np.zeros(6)  # Gauss-Markov state b_{k-1}, starts at 0 as in the plugins
        self._bias_block = np.empty((0, 6))

    @property
    def bias(self) -> np.ndarray:
        """Bias of the last sample, turn-on plus Gauss-Markov: gyro (rad/s) then accelerometer (m/s^2), shape (6,)."""
        if self.row == 0:
            return self.turn_on_bias + self._bias
        return self.turn_on_bias + self._bias_block[self.row - 1]

    def _next_block(self) -> None:
        """Draw and filter the noise of the next :data:`BLOCK_SAMPLES` samples (called by ``step``)."""
        n = self._rng.standard_normal((BLOCK_SAMPLES, 12))
        drive = np.concatenate([n[:, 0:3], n[:, 6:9]], axis=1) * self._bias_sigma
        white = np.concatenate([n[:, 3:6], n[:, 9:12]], axis=1) * self._white_sigma
        # b_k = phi b_{k-1} + drive_k, per column, from the last block's b
        bias = np.empty_like(drive)
        ar1_filter(drive, self._phi, self._bias, bias)
        self._bias = bias[-1].copy()
        self._bias_block = bias
        self.set_block(np.ascontiguousarray(bias + white + self.turn_on_bias))
