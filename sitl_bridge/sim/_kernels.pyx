# cython: language_level=3, boundscheck=False, wraparound=False, cdivision=True, initializedcheck=False
"""Compiled kernels of the actuators: the ESC-to-rotor pipeline and the battery, once per physics step.

This module owns the numerics of :mod:`sitl_bridge.sim.actuators` (steps 1 to 6 of its
docstring, which says what they model and with which sources): :func:`thrust_fraction`,
:func:`throttle_for_thrust`, :func:`lipo_segment`, :class:`BatteryCore` (extended by
:class:`~sitl_bridge.sim.actuators.Battery`) and :class:`ActuatorCore` (extended by
:class:`~sitl_bridge.sim.actuators.Actuators`). Deterministic: no randomness.

Numerics: C doubles, the same operations in the same order as the Python they replaced,
built with ``-ffp-contract=off`` and without fast-math, with libm's ``pow`` for the squares
and cubes Python's ``**`` computed: the results are bit for bit those of the former Python
(the reference traces in ``tests/`` check it). Cython, compiled at install by ``hatch_build.py``.
"""

from cpython.tuple cimport PyTuple_Check, PyTuple_GET_ITEM, PyTuple_GET_SIZE, PyTuple_GetSlice
from libc.math cimport INFINITY, pow, sqrt

#: Resting voltage of one LiPo cell against state of charge (0..1), V: a typical published
#: open-circuit curve (hobby LiPo discharge charts; 4.20 V full, 3.70 V near the middle of the
#: plateau is the "nominal" cell voltage; below 10 % the voltage falls steeply).
LIPO_SOC = (0.0, 0.05, 0.10, 0.20, 0.30, 0.40, 0.50, 0.60, 0.70, 0.80, 0.90, 1.00)
LIPO_OCV_V = (3.27, 3.61, 3.69, 3.73, 3.77, 3.79, 3.82, 3.87, 3.92, 3.97, 4.10, 4.20)

DEF N_LIPO = 12
cdef double _SOC[N_LIPO]
cdef double _OCV[N_LIPO]
for _i in range(N_LIPO):
    _SOC[_i] = LIPO_SOC[_i]
    _OCV[_i] = LIPO_OCV_V[_i]

#: 1.5 * 2^52: ``(y + M) - M`` is ``round(y)`` (half to even) for ``|y| < 2^51``.
cdef double _ROUND_MAGIC = 1.5 * 2.0 ** 52
#: How far the pipeline goes: the normalised commands, the ESC throttles, a step.
COMMAND, THROTTLE, SPIN = 0, 1, 2
DEF _COMMAND = 0
DEF _THROTTLE = 1
DEF _SPIN = 2


cdef inline double _thrust_fraction(double throttle, double factor) noexcept nogil:
    return (1.0 - factor) * throttle + factor * throttle * throttle


def thrust_fraction(double throttle, double factor):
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
    return _thrust_fraction(throttle, factor)


cdef inline double _throttle_for_thrust(double thrust, double factor) noexcept nogil:
    cdef double t = thrust if thrust > 0.0 else 0.0  # min(1, max(0, thrust)), NaN -> 0
    cdef double lin, den
    t = t if t < 1.0 else 1.0
    if factor == 0.0:  # linear: the root below is 2 t / (1 + sqrt(1)) = t exactly
        return t
    lin = 1.0 - factor
    # 2T / (lin + sqrt(lin^2 + 4 a T)) is the same root without the cancellation at small a.
    den = lin + sqrt(lin * lin + 4.0 * factor * t)
    return 0.0 if den == 0.0 else 2.0 * t / den


def throttle_for_thrust(double thrust, double factor):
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
    return _throttle_for_thrust(thrust, factor)


cdef struct Segment:
    double lo, hi, s0, v0, dv, ds


cdef inline Segment _segment(double s) noexcept nogil:
    cdef Segment g
    cdef int i = 1  # the first i >= 1 with s <= LIPO_SOC[i] (bisect_left; NaN: 1)
    while i < N_LIPO and _SOC[i] < s:
        i += 1
    if i == N_LIPO:  # s > 1: not after the callers' clip
        g.lo, g.hi, g.s0, g.v0, g.dv, g.ds = _SOC[N_LIPO - 1], INFINITY, _SOC[N_LIPO - 1], _OCV[N_LIPO - 1], 0.0, 1.0
        return g
    g.lo = -INFINITY if i == 1 else _SOC[i - 1]
    g.hi, g.s0, g.v0 = _SOC[i], _SOC[i - 1], _OCV[i - 1]
    g.dv, g.ds = _OCV[i] - _OCV[i - 1], _SOC[i] - _SOC[i - 1]
    return g


def lipo_segment(double s):
    """The piece of :data:`LIPO_OCV_V` that holds a state of charge ``s`` in [0, 1].

    Returns ``(lo, hi, s0, v0, dv, ds)``: the piece covers ``lo < s <= hi`` (``lo`` is -inf
    for the first), and the voltage on it is ``v0 + dv * (s - s0) / ds``. The last point
    (s = 1) is the degenerate piece (1, 1].
    """
    cdef Segment g = _segment(s)
    return (g.lo, g.hi, g.s0, g.v0, g.dv, g.ds)


cdef class BatteryCore:
    """State of one pack: state of charge, terminal voltage, current (see
    :class:`~sitl_bridge.sim.actuators.Battery`, which calls :meth:`configure`)."""

    #: State of charge, 0..1.
    cdef readonly double soc
    #: Terminal voltage of the last step, V.
    cdef readonly double voltage_v
    #: Current of the last step, A.
    cdef readonly double current_a
    cdef double _cells, _four_r, _charge_as
    cdef Segment _seg

    def configure(self, int cells, double internal_resistance_ohm, double capacity_ah, double soc, double voltage_v):
        """Set the pack (cells in series, resistance in ohm, capacity in A h) and its state."""
        self._cells = cells
        self._four_r = 4.0 * internal_resistance_ohm
        self._charge_as = 3600.0 * capacity_ah  # capacity, A s
        self.soc, self.voltage_v, self.current_a = soc, voltage_v, 0.0
        self._seg = _segment(soc)  # the OCV curve's piece at soc, looked up when soc leaves it

    cdef double _step(self, double power_w, double dt_s) noexcept:
        cdef double soc = self.soc  # in [0, 1]: the OCV's clip changes nothing
        cdef double e, disc, v, i
        if not (self._seg.lo < soc <= self._seg.hi):
            self._seg = _segment(soc)
        e = self._cells * (self._seg.v0 + self._seg.dv * (soc - self._seg.s0) / self._seg.ds)  # OCV on its piece
        disc = e * e - self._four_r * power_w
        v = 0.5 * (e + sqrt(disc)) if disc > 0.0 else 0.5 * e
        i = power_w / v if v > 0.0 else 0.0
        self.voltage_v = v
        self.current_a = i
        soc -= i * dt_s / self._charge_as
        self.soc = soc if soc > 0.0 else 0.0  # max(0, soc)
        return v

    def step(self, double power_w, double dt_s):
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
            near E, with E the open-circuit voltage); past the pack's maximum power ``E^2 / 4R``
            it stays at ``E / 2``.
        """
        return self._step(power_w, dt_s)


cdef class ActuatorCore:
    """Four rotors' ESC-to-speed pipeline and their state (see
    :class:`~sitl_bridge.sim.actuators.Actuators`, which calls :meth:`configure`)."""

    cdef double _w[4]
    cdef double _w_max, _a, _idle, _span, _n, _a_up, _a_down, _lim, _cm, _eff, _dt, _v_ref
    # libm's pow exponents, as data: a constant 2.0 lets a C compiler square by one multiplication,
    # which differs from libm's pow (what Python's ** 2 calls) in about 1 case in 1000
    cdef double _two, _three
    cdef bint _slew, _has_bat
    cdef BatteryCore _bat

    def configure(self, double max_speed_rad_s, double factor, double idle, double n_steps, double a_up,
                  double a_down, double max_step, double cm, double efficiency, double dt_s, double v_ref,
                  BatteryCore battery, rotors):
        """Set the constants (the docstring of :mod:`sitl_bridge.sim.actuators`), the pack (or None) and the rotor speeds."""
        self._w_max, self._a, self._idle, self._span, self._n = max_speed_rad_s, factor, idle, 1.0 - idle, n_steps
        self._a_up, self._a_down, self._lim, self._slew = a_up, a_down, max_step, max_step != INFINITY
        self._cm, self._eff, self._dt, self._v_ref = cm, efficiency, dt_s, v_ref
        self._two, self._three = 2.0, 3.0
        self._bat = battery
        self._has_bat = battery is not None
        self._w[0], self._w[1], self._w[2], self._w[3] = rotors

    @property
    def rotor_rad_s(self):
        """Rotor speeds, rad/s (a list, a copy)."""
        return [self._w[0], self._w[1], self._w[2], self._w[3]]

    cdef inline double _one(self, double v, bint from_speed, int stage, double w_top, double wi) noexcept:
        """Steps 1 to 5 for one rotor: the command, the throttle, or the speed after the step from ``wi``."""
        cdef double t, u, x, ss, nxt, d
        if from_speed:
            # the thrust fraction (v / w_max)^2 >= 0 (libm's pow, as Python's ** 2), clipped to 1, then its throttle
            t = pow(v / self._w_max, self._two) if v > 0.0 else 0.0  # NaN -> 0
            t = t if t < 1.0 else 1.0
            if self._a != 0.0:
                t = _throttle_for_thrust(t, self._a)
            u = (t - self._idle) / self._span
            u = (u if u < 1.0 else 1.0) if u > 0.0 else 0.0  # clipped to [0, 1]
        else:
            u = (1.0 if v > 1.0 else v) if v > 0.0 else 0.0  # clipped to [0, 1], NaN -> 0
        if stage == _COMMAND:
            return u
        x = self._idle + self._span * u
        if self._n != 0.0:
            # round(x n) / n: 0 <= x n <= 1999, where adding and taking away 1.5 2^52 rounds
            # half to even as round() does, and the integral float divides as the int would
            x = ((x * self._n + _ROUND_MAGIC) - _ROUND_MAGIC) / self._n
        if stage == _THROTTLE:
            return x
        ss = w_top * sqrt(_thrust_fraction(x, self._a) if self._a != 0.0 else x)  # thrust ~ w^2
        nxt = ss + (wi - ss) * (self._a_up if ss > wi else self._a_down)
        if self._slew:
            d = nxt - wi
            if d > self._lim:
                nxt = wi + self._lim
            elif d < -self._lim:
                nxt = wi - self._lim
        return nxt

    cdef tuple _spin(self, double v0, double v1, double v2, double v3, bint from_speed):
        cdef double w_top = self._w_max * self._bat.voltage_v / self._v_ref if self._has_bat else self._w_max
        cdef double w0 = self._one(v0, from_speed, _SPIN, w_top, self._w[0])
        cdef double w1 = self._one(v1, from_speed, _SPIN, w_top, self._w[1])
        cdef double w2 = self._one(v2, from_speed, _SPIN, w_top, self._w[2])
        cdef double w3 = self._one(v3, from_speed, _SPIN, w_top, self._w[3])
        cdef double mech
        self._w[0], self._w[1], self._w[2], self._w[3] = w0, w1, w2, w3
        if self._has_bat:  # this step's voltage sets the next step's top speed
            mech = self._cm * (pow(w0, self._three) + pow(w1, self._three) + pow(w2, self._three) + pow(w3, self._three))
            self._bat._step(mech / self._eff, self._dt)
        return (w0, w1, w2, w3)

    def stages(self, values, bint from_speed, int stage):
        """Steps 1 to 2 up to ``stage`` (:data:`COMMAND` or :data:`THROTTLE`) for any number of values: a list."""
        if stage == _SPIN:
            raise ValueError("stages() does not step the rotors: use step() or step_speed()")
        return [self._one(float(v), from_speed, stage, 0.0, 0.0) for v in values]

    def step(self, commands):
        """Advance one step with normalised commands and return the rotor speeds, rad/s.

        Parameters
        ----------
        commands : sequence of 4 float
            Normalised command per rotor, 0..1 (clipped; NaN is 0).

        Returns
        -------
        tuple of 4 float
            Rotor speeds at the end of the step, rad/s.
        """
        v0, v1, v2, v3 = commands
        return self._spin(v0, v1, v2, v3, False)

    def step_speed(self, speeds_rad_s):
        """:meth:`step` with the 4 wanted rotor speeds (rad/s, as the controller's mixer computes
        them) in place of commands, taken through the mixer's inverse."""
        v0, v1, v2, v3 = speeds_rad_s
        return self._spin(v0, v1, v2, v3, True)

    def step_speeds(self, double w1, double w2, double w3, double w4):
        """:meth:`step_speed` with the four rotor-speed commands (rad/s) as arguments (the physics loop's form)."""
        return self._spin(w1, w2, w3, w4, True)


from libc.math cimport cos, fmod, sin, M_PI


def ar1_filter(const double[:, ::1] drive, const double[::1] phi, const double[::1] b_prev, double[:, ::1] out):
    """The IMU's Gauss-Markov biases over a block: ``out[k, j] = phi[j] out[k-1, j] + drive[k, j]``, ``out[-1] = b_prev``.

    Column by column, in the operations of ``scipy.signal.lfilter([1], [1, -phi], drive,
    axis=0, zi=phi * b_prev)`` (direct form II transposed: ``y = z + 1 x``, ``z = 0 x - (-phi) y``),
    so its results are that filter's, bit for bit.

    Parameters
    ----------
    drive : float64 array, shape (n, m)
        The driving noise, one column per axis.
    phi : float64 array, shape (m,)
        Each column's factor.
    b_prev : float64 array, shape (m,)
        The biases before the block.
    out : float64 array, shape (n, m)
        Written with the biases.
    """
    cdef Py_ssize_t n = drive.shape[0], m = drive.shape[1], k, j
    cdef double z, y, x, a1, b1 = 0.0
    if phi.shape[0] != m or b_prev.shape[0] != m or out.shape[0] != n or out.shape[1] != m:
        raise ValueError("ar1_filter: the shapes of drive, phi, b_prev and out disagree")
    for j in range(m):
        a1 = -phi[j]
        z = phi[j] * b_prev[j]
        for k in range(n):
            x = drive[k, j]
            y = z + 1.0 * x
            out[k, j] = y
            z = x * b1 - y * a1


cdef class ImuCore:
    """The IMU's per-step sampling (see :class:`~sitl_bridge.sim.imu.ImuModel`, which extends
    this class, calls :meth:`configure`, and makes the noise blocks in ``_next_block``)."""

    cdef const double[:, ::1] _block
    cdef Py_ssize_t _row, _n_rows
    cdef long _k, _hold
    cdef bint _every, _vib
    cdef double _dt
    cdef double _phase[4]
    cdef double _a1[6]
    cdef double _a2[6]
    cdef object _gyro, _accel, _six
    cdef double _s[6]
    cdef long _built, _built_six
    cdef Py_ssize_t _at_rates, _at_force, _at_rotors
    #: IMU samples taken so far (a new one every ``physics_rate_hz / sample_rate_hz`` steps).
    cdef public long samples

    def __cinit__(self, *args, **kwargs):
        self._row = self._n_rows = 0
        self._k = 0
        self.samples = 0
        self._gyro = self._accel = (0.0, 0.0, 0.0)
        self._six = (0.0,) * 6
        self._built = self._built_six = 0
        self._at_rates, self._at_force, self._at_rotors = -1, -1, -1

    def configure(self, long hold, double physics_dt_s, phases, a1, a2):
        """Samples every ``hold`` physics steps of ``physics_dt_s``; vibration (rotor ``phases``,
        amplitudes ``a1``, ``a2`` of 6: gyro x y z, accelerometer x y z) when ``phases`` is not None."""
        cdef int i
        self._hold, self._dt = hold, physics_dt_s
        self._vib = phases is not None
        self._every = hold == 1 and not self._vib
        if self._vib:
            for i in range(4):
                self._phase[i] = phases[i]
            for i in range(6):
                self._a1[i], self._a2[i] = a1[i], a2[i]

    def set_block(self, const double[:, ::1] noise):
        """The next block's noise, shape (n, 6), read one row per sample from its first row on."""
        if noise.shape[1] != 6:
            raise ValueError("the noise block must have 6 columns")
        self._block = noise
        self._n_rows = noise.shape[0]
        self._row = 0

    @property
    def row(self):
        """Samples of the present block used."""
        return self._row

    @property
    def phases(self):
        """Rotor phases, rad (vibration on), a list of 4."""
        return [self._phase[0], self._phase[1], self._phase[2], self._phase[3]] if self._vib else None

    cdef void _vibration_now(self, rotor_rad_s, double* v):
        cdef double c1 = 0.0, s1 = 0.0, c2 = 0.0, s2 = 0.0, w, w2, c, s
        cdef int i
        for i in range(4):
            w = rotor_rad_s[i]
            w2 = w * w
            c, s = cos(self._phase[i]), sin(self._phase[i])
            c1 += w2 * c
            s1 += w2 * s
            c2 += w2 * (c * c - s * s)  # cos 2 phi
            s2 += w2 * 2.0 * s * c  # sin 2 phi
        v[0] = self._a1[0] * c1 + self._a2[0] * c2
        v[1] = self._a1[1] * s1 + self._a2[1] * s2
        v[2] = self._a1[2] * s1 + self._a2[2] * s2
        v[3] = self._a1[3] * c1 + self._a2[3] * c2
        v[4] = self._a1[4] * s1 + self._a2[4] * s2
        v[5] = self._a1[5] * s1 + self._a2[5] * s2

    def step(self, gyro_rad_s, accel_m_s2, rotor_rad_s=None):
        """Advance one physics step and return what the IMU reports now.

        Parameters
        ----------
        gyro_rad_s : sequence of 3 float
            True body rates p, q, r (FRD), rad/s.
        accel_m_s2 : sequence of 3 float
            True specific force (FRD), m/s^2; about (0, 0, -g) in hover.
        rotor_rad_s : sequence of 4 float, optional
            Rotor speeds, rad/s; needed (every step) only when vibration is on.

        Returns
        -------
        gyro : tuple of 3 float
            Measured body rates, rad/s.
        accel : tuple of 3 float
            Measured specific force, m/s^2.
        """
        cdef double g0, g1, g2, a0, a1, a2
        g0, g1, g2 = gyro_rad_s
        a0, a1, a2 = accel_m_s2
        self._advance(g0, g1, g2, a0, a1, a2, rotor_rad_s)
        if self._built != self.samples:
            self._built = self.samples
            self._gyro = (self._s[0], self._s[1], self._s[2])
            self._accel = (self._s[3], self._s[4], self._s[5])
        return self._gyro, self._accel

    def locate(self, Py_ssize_t rates_at, Py_ssize_t force_at, Py_ssize_t rotors_at):
        """Where :meth:`step_state` finds p, q, r, the specific force x, y, z and the four rotor
        speeds in a state (the first index of each run of fields)."""
        self._at_rates, self._at_force, self._at_rotors = rates_at, force_at, rotors_at

    def step_state(self, state):
        """:meth:`step` of a state (a sequence of floats with the fields where :meth:`locate` says).

        Returns
        -------
        sample : tuple of 6 float
            What the IMU reports now: gyro p, q, r (rad/s) then specific force x, y, z
            (m/s^2), FRD.
        """
        cdef Py_ssize_t i = self._at_rates, j = self._at_force, m = self._at_rotors
        if i < 0:
            raise ValueError("step_state needs locate() first")
        if not PyTuple_Check(state) or PyTuple_GET_SIZE(state) < max(i + 3, j + 3, m + 4):
            raise TypeError("step_state takes a tuple with the fields where locate() says (a VehicleState)")
        # the tuple's own items (a named tuple's indexing from C goes through its Python-level slot)
        self._advance(<double><object>PyTuple_GET_ITEM(state, i), <double><object>PyTuple_GET_ITEM(state, i + 1),
                      <double><object>PyTuple_GET_ITEM(state, i + 2), <double><object>PyTuple_GET_ITEM(state, j),
                      <double><object>PyTuple_GET_ITEM(state, j + 1), <double><object>PyTuple_GET_ITEM(state, j + 2),
                      PyTuple_GetSlice(state, m, m + 4) if self._vib else None)
        if self._built_six != self.samples:
            self._built_six = self.samples
            self._six = (self._s[0], self._s[1], self._s[2], self._s[3], self._s[4], self._s[5])
        return self._six

    cdef int _advance(self, double g0, double g1, double g2, double a0, double a1, double a2, rotor_rad_s) except -1:
        """One physics step of the true values; a new sample goes to ``_s`` (and ``samples`` counts it)."""
        cdef long k = self._k
        cdef double v[6]
        cdef double n0, n1, n2, n3, n4, n5
        cdef bint vib = False
        cdef int i
        cdef Py_ssize_t row
        self._k = k + 1
        if not self._every:
            if self._vib:
                if rotor_rad_s is None:
                    raise ValueError("rotor_rad_s is needed when IMU vibration is on")
                # Sampled at the phase of t_k, then advanced over the step at this step's speeds.
                if k % self._hold == 0:
                    self._vibration_now(rotor_rad_s, v)
                    vib = True
                for i in range(4):
                    self._phase[i] = fmod(self._phase[i] + <double>rotor_rad_s[i] * self._dt, 2.0 * M_PI)
            if k % self._hold:
                return 0
        if self._row >= self._n_rows:
            self._next_block()  # the subclass's: numpy's draws, then set_block
        row = self._row
        self._row = row + 1
        self.samples += 1
        n0, n1, n2 = self._block[row, 0], self._block[row, 1], self._block[row, 2]
        n3, n4, n5 = self._block[row, 3], self._block[row, 4], self._block[row, 5]
        if vib:
            n0, n1, n2, n3, n4, n5 = n0 + v[0], n1 + v[1], n2 + v[2], n3 + v[3], n4 + v[4], n5 + v[5]
        self._s[0], self._s[1], self._s[2] = g0 + n0, g1 + n1, g2 + n2
        self._s[3], self._s[4], self._s[5] = a0 + n3, a1 + n4, a2 + n5
        return 0
