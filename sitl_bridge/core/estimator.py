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
NED. Pure Python, no I/O, no clock, no randomness.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple

from sitl_bridge.core.frames import quat_to_euler, wrap_pi
from sitl_bridge.core.params import G_M_S2

#: PX4's spin rate above which the magnetometer gain grows (50 deg/s), rad/s.
MAG_SPIN_RATE_RAD_S = 0.873
#: PX4's largest magnetometer gain multiplier while spinning.
MAG_SPIN_GAIN_MAX = 10.0
#: PX4's spin rate below which the gyro bias is learned (10 deg/s), rad/s.
BIAS_LEARN_RATE_RAD_S = 0.175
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


#: ``Estimate(...)`` without the Python-level ``__new__`` of a NamedTuple (once per update).
_new_tuple = tuple.__new__
_sqrt, _isfinite, _atan2 = math.sqrt, math.isfinite, math.atan2


def _rotate_to_ned(q: tuple[float, float, float, float], v: tuple[float, float, float]) -> tuple[float, float, float]:
    """R(q) v: a body-frame vector in NED."""
    w, x, y, z = q
    vx, vy, vz = v
    return (
        (1.0 - 2.0 * (y * y + z * z)) * vx + 2.0 * (x * y - w * z) * vy + 2.0 * (x * z + w * y) * vz,
        2.0 * (x * y + w * z) * vx + (1.0 - 2.0 * (x * x + z * z)) * vy + 2.0 * (y * z - w * x) * vz,
        2.0 * (x * z - w * y) * vx + 2.0 * (y * z + w * x) * vy + (1.0 - 2.0 * (x * x + y * y)) * vz,
    )


def _rotate_to_body(q: tuple[float, float, float, float], v: tuple[float, float, float]) -> tuple[float, float, float]:
    """R(q)^T v: a NED vector in the body frame."""
    w, x, y, z = q
    vx, vy, vz = v
    return (
        (1.0 - 2.0 * (y * y + z * z)) * vx + 2.0 * (x * y + w * z) * vy + 2.0 * (x * z - w * y) * vz,
        2.0 * (x * y - w * z) * vx + (1.0 - 2.0 * (x * x + z * z)) * vy + 2.0 * (y * z + w * x) * vz,
        2.0 * (x * z + w * y) * vx + 2.0 * (y * z - w * x) * vy + (1.0 - 2.0 * (x * x + y * y)) * vz,
    )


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


class AttitudeEstimator:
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
    """

    def __init__(
        self, config: EstimatorConfig | None = None, initial_q=None, initial_gyro_bias_rad_s=(0.0, 0.0, 0.0)
    ) -> None:
        self.config = config if config is not None else EstimatorConfig()
        self._q: tuple[float, float, float, float] | None = None
        if initial_q is not None:
            w, x, y, z = (float(v) for v in initial_q)
            n = math.sqrt(w * w + x * x + y * y + z * z)
            if not (n > 0.0 and math.isfinite(n)):
                raise ValueError("initial_q must be a finite, non-zero quaternion")
            self._q = (w / n, x / n, y / n, z / n)
        #: Learned gyro bias, the sensor's (subtracted from the gyro), rad/s.
        self.gyro_bias_rad_s = [float(v) for v in initial_gyro_bias_rad_s]
        #: Updates refused because an input was not finite (the estimate was kept).
        self.rejected = 0
        self._last: Estimate | None = None
        # Derived from the (frozen) gains once: update() runs once per IMU sample.
        c = self.config
        self._use_mag_gain = c.w_mag_rad_s > 0.0
        lo, hi = ACCEL_GATE[0] * G_M_S2, ACCEL_GATE[1] * G_M_S2
        # w_acc, w_gyro_bias (0: no learning), bias limit, the accelerometer gate's squared bounds
        self._gains = (c.w_acc_rad_s, c.w_gyro_bias, c.bias_max_rad_s, lo * lo, hi * hi)

    @property
    def q(self) -> tuple[float, float, float, float] | None:
        """Present attitude estimate (w, x, y, z), or None before initialisation."""
        return self._q

    def update(self, gyro_rad_s, accel_m_s2, dt_s: float, mag=None, accel_ned_m_s2=None) -> Estimate | None:
        """Fuse one IMU sample.

        Parameters
        ----------
        gyro_rad_s : sequence of 3 float
            Measured body rates, FRD, rad/s.
        accel_m_s2 : sequence of 3 float
            Measured specific force, FRD, m/s^2.
        dt_s : float
            Time since the previous sample, s (> 0).
        mag : sequence of 3 float, optional
            Measured magnetic field, FRD (any unit); None, or ``w_mag_rad_s = 0``, skips the
            heading correction.
        accel_ned_m_s2 : sequence of 3 float, optional
            The vehicle's kinematic acceleration in NED (PX4 ATT_ACC_COMP: the derivative of
            the GPS velocity), m/s^2. Given, it is taken out of the specific force before the
            tilt correction (``accel - R^T a``) and the 0.9..1.1 g gate is not applied, as in
            PX4; without it a sustained acceleration (a tilted hover holding height) pulls the
            estimate towards level.

        Returns
        -------
        Estimate or None
            The new estimate; the previous one when an input is not finite (counted in
            :attr:`rejected`); None when nothing has been estimated yet.
        """
        gx, gy, gz = gyro_rad_s
        ax, ay, az = accel_m_s2
        # one finiteness test for all inputs: a sum is finite only if every term is
        total = gx + gy + gz + ax + ay + az + dt_s
        if mag is not None:
            total += mag[0] + mag[1] + mag[2]
        if not _isfinite(total) or not dt_s > 0.0:
            self.rejected += 1
            return self._last
        use_mag = mag is not None and self._use_mag_gain
        q = self._q
        if q is None:
            try:
                q = self._q = attitude_from_accel_mag(accel_m_s2, mag if use_mag else None, self.config.mag_declination_rad)
            except ValueError:
                self.rejected += 1
                return self._last
        w_acc, w_gyro_bias, lim, lo2, hi2 = self._gains
        spin = _sqrt(gx * gx + gy * gy + gz * gz)
        w, x, y, z = q
        # k = R^T (0, 0, 1), the estimated down direction in the body: R^T's last column
        kx = 2.0 * (x * z - w * y)
        ky = 2.0 * (y * z + w * x)
        cx = cy = cz = 0.0
        if use_mag:
            mn, me, _ = _rotate_to_ned(q, (float(mag[0]), float(mag[1]), float(mag[2])))
            err = wrap_pi(_atan2(me, mn) - self.config.mag_declination_rad)
            gain = min(spin / MAG_SPIN_RATE_RAD_S, MAG_SPIN_GAIN_MAX) if spin > MAG_SPIN_RATE_RAD_S else 1.0
            bx, by, bz = _rotate_to_body(q, (0.0, 0.0, -err))
            k = self.config.w_mag_rad_s * gain
            cx, cy, cz = bx * k, by * k, bz * k
        kz = w * w - x * x - y * y + z * z
        if accel_ned_m_s2 is not None:
            # the kinematic acceleration in the body, R^T a (_rotate_to_body; its z column is k)
            vx, vy, vz = accel_ned_m_s2
            ax -= (1.0 - 2.0 * (y * y + z * z)) * vx + 2.0 * (x * y + w * z) * vy + kx * vz
            ay -= 2.0 * (x * y - w * z) * vx + (1.0 - 2.0 * (x * x + z * z)) * vy + ky * vz
            az -= 2.0 * (x * z + w * y) * vx + 2.0 * (y * z - w * x) * vy + (1.0 - 2.0 * (x * x + y * y)) * vz
            a2 = ax * ax + ay * ay + az * az
            tilt = a2 > 0.0
        else:
            a2 = ax * ax + ay * ay + az * az
            tilt = lo2 < a2 < hi2
        if tilt:
            inv = w_acc / _sqrt(a2)
            cx += (ky * az - kz * ay) * inv
            cy += (kz * ax - kx * az) * inv
            cz += (kx * ay - ky * ax) * inv
        b = self.gyro_bias_rad_s
        if spin < BIAS_LEARN_RATE_RAD_S and w_gyro_bias:
            gb = w_gyro_bias * dt_s
            # each component min(lim, max(-lim, .)), NaN -> -lim
            v = b[0] - cx * gb
            b[0] = (v if v < lim else lim) if v > -lim else -lim
            v = b[1] - cy * gb
            b[1] = (v if v < lim else lim) if v > -lim else -lim
            v = b[2] - cz * gb
            b[2] = (v if v < lim else lim) if v > -lim else -lim
        p, qr, r = gx - b[0], gy - b[1], gz - b[2]
        ox, oy, oz = p + cx, qr + cy, r + cz
        h = 0.5 * dt_s
        w, x, y, z = (
            w + h * (-x * ox - y * oy - z * oz),
            x + h * (w * ox + y * oz - z * oy),
            y + h * (w * oy - x * oz + z * ox),
            z + h * (w * oz + x * oy - y * ox),
        )
        n = _sqrt(w * w + x * x + y * y + z * z)
        if not (n > 0.0 and _isfinite(n)):  # cannot happen with finite inputs; PX4 keeps the last
            self.rejected += 1
            return self._last
        w, x, y, z = w / n, x / n, y / n, z / n
        self._q = (w, x, y, z)
        roll, pitch, yaw = quat_to_euler(w, x, y, z)
        self._last = last = _new_tuple(Estimate, (w, x, y, z, roll, pitch, yaw, p, qr, r))
        return last
