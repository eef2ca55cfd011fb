"""Attitude estimator: the autopilot's attitude and rates made from gyro, accelerometer and magnetometer.

This module owns the estimate a controller flies on when it does not see the true state: a
nonlinear complementary (Mahony) filter in the form of PX4's ``attitude_estimator_q``
(``src/modules/attitude_estimator_q/attitude_estimator_q_main.cpp``), with its parameters
and defaults:

==================  =======  ===============================================================
PX4 parameter       default  here
==================  =======  ===============================================================
ATT_W_ACC           0.2      ``w_acc_rad_s``: accelerometer (tilt) correction gain, 1/s
ATT_W_MAG           0.1      ``w_mag_rad_s``: magnetometer (heading) correction gain, 1/s
ATT_W_GYRO_BIAS     0.1      ``w_gyro_bias``: bias learning gain (per unit of correction), 1/s
ATT_BIAS_MAX        0.05     ``bias_max_rad_s``: limit of each learned bias component, rad/s
ATT_MAG_DECL        0        ``mag_declination_rad``: magnetic declination, rad (PX4: deg)
==================  =======  ===============================================================

One update with gyro ``w`` (rad/s), specific force ``a`` (m/s^2) and, optionally, magnetic
field ``m`` (any unit), all in the body frame FRD, over ``dt``:

* heading: ``m`` rotated to NED gives the heading error ``e_psi = wrap(atan2(m_E, m_N) -
  decl)``; the correction ``w_mag * g * R^T (0, 0, -e_psi)`` (``g`` = min(|w| / 0.873, 10)
  above 50 deg/s, else 1: PX4 trusts the magnetometer more while spinning);
* tilt, only while ``0.9 g < |a| < 1.1 g`` (PX4 without GPS acceleration compensation):
  ``w_acc * k x a / |a|``, with ``k = R^T (0, 0, 1)`` the estimated down direction in the body;
* bias, only while ``|w| < 0.175 rad/s``: the learned gyro bias ``b`` moves by
  ``-w_gyro_bias * correction * dt``, each component limited to ``bias_max_rad_s``;
* rates ``w - b``; the quaternion is advanced by ``0.5 q (x) (0, w - b + correction) dt`` and
  normalised (PX4's first-order step).

Linearised, the tilt error obeys ``e' = -w_acc sin e`` (exactly, for a tilt about one axis
with a perfect gyro), so the estimator follows the accelerometer's tilt through a first-order
low-pass of corner ``w_acc`` (time constant 5 s at the default) while the gyro carries the
fast motion without lag; with bias learning the error dynamics become
``s^2 + w_acc s + w_acc w_gyro_bias`` (time constant 10 s at the defaults).

Sign convention: :attr:`AttitudeEstimator.gyro_bias_rad_s` is the sensor's bias (what it
reads too much); PX4 stores its negative. Quaternions scalar first, body FRD relative to
NED. No I/O, no clock, no randomness; the update is compiled (Cython, :mod:`sitl_bridge.core._kernels`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple

from sitl_bridge.core.compiled import load_kernels
from sitl_bridge.core.params import G_M_S2

_k = load_kernels("sitl_bridge.core._kernels")
BIAS_LEARN_RATE_RAD_S, MAG_SPIN_RATE_RAD_S = _k.BIAS_LEARN_RATE_RAD_S, _k.MAG_SPIN_RATE_RAD_S
MAG_SPIN_GAIN_MAX = _k.MAG_SPIN_GAIN_MAX
EstimatorCore = _k.EstimatorCore

__all__ = [
    "ACCEL_GATE", "BIAS_LEARN_RATE_RAD_S", "MAG_SPIN_GAIN_MAX", "MAG_SPIN_RATE_RAD_S",
    "AttitudeEstimator", "Estimate", "EstimatorConfig", "attitude_from_accel_mag",
]  # fmt: skip

#: Accelerometer norm window (fraction of g) inside which the tilt correction is applied.
ACCEL_GATE = (0.9, 1.1)


@dataclass(frozen=True)
class EstimatorConfig:
    """Gains of the attitude estimator (defaults: PX4 ``attitude_estimator_q``, see the module).

    Attributes
    ----------
    w_acc_rad_s : float
        Accelerometer correction gain, rad/s (ATT_W_ACC).
    w_mag_rad_s : float
        Magnetometer correction gain, rad/s (ATT_W_MAG); 0 ignores the magnetometer.
    w_gyro_bias : float
        Gyro-bias learning gain, 1/s (ATT_W_GYRO_BIAS); 0 learns nothing.
    bias_max_rad_s : float
        Limit of each learned bias component, rad/s (ATT_BIAS_MAX).
    mag_declination_rad : float
        Magnetic declination, rad, positive east (ATT_MAG_DECL, in degrees in PX4).
    """

    w_acc_rad_s: float = 0.2
    w_mag_rad_s: float = 0.1
    w_gyro_bias: float = 0.1
    bias_max_rad_s: float = 0.05
    mag_declination_rad: float = 0.0

    def __post_init__(self) -> None:
        for name in ("w_acc_rad_s", "w_mag_rad_s", "w_gyro_bias", "bias_max_rad_s"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0.0):
                raise ValueError(f"{name} must be finite and >= 0, got {v!r}")
        if not math.isfinite(self.mag_declination_rad):
            raise ValueError(f"mag_declination_rad must be finite, got {self.mag_declination_rad!r}")


class Estimate(NamedTuple):
    """One output of the estimator.

    Attributes
    ----------
    qw, qx, qy, qz : float
        Attitude, body FRD relative to NED, scalar first.
    roll_rad, pitch_rad, yaw_rad : float
        ZYX Euler angles of it, rad.
    p_rad_s, q_rad_s, r_rad_s : float
        Bias-corrected body rates, rad/s.
    """

    qw: float
    qx: float
    qy: float
    qz: float
    roll_rad: float
    pitch_rad: float
    yaw_rad: float
    p_rad_s: float
    q_rad_s: float
    r_rad_s: float




def attitude_from_accel_mag(accel_m_s2, mag=None, declination_rad: float = 0.0) -> tuple[float, float, float, float]:
    """Attitude of a vehicle at rest from its accelerometer and magnetometer (PX4's ``init``).

    Parameters
    ----------
    accel_m_s2 : sequence of 3 float
        Specific force, body FRD, m/s^2 (about (0, 0, -g) when level).
    mag : sequence of 3 float, optional
        Magnetic field, body FRD, any unit; without it the heading is taken as 0 (north).
    declination_rad : float
        Magnetic declination, rad, positive east.

    Returns
    -------
    tuple of 4 float
        Quaternion (w, x, y, z), body FRD relative to NED.

    Raises
    ------
    ValueError
        When the accelerometer reads zero, or the magnetic field is parallel to it.
    """
    ax, ay, az = (float(v) for v in accel_m_s2)
    n = math.sqrt(ax * ax + ay * ay + az * az)
    if not (n > 0.0 and math.isfinite(n)):
        raise ValueError("accelerometer reads no gravity: cannot find the attitude")
    k = (-ax / n, -ay / n, -az / n)  # NED down in the body
    if mag is None:
        # heading 0: the body x axis projected on the horizontal plane points north
        m = (1.0, 0.0, 0.0)
    else:
        m = tuple(float(v) for v in mag)
    d = m[0] * k[0] + m[1] * k[1] + m[2] * k[2]
    i = (m[0] - d * k[0], m[1] - d * k[1], m[2] - d * k[2])
    ni = math.sqrt(i[0] ** 2 + i[1] ** 2 + i[2] ** 2)
    if not ni > 1e-9:
        raise ValueError("magnetic field parallel to gravity: cannot find the heading")
    i = (i[0] / ni, i[1] / ni, i[2] / ni)
    j = (k[1] * i[2] - k[2] * i[1], k[2] * i[0] - k[0] * i[2], k[0] * i[1] - k[1] * i[0])
    # the NED axes seen in the body are the rows of R (body -> NED); quaternion of R (Shepperd)
    r00, r01, r02 = i
    r10, r11, r12 = j
    r20, r21, r22 = k
    tr = r00 + r11 + r22
    if tr > 0.0:
        s = 2.0 * math.sqrt(1.0 + tr)
        q = (0.25 * s, (r21 - r12) / s, (r02 - r20) / s, (r10 - r01) / s)
    elif r00 > r11 and r00 > r22:
        s = 2.0 * math.sqrt(1.0 + r00 - r11 - r22)
        q = ((r21 - r12) / s, 0.25 * s, (r01 + r10) / s, (r02 + r20) / s)
    elif r11 > r22:
        s = 2.0 * math.sqrt(1.0 + r11 - r00 - r22)
        q = ((r02 - r20) / s, (r01 + r10) / s, 0.25 * s, (r12 + r21) / s)
    else:
        s = 2.0 * math.sqrt(1.0 + r22 - r00 - r11)
        q = ((r10 - r01) / s, (r02 + r20) / s, (r12 + r21) / s, 0.25 * s)
    # R above is body -> magnetic north frame; turn it by the declination to true north
    c, sn = math.cos(0.5 * declination_rad), math.sin(0.5 * declination_rad)
    w, x, y, z = q
    q = (c * w - sn * z, c * x - sn * y, c * y + sn * x, c * z + sn * w)
    if q[0] < 0.0:
        q = (-q[0], -q[1], -q[2], -q[3])
    return q


class AttitudeEstimator(EstimatorCore):
    """Mahony / PX4 ``attitude_estimator_q`` filter, one :meth:`update` per IMU sample.

    Parameters
    ----------
    config : EstimatorConfig, optional
        Gains (default: PX4's).
    initial_q : sequence of 4 float, optional
        Starting attitude (w, x, y, z); without it the first update initialises from its
        accelerometer and magnetometer, as PX4 does (:func:`attitude_from_accel_mag`).
    initial_gyro_bias_rad_s : sequence of 3 float
        Starting gyro-bias estimate, rad/s.

    Attributes
    ----------
    q : tuple of 4 float or None
        Present attitude estimate (w, x, y, z), or None before initialisation.
    gyro_bias_rad_s : tuple of 3 float
        Learned gyro bias, the sensor's (subtracted from the gyro), rad/s.
    rejected : int
        Updates refused because an input was not finite (the estimate was kept).

    Notes
    -----
    ``update(gyro_rad_s, accel_m_s2, dt_s, mag=None, accel_ned_m_s2=None)`` fuses one sample
    and returns the new :class:`Estimate` (documented on
    :meth:`~sitl_bridge.core._kernels.EstimatorCore.update`). The state and the update are
    compiled (Cython): the update runs once per IMU sample.
    """

    def __init__(
        self, config: EstimatorConfig | None = None, initial_q=None, initial_gyro_bias_rad_s=(0.0, 0.0, 0.0)
    ) -> None:
        self.config = c = config if config is not None else EstimatorConfig()
        q = None
        if initial_q is not None:
            w, x, y, z = (float(v) for v in initial_q)
            n = math.sqrt(w * w + x * x + y * y + z * z)
            if not (n > 0.0 and math.isfinite(n)):
                raise ValueError("initial_q must be a finite, non-zero quaternion")
            q = (w / n, x / n, y / n, z / n)
        bias = tuple(float(v) for v in initial_gyro_bias_rad_s)
        if len(bias) != 3:
            raise ValueError("initial_gyro_bias_rad_s must have 3 values")
        lo, hi = ACCEL_GATE[0] * G_M_S2, ACCEL_GATE[1] * G_M_S2
        self.configure(
            c.w_acc_rad_s, c.w_mag_rad_s, c.w_gyro_bias, c.bias_max_rad_s, c.mag_declination_rad,
            lo * lo, hi * hi, Estimate, attitude_from_accel_mag,
        )  # fmt: skip
        self.set_state(q, bias)
