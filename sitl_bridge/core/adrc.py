"""Linear ADRC for one attitude axis (the paper's Section 3.1).

Three parts, each discretised exactly for a fixed sample time ``dt_s``:

* :class:`TrackingDifferentiator` -- the second-order filter w_n^2 / (s^2 + 2 xi w_n s + w_n^2)
  (w_n = 20 rad/s, xi = 1 in the paper) giving a smooth reference r and its rate r'.
* :class:`ExtendedStateObserver` -- third-order linear ESO of y'' = f + b u with all observer
  poles at s = -w_o, w_o = 5 w_c. It is the *current* discrete observer of Miklosovic, Radke
  and Gao (2006, "Discrete implementation and generalization of the extended state
  observer"): ZOH model of the triple integrator plus the closed-form gains that put all three
  poles of the estimation error at z = beta = exp(-w_o dt). Since 0 < beta < 1 for every
  w_o > 0, the observer is stable for any bandwidth a policy may choose, at any sample time,
  which forward-Euler discretisation is not. Gains b and w_c can change every step without
  resetting the state.
* :class:`AdrcAxis` -- PD law u0 = w_c^2 (r - z1) + 2 w_c (r' - z2), u = (u0 - z3) / b, with the
  ESO fed the control actually applied after saturation (:meth:`AdrcAxis.set_applied`).

Plain Python floats in the hot path (a 3-vector in numpy costs more than the arithmetic).
"""

from __future__ import annotations

import math

import numpy as np

_PI = math.pi
_TWO_PI = 2.0 * math.pi
fmod = math.fmod


def observer_gains(wo_rad_s: float, dt_s: float) -> tuple[float, float, float]:
    """Gains (l1, l2, l3) of the current discrete ESO with all poles at exp(-w_o dt).

    Parameters
    ----------
    wo_rad_s : float
        Observer bandwidth w_o, rad/s (> 0).
    dt_s : float
        Sample time, s.
    """
    beta = math.exp(-wo_rad_s * dt_s)
    om = 1.0 - beta
    return (1.0 - beta**3, 1.5 * om * om * (1.0 + beta) / dt_s, om**3 / (dt_s * dt_s))


def observer_error_matrix(wo_rad_s: float, dt_s: float) -> np.ndarray:
    """Estimation-error transition matrix (I - L C) Phi of the discrete ESO, shape (3, 3).

    Its eigenvalues are the observer poles; used by tests and documentation.
    """
    h = dt_s
    phi = np.array([[1.0, h, 0.5 * h * h], [0.0, 1.0, h], [0.0, 0.0, 1.0]])
    gain = np.array(observer_gains(wo_rad_s, dt_s)).reshape(3, 1)
    c = np.array([[1.0, 0.0, 0.0]])
    return (np.eye(3) - gain @ c) @ phi


class TrackingDifferentiator:
    """Second-order critically-or-otherwise damped reference filter, exact ZOH discretisation.

    Parameters
    ----------
    wn_rad_s : float
        Natural frequency w_n, rad/s.
    zeta : float
        Damping ratio xi.
    dt_s : float
        Sample time, s.
    """

    def __init__(self, wn_rad_s: float, zeta: float, dt_s: float) -> None:
        self.dt_s = dt_s
        self.set_parameters(wn_rad_s, zeta)
        self.r = 0.0
        self.rdot = 0.0

    def set_parameters(self, wn_rad_s: float, zeta: float) -> None:
        """Change w_n (rad/s) and xi in place, keeping the filter state (r, r')."""
        dt_s = self.dt_s
        if wn_rad_s <= 0.0 or zeta <= 0.0 or dt_s <= 0.0:
            raise ValueError("TD needs wn_rad_s > 0, zeta > 0, dt_s > 0")
        self.wn_rad_s = wn_rad_s
        self.zeta = zeta
        a = np.array([[0.0, 1.0], [-(wn_rad_s**2), -2.0 * zeta * wn_rad_s]])
        bvec = np.array([0.0, wn_rad_s**2])
        # exp(A h) by eigen-free series on the augmented matrix (small, exact to 1e-15).
        aug = np.zeros((3, 3))
        aug[:2, :2] = a * dt_s
        aug[:2, 2] = bvec * dt_s
        e = _expm(aug)
        self._p11, self._p12 = float(e[0, 0]), float(e[0, 1])
        self._p21, self._p22 = float(e[1, 0]), float(e[1, 1])
        self._g1, self._g2 = float(e[0, 2]), float(e[1, 2])

    def reset(self, r0: float, rdot0: float = 0.0) -> None:
        """Set the filter state: reference r0 (rad) and its rate rdot0 (rad/s)."""
        self.r = r0
        self.rdot = rdot0

    def update(self, v: float) -> tuple[float, float]:
        """Advance one sample with raw command ``v``; return the new (r, r')."""
        r, rd = self.r, self.rdot
        self.r = self._p11 * r + self._p12 * rd + self._g1 * v
        self.rdot = self._p21 * r + self._p22 * rd + self._g2 * v
        return self.r, self.rdot


def _expm(m: np.ndarray) -> np.ndarray:
    """Matrix exponential by scaling and squaring of a Taylor series (small matrices)."""
    norm = float(np.abs(m).sum(axis=1).max())
    s = max(0, int(math.ceil(math.log2(norm))) + 1) if norm > 0.5 else 0
    a = m / (2.0**s)
    out = np.eye(m.shape[0])
    term = np.eye(m.shape[0])
    for k in range(1, 20):
        term = term @ a / k
        out = out + term
    for _ in range(s):
        out = out @ out
    return out


class ExtendedStateObserver:
    """Current discrete linear ESO for y'' = f + b u (z1 ~ y, z2 ~ y', z3 ~ f).

    Parameters
    ----------
    dt_s : float
        Sample time, s.
    """

    def __init__(self, dt_s: float) -> None:
        if dt_s <= 0.0:
            raise ValueError("dt_s must be > 0")
        self.dt_s = dt_s
        self.z1 = 0.0
        self.z2 = 0.0
        self.z3 = 0.0
        self._wo = -1.0
        self._l1 = self._l2 = self._l3 = 0.0

    def reset(self, y0: float, ydot0: float = 0.0, f0: float = 0.0) -> None:
        """Set the estimates: y0 (rad), ydot0 (rad/s), f0 (rad/s^2)."""
        self.z1, self.z2, self.z3 = y0, ydot0, f0

    def update(self, y: float, bu_prev: float, wo_rad_s: float) -> None:
        """Predict with the last applied b*u (rad/s^2) and correct with measurement y (rad)."""
        if wo_rad_s != self._wo:
            self.set_bandwidth(wo_rad_s)
        h = self.dt_s
        z3 = self.z3
        acc = z3 + bu_prev
        z2 = self.z2 + h * acc
        z1 = self.z1 + h * self.z2 + 0.5 * h * h * acc
        err = y - z1
        self.z1 = z1 + self._l1 * err
        self.z2 = z2 + self._l2 * err
        self.z3 = z3 + self._l3 * err

    def set_bandwidth(self, wo_rad_s: float) -> None:
        """Observer gains for bandwidth ``wo_rad_s`` (rad/s); the estimates are kept."""
        self._l1, self._l2, self._l3 = observer_gains(wo_rad_s, self.dt_s)
        self._wo = wo_rad_s


class AdrcAxis:
    """ADRC of one axis: TD + ESO + PD law, gains changeable every step.

    Parameters
    ----------
    b : float
        Estimate of the control gain, (rad/s^2) per unit of u (u in N for roll/pitch
        differential force, N m for yaw torque).
    wc_rad_s : float
        Controller bandwidth w_c, rad/s.
    dt_s : float
        Control sample time, s.
    wo_ratio : float
        Observer bandwidth as a multiple of w_c (paper: 5).
    td_wn_rad_s, td_zeta : float
        Tracking differentiator natural frequency and damping (paper: 20, 1).
    use_td : bool
        Filter the command through the TD (paper: yes). Without it r is the raw command and
        r' = 0 (the closed loop is then k_p / (s^2 + k_d s + k_p)).
    wrap : bool
        Angle wraps at +-pi (yaw): the measurement is unwrapped continuously and the command
        is taken the short way round.
    """

    def __init__(
        self,
        b: float,
        wc_rad_s: float,
        dt_s: float,
        wo_ratio: float = 5.0,
        td_wn_rad_s: float = 20.0,
        td_zeta: float = 1.0,
        use_td: bool = True,
        wrap: bool = False,
    ) -> None:
        self.dt_s = dt_s
        self.wo_ratio = wo_ratio
        self.use_td = use_td
        self.wrap = wrap
        self.td = TrackingDifferentiator(td_wn_rad_s, td_zeta, dt_s)
        self.eso = ExtendedStateObserver(dt_s)
        self.b = 1.0
        self.wc_rad_s = 1.0
        self.set_gains(b, wc_rad_s)
        self._bu_prev = 0.0
        self._y_meas_prev = 0.0
        self._y_cont = 0.0
        self.u = 0.0

    def set_gains(self, b: float, wc_rad_s: float) -> None:
        """Change b and w_c (takes effect at the next update; observer state is kept)."""
        if not (b > 0.0 and math.isfinite(b)):
            raise ValueError(f"ADRC b must be finite and > 0, got {b}")
        if not (wc_rad_s > 0.0 and math.isfinite(wc_rad_s)):
            raise ValueError(f"ADRC w_c must be finite and > 0, got {wc_rad_s}")
        self.b = b
        self.wc_rad_s = wc_rad_s
        self._wc2 = wc_rad_s * wc_rad_s  # the PD law's w_c^2 and 2 w_c, computed once
        self._2wc = 2.0 * wc_rad_s

    def set_td_bandwidth(self, wn_rad_s: float) -> None:
        """Change the TD natural frequency, keeping its state."""
        self.td.set_parameters(wn_rad_s, self.td.zeta)

    def reset(self, y0: float) -> None:
        """Start at rest at measured angle y0 (rad): TD and ESO at y0, zero rates."""
        self._y_meas_prev = y0
        self._y_cont = y0
        self.td.reset(y0, 0.0)
        self.eso.reset(y0)
        self._bu_prev = 0.0
        self.u = 0.0

    @property
    def z3(self) -> float:
        """Total-disturbance estimate, rad/s^2."""
        return self.eso.z3

    def update(self, command: float, y: float) -> float:
        """One control step: raw command and measurement (rad) in, desired u out.

        Call :meth:`set_applied` afterwards with the u the actuators could actually give.
        The observer and TD updates of :class:`ExtendedStateObserver` and
        :class:`TrackingDifferentiator` are written out here (same operations, same order):
        this runs three times every control step.
        """
        if self.wrap:
            # core.frames.wrap_pi(y - previous y) and wrap_pi(command - y), written out
            a = fmod(y - self._y_meas_prev + _PI, _TWO_PI)
            if a <= 0.0:
                a += _TWO_PI
            y_cont = self._y_cont + (a - _PI)
            self._y_meas_prev = y
            self._y_cont = y_cont
            a = fmod(command - y + _PI, _TWO_PI)
            if a <= 0.0:
                a += _TWO_PI
            command = y_cont + (a - _PI)
            y = y_cont
        wc = self.wc_rad_s
        b = self.b
        eso = self.eso
        wo = self.wo_ratio * wc
        if wo != eso._wo:
            eso.set_bandwidth(wo)
        # ExtendedStateObserver.update(y, self._bu_prev, wo)
        h = eso.dt_s
        z3 = eso.z3
        z2 = eso.z2
        acc = z3 + self._bu_prev
        z1 = eso.z1 + h * z2 + 0.5 * h * h * acc
        z2 = z2 + h * acc
        err = y - z1
        eso.z1 = z1 = z1 + eso._l1 * err
        eso.z2 = z2 = z2 + eso._l2 * err
        eso.z3 = z3 = z3 + eso._l3 * err
        if self.use_td:
            # TrackingDifferentiator.update(command)
            td = self.td
            r, rdot = td.r, td.rdot
            td.r = r_new = td._p11 * r + td._p12 * rdot + td._g1 * command
            td.rdot = rdot = td._p21 * r + td._p22 * rdot + td._g2 * command
            r = r_new
        else:
            r, rdot = command, 0.0
        u = (self._wc2 * (r - z1) + self._2wc * (rdot - z2) - z3) / b  # wc * wc, 2.0 * wc
        self.u = u
        self._bu_prev = b * u
        return u

    def set_applied(self, u_applied: float) -> None:
        """Tell the observer the control actually applied this step (after saturation)."""
        self.u = u_applied
        self._bu_prev = self.b * u_applied
