# cython: language_level=3, boundscheck=False, wraparound=False, cdivision=True, initializedcheck=False
"""Compiled kernels of the controller core: rotations and the attitude estimator's update.

This module owns the per-step numerics that run once per IMU sample (1 kHz in the
``realistic`` preset), where the interpreter's cost per float operation made the realism
models cost half a step of ``run``: :func:`quat_to_euler` and :func:`wrap_pi` (re-exported by
:mod:`sitl_bridge.core.frames`, the one implementation for the whole package) and
:class:`EstimatorCore`, the state and update of
:class:`~sitl_bridge.core.estimator.AttitudeEstimator` (documented there, with PX4's
parameters and the equations).

Numerics: C doubles, the same operations in the same order as the Python they replaced,
built with ``-ffp-contract=off`` (no fused multiply-add) and without fast-math, calling the
same libm for ``sqrt``, ``atan2``, ``asin`` and ``fmod``: the results are bit for bit those of
the former Python (the reference traces in ``tests/`` check it). :class:`PolicyCore` is the
forward pass of a trained gain policy (:class:`sitl_bridge.policy.PolicyScheduler`); its sums
run in a fixed order (each output unit accumulates its inputs first to last), so a policy flies
the same bits on every CPU, whatever BLAS numpy was built with (for a given libm's ``tanh``). Cython, compiled at install
(``pip install -e .`` or ``make``) by ``hatch_build.py``.
"""

from libc.math cimport asin, atan2, fmod, isfinite, sqrt, tanh, M_PI
from libc.stdlib cimport free, malloc


cdef extern from "_policy_kernel.h":
    void policy_layer(const double* x, const double* w, double* y, int n_in, int n_out) noexcept nogil

#: PX4's spin rate above which the magnetometer gain grows (50 deg/s), rad/s.
MAG_SPIN_RATE_RAD_S = 0.873
#: PX4's largest magnetometer gain multiplier while spinning.
MAG_SPIN_GAIN_MAX = 10.0
#: PX4's spin rate below which the gyro bias is learned (10 deg/s), rad/s.
BIAS_LEARN_RATE_RAD_S = 0.175

cdef double _MAG_SPIN = MAG_SPIN_RATE_RAD_S
cdef double _MAG_GAIN_MAX = MAG_SPIN_GAIN_MAX
cdef double _BIAS_RATE = BIAS_LEARN_RATE_RAD_S

cdef object _tuple_new = tuple.__new__


cdef inline double _wrap_pi(double angle_rad) noexcept nogil:
    cdef double a = fmod(angle_rad + M_PI, 2.0 * M_PI)
    if a <= 0.0:
        a += 2.0 * M_PI
    return a - M_PI


def wrap_pi(double angle_rad):
    """Wrap an angle to (-pi, pi], rad."""
    return _wrap_pi(angle_rad)


cdef inline void _q2e(double w, double i, double j, double k, double* roll, double* pitch, double* yaw) noexcept nogil:
    """ZYX Euler angles of a unit quaternion."""
    cdef double s = 2.0 * (w * j - k * i)
    roll[0] = atan2(2.0 * (w * i + j * k), 1.0 - 2.0 * (i * i + j * j))
    pitch[0] = asin(-1.0 if s < -1.0 else (1.0 if s > 1.0 else s))
    yaw[0] = atan2(2.0 * (w * k + i * j), 1.0 - 2.0 * (j * j + k * k))


def quat_to_euler(double qw, double qx, double qy, double qz):
    """Scalar-first quaternion to ZYX Euler angles (roll, pitch, yaw), rad.

    The quaternion need not be exactly unit length (it is normalised here).

    Raises
    ------
    ValueError
        When the quaternion's norm is zero or not finite.
    """
    cdef double n = sqrt(qw * qw + qx * qx + qy * qy + qz * qz)
    cdef double roll, pitch, yaw
    if n == 0.0 or not isfinite(n):
        raise ValueError("quaternion has zero or non-finite norm")
    _q2e(qw / n, qx / n, qy / n, qz / n, &roll, &pitch, &yaw)
    return (roll, pitch, yaw)


cdef class EstimatorCore:
    """State and update of the PX4 ``attitude_estimator_q`` filter (see
    :class:`~sitl_bridge.core.estimator.AttitudeEstimator`, which extends this class and
    calls :meth:`configure` with these).

    Parameters of :meth:`configure`
    -------------------------------
    w_acc, w_mag, w_gyro_bias, bias_max : float
        Gains (rad/s, rad/s, 1/s) and the limit of each learned bias component (rad/s).
    declination : float
        Magnetic declination, rad.
    accel_lo2, accel_hi2 : float
        Squared bounds of the accelerometer norm inside which the tilt is corrected, (m/s^2)^2.
    estimate_type : type
        The named tuple :meth:`update` returns (``Estimate``).
    initial_from_sensors : callable
        ``f(accel, mag_or_None, declination) -> (w, x, y, z)``: the attitude at rest from the
        first sample (raises ValueError when it cannot be found).
    """

    cdef double _w, _x, _y, _z, _b0, _b1, _b2
    cdef bint _have_q
    cdef double _w_acc, _w_mag, _w_bias, _lim, _decl, _lo2, _hi2
    cdef bint _use_mag_gain
    cdef object _estimate, _init
    cdef object _last
    #: Updates refused because an input was not finite (the estimate was kept).
    cdef public long rejected

    def __cinit__(self, *args, **kwargs):
        self._have_q = False
        self._b0 = self._b1 = self._b2 = 0.0
        self._last = None
        self.rejected = 0

    def configure(self, double w_acc, double w_mag, double w_gyro_bias, double bias_max, double declination,
                  double accel_lo2, double accel_hi2, estimate_type, initial_from_sensors):
        """Set the gains and the callbacks (the parameters of the class)."""
        self._w_acc, self._w_mag, self._w_bias, self._lim = w_acc, w_mag, w_gyro_bias, bias_max
        self._decl, self._lo2, self._hi2 = declination, accel_lo2, accel_hi2
        self._use_mag_gain = w_mag > 0.0
        self._estimate, self._init = estimate_type, initial_from_sensors

    def set_state(self, q, gyro_bias):
        """Set the attitude (w, x, y, z, unit length; None: not initialised) and the learned gyro bias (rad/s)."""
        if q is None:
            self._have_q = False
        else:
            self._w, self._x, self._y, self._z = q
            self._have_q = True
        self._b0, self._b1, self._b2 = gyro_bias

    @property
    def q(self):
        """Present attitude estimate (w, x, y, z), or None before initialisation."""
        return (self._w, self._x, self._y, self._z) if self._have_q else None

    @property
    def gyro_bias_rad_s(self):
        """Learned gyro bias, the sensor's (subtracted from the gyro), rad/s: a tuple of 3."""
        return (self._b0, self._b1, self._b2)

    def update(self, gyro_rad_s, accel_m_s2, double dt_s, mag=None, accel_ned_m_s2=None):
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
        cdef double gx, gy, gz, ax, ay, az
        gx, gy, gz = gyro_rad_s
        ax, ay, az = accel_m_s2
        return self._fuse(gx, gy, gz, ax, ay, az, dt_s, mag, accel_ned_m_s2)

    def update_sample(self, sample, double dt_s, accel_ned_m_s2=None):
        """:meth:`update` of one sample of 6 values, without a magnetometer.

        ``sample`` is (gyro p, q, r rad/s, specific force x, y, z m/s^2), FRD: the order of
        :attr:`~sitl_bridge.sim.vehicle.Vehicle.sensor` and of HIL_SENSOR's decode. The same
        fusion as :meth:`update` (one implementation), without splitting the sample in two.
        """
        cdef double gx, gy, gz, ax, ay, az
        gx, gy, gz, ax, ay, az = sample
        return self._fuse(gx, gy, gz, ax, ay, az, dt_s, None, accel_ned_m_s2)

    cdef object _fuse(self, double gx, double gy, double gz, double ax, double ay, double az, double dt_s, mag,
                      accel_ned_m_s2):
        """The fusion of one sample (:meth:`update`)."""
        cdef double mx = 0.0, my = 0.0, mz = 0.0, vx = 0.0, vy = 0.0, vz = 0.0
        cdef double total, spin, kx, ky, kz, cx, cy, cz, a2, inv, gb, v, p, qr, r, ox, oy, oz, h, n
        cdef double w, x, y, z, w1, x1, y1, z1, mn, me, err, gain, kk, roll, pitch, yaw
        cdef bint use_mag, tilt, comp
        # one finiteness test for all inputs: a sum is finite only if every term is
        total = gx + gy + gz + ax + ay + az + dt_s
        if mag is not None:
            mx, my, mz = mag
            total += mx + my + mz
        if not isfinite(total) or not dt_s > 0.0:
            self.rejected += 1
            return self._last
        use_mag = mag is not None and self._use_mag_gain
        if not self._have_q:
            try:
                self._w, self._x, self._y, self._z = self._init((ax, ay, az), mag if use_mag else None, self._decl)
            except ValueError:
                self.rejected += 1
                return self._last
            self._have_q = True
        comp = accel_ned_m_s2 is not None
        if comp:
            vx, vy, vz = accel_ned_m_s2
        w, x, y, z = self._w, self._x, self._y, self._z
        spin = sqrt(gx * gx + gy * gy + gz * gz)
        # k = R^T (0, 0, 1), the estimated down direction in the body: R^T's last column
        kx = 2.0 * (x * z - w * y)
        ky = 2.0 * (y * z + w * x)
        cx = cy = cz = 0.0
        if use_mag:
            # the field in NED, R(q) m: its north and east components
            mn = (1.0 - 2.0 * (y * y + z * z)) * mx + 2.0 * (x * y - w * z) * my + 2.0 * (x * z + w * y) * mz
            me = 2.0 * (x * y + w * z) * mx + (1.0 - 2.0 * (x * x + z * z)) * my + 2.0 * (y * z - w * x) * mz
            err = _wrap_pi(atan2(me, mn) - self._decl)
            if spin > _MAG_SPIN:
                gain = spin / _MAG_SPIN
                if gain > _MAG_GAIN_MAX:
                    gain = _MAG_GAIN_MAX
            else:
                gain = 1.0
            kk = self._w_mag * gain
            # R(q)^T (0, 0, -err): the NED correction in the body
            cx = (2.0 * (x * z - w * y) * -err) * kk
            cy = (2.0 * (y * z + w * x) * -err) * kk
            cz = ((1.0 - 2.0 * (x * x + y * y)) * -err) * kk
        kz = w * w - x * x - y * y + z * z
        if comp:
            # the kinematic acceleration in the body, R^T a (its z column is k)
            ax -= (1.0 - 2.0 * (y * y + z * z)) * vx + 2.0 * (x * y + w * z) * vy + kx * vz
            ay -= 2.0 * (x * y - w * z) * vx + (1.0 - 2.0 * (x * x + z * z)) * vy + ky * vz
            az -= 2.0 * (x * z + w * y) * vx + 2.0 * (y * z - w * x) * vy + (1.0 - 2.0 * (x * x + y * y)) * vz
            a2 = ax * ax + ay * ay + az * az
            tilt = a2 > 0.0
        else:
            a2 = ax * ax + ay * ay + az * az
            tilt = self._lo2 < a2 < self._hi2
        if tilt:
            inv = self._w_acc / sqrt(a2)
            cx += (ky * az - kz * ay) * inv
            cy += (kz * ax - kx * az) * inv
            cz += (kx * ay - ky * ax) * inv
        if spin < _BIAS_RATE and self._w_bias != 0.0:
            gb = self._w_bias * dt_s
            # each component min(lim, max(-lim, .)), NaN -> -lim
            v = self._b0 - cx * gb
            self._b0 = (v if v < self._lim else self._lim) if v > -self._lim else -self._lim
            v = self._b1 - cy * gb
            self._b1 = (v if v < self._lim else self._lim) if v > -self._lim else -self._lim
            v = self._b2 - cz * gb
            self._b2 = (v if v < self._lim else self._lim) if v > -self._lim else -self._lim
        p, qr, r = gx - self._b0, gy - self._b1, gz - self._b2
        ox, oy, oz = p + cx, qr + cy, r + cz
        h = 0.5 * dt_s
        w1 = w + h * (-x * ox - y * oy - z * oz)
        x1 = x + h * (w * ox + y * oz - z * oy)
        y1 = y + h * (w * oy - x * oz + z * ox)
        z1 = z + h * (w * oz + x * oy - y * ox)
        n = sqrt(w1 * w1 + x1 * x1 + y1 * y1 + z1 * z1)
        if not (n > 0.0 and isfinite(n)):  # cannot happen with finite inputs; PX4 keeps the last
            self.rejected += 1
            return self._last
        w, x, y, z = w1 / n, x1 / n, y1 / n, z1 / n
        self._w, self._x, self._y, self._z = w, x, y, z
        # quat_to_euler of a quaternion just normalised: its own normalisation, as the Python did
        n = sqrt(w * w + x * x + y * y + z * z)
        _q2e(w / n, x / n, y / n, z / n, &roll, &pitch, &yaw)
        self._last = last = _tuple_new(self._estimate, (w, x, y, z, roll, pitch, yaw, p, qr, r))
        return last


cdef class PolicyCore:
    """The forward pass of an exported actor, folded: clip, products, ReLU, tanh, scaling.

    Parameters
    ----------
    layers : sequence of ndarray
        The folded layer matrices (:class:`sitl_bridge.policy.PolicyScheduler` builds them):
        layer ``k`` has shape (n_in_k, n_out_k), float64; the first takes the clipped raw
        observation with a constant 1 appended (the normalisation and every bias are folded
        in), ``n_in_{k+1} = n_out_k``, and the last gives the two pre-tanh outputs.
    obs_low, obs_high : sequence of float, length n_obs
        Clip of the raw observation (``mean -+ clip * std`` of the training normalisation).
    span, mid : (float, float)
        Output scaling: gain = mid + span * tanh(output), for (b, w_c).

    Notes
    -----
    Each output unit is ``sum_i x_i * W[i, j]`` accumulated from ``i = 0`` upwards in C doubles
    (``-ffp-contract=off``, no fast-math); ReLU keeps NaN (as ``np.maximum``), clipping passes
    NaN through, so a NaN observation gives a NaN output (an infinite one is clipped like any
    other value). ``tanh`` is the C library's: the bits are the same on any CPU for a given libm.
    """

    cdef double* _w
    cdef int* _dims  # n_in, n_out per layer
    cdef int _n_layers
    cdef int _width
    cdef double* _lo
    cdef double* _hi
    cdef double* _x
    cdef double* _y
    cdef readonly int n_obs
    cdef double _span_b, _span_w, _mid_b, _mid_w

    def __cinit__(self, layers, obs_low, obs_high, span, mid):
        cdef int k, i, j, n_in, n_out, total = 0, off = 0
        cdef const double[:, ::1] m
        mats = list(layers)  # C-contiguous float64 buffers, read-only ones too (the memoryview refuses others)
        self._n_layers = len(mats)
        if self._n_layers < 1:
            raise ValueError("a policy needs at least one layer")
        self.n_obs = len(obs_low)
        if len(obs_high) != self.n_obs:
            raise ValueError("obs_low and obs_high differ in length")
        self._dims = <int*>malloc(2 * self._n_layers * sizeof(int))
        if self._dims == NULL:
            raise MemoryError()
        self._width = self.n_obs + 1
        for k in range(self._n_layers):
            m = mats[k]
            n_in, n_out = m.shape[0], m.shape[1]
            expect = self.n_obs + 1 if k == 0 else self._dims[2 * k - 1]
            if n_in != expect:
                raise ValueError(f"layer {k} takes {n_in} inputs, expected {expect}")
            self._dims[2 * k] = n_in
            self._dims[2 * k + 1] = n_out
            total += n_in * n_out
            if n_out > self._width:
                self._width = n_out
        if self._dims[2 * self._n_layers - 1] != 2:
            raise ValueError("the last layer must give 2 outputs (b, w_c)")
        self._w = <double*>malloc(total * sizeof(double))
        self._lo = <double*>malloc(self.n_obs * sizeof(double))
        self._hi = <double*>malloc(self.n_obs * sizeof(double))
        self._x = <double*>malloc(self._width * sizeof(double))
        self._y = <double*>malloc(self._width * sizeof(double))
        if self._w == NULL or self._lo == NULL or self._hi == NULL or self._x == NULL or self._y == NULL:
            raise MemoryError()
        for k in range(self._n_layers):
            m = mats[k]
            n_in, n_out = self._dims[2 * k], self._dims[2 * k + 1]
            for i in range(n_in):
                for j in range(n_out):
                    self._w[off + i * n_out + j] = m[i, j]
            off += n_in * n_out
        for i in range(self.n_obs):
            self._lo[i] = obs_low[i]
            self._hi[i] = obs_high[i]
        self._span_b, self._span_w = span
        self._mid_b, self._mid_w = mid

    def __dealloc__(self):
        free(self._w)
        free(self._dims)
        free(self._lo)
        free(self._hi)
        free(self._x)
        free(self._y)

    cdef void _forward(self, tuple row, double* b, double* wc):
        cdef int i, j, k, n_in, n_out, n = self.n_obs, off = 0, last = self._n_layers - 1
        cdef double v
        cdef double* x = self._x
        cdef double* y = self._y
        cdef double* t
        for i in range(n):
            v = <double>row[i]
            # NaN passes through (comparisons are False)
            x[i] = self._lo[i] if v < self._lo[i] else self._hi[i] if v > self._hi[i] else v
        x[n] = 1.0
        for k in range(self._n_layers):
            n_in, n_out = self._dims[2 * k], self._dims[2 * k + 1]
            policy_layer(x, self._w + off, y, n_in, n_out)
            off += n_in * n_out
            if k < last:
                for j in range(n_out):
                    if y[j] < 0.0:  # ReLU; NaN stays NaN
                        y[j] = 0.0
            t = x
            x = y
            y = t
        b[0] = self._mid_b + self._span_b * tanh(x[0])
        wc[0] = self._mid_w + self._span_w * tanh(x[1])

    def forward(self, row):
        """(b, w_c) for one raw observation (a sequence of n_obs floats), NaN kept."""
        cdef double b, wc
        if len(row) != self.n_obs:
            raise ValueError(f"an observation of {len(row)} values, expected {self.n_obs}")
        self._forward(tuple(row), &b, &wc)
        return (b, wc)

    def decide(self, list rows):
        """Per observation (each a tuple of n_obs floats) the gains (b, w_c), or None where
        either is not finite and positive (the caller's fallback)."""
        cdef double b, wc
        cdef list out = []
        cdef tuple row
        for obj in rows:
            row = <tuple?>obj
            if len(row) != self.n_obs:
                raise ValueError(f"an observation of {len(row)} values, expected {self.n_obs}")
            self._forward(row, &b, &wc)
            if b > 0.0 and wc > 0.0 and isfinite(b) and isfinite(wc):
                out.append((b, wc))
            else:
                out.append(None)
        return out
