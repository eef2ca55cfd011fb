"""Linear ADRC for one attitude axis (the paper's Section 3.1): the one implementation.

Three parts, each discretised exactly for a fixed sample time ``dt_s``:

* the tracking differentiator (:class:`TrackingDifferentiator`): the second-order filter
  w_n^2 / (s^2 + 2 xi w_n s + w_n^2) (w_n = 20 rad/s, xi = 1 in the paper) giving a smooth
  reference r and its rate r', discretised by ZOH (:func:`td_coefficients`);
* the extended state observer: third-order linear ESO of y'' = f + b u with all observer
  poles at s = -w_o, w_o = 5 w_c. It is the *current* discrete observer of Miklosovic, Radke
  and Gao (2006, "Discrete implementation and generalization of the extended state
  observer"): ZOH model of the triple integrator,

      prediction  a = z3 + b u_{k-1};  z1 <- z1 + h z2 + h^2/2 a;  z2 <- z2 + h a
      correction  e = y_k - z1;  (z1, z2, z3) <- (z1, z2, z3) + (l1, l2, l3) e

  with the closed-form gains of :func:`observer_gains` that put all three poles of the
  estimation error at z = beta = exp(-w_o dt). Since 0 < beta < 1 for every w_o > 0, the
  observer is stable for any bandwidth a policy may choose, at any sample time, which
  forward-Euler discretisation is not;
* the PD law u0 = w_c^2 (r - z1) + 2 w_c (r' - z2), u = (u0 - z3) / b, with the ESO fed the
  control actually applied after saturation (:meth:`AdrcAxis.set_applied`).

:class:`AdrcAxis` keeps its state in the cells of two closures, ``update`` and
``set_applied``, which are the axis's step: a closure's variables are the cheapest state
Python has, and this runs three times every control step. Gains b and w_c can change every
step without resetting the state; what a gain scheduler or a ground station reads (``b``,
``wc_rad_s``, ``u``, ``z3``) is always current.
"""

from __future__ import annotations

import math

import numpy as np

_PI = math.pi
_TWO_PI = 2.0 * math.pi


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


def td_coefficients(wn_rad_s: float, zeta: float, dt_s: float) -> tuple[float, float, float, float, float, float]:
    """ZOH discretisation (p11, p12, g1, p21, p22, g2) of the tracking differentiator.

    ``r_{k+1} = p11 r_k + p12 r'_k + g1 v_k`` and ``r'_{k+1} = p21 r_k + p22 r'_k + g2 v_k``
    for the filter w_n^2 / (s^2 + 2 xi w_n s + w_n^2) with input v held over a sample.
    """
    if wn_rad_s <= 0.0 or zeta <= 0.0 or dt_s <= 0.0:
        raise ValueError("TD needs wn_rad_s > 0, zeta > 0, dt_s > 0")
    a = np.array([[0.0, 1.0], [-(wn_rad_s**2), -2.0 * zeta * wn_rad_s]])
    bvec = np.array([0.0, wn_rad_s**2])
    aug = np.zeros((3, 3))
    aug[:2, :2] = a * dt_s
    aug[:2, 2] = bvec * dt_s
    e = _expm(aug)
    return float(e[0, 0]), float(e[0, 1]), float(e[0, 2]), float(e[1, 0]), float(e[1, 1]), float(e[1, 2])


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


class TrackingDifferentiator:
    """The reference filter of :func:`td_coefficients` with its state (r, r').

    ``update(v)`` advances one sample with raw command ``v`` and returns the new (r, r');
    the ADRC axis and the MPC's reference both call it.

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
        c = td_coefficients(wn_rad_s, zeta, dt_s)
        self.wn_rad_s, self.zeta = wn_rad_s, zeta
        r = rdot = 0.0

        def update(v: float) -> tuple[float, float]:
            nonlocal r, rdot
            r0 = r
            r = p11 * r0 + p12 * rdot + g1 * v
            rdot = p21 * r0 + p22 * rdot + g2 * v
            return r, rdot

        def reset(r0: float, rdot0: float = 0.0) -> None:
            nonlocal r, rdot
            r, rdot = r0, rdot0

        def set_parameters(wn: float, z: float) -> None:
            nonlocal p11, p12, g1, p21, p22, g2
            p11, p12, g1, p21, p22, g2 = td_coefficients(wn, z, dt_s)
            self.wn_rad_s, self.zeta = wn, z

        def state() -> tuple[float, float]:
            return r, rdot

        p11, p12, g1, p21, p22, g2 = c
        self.update = update
        self.reset = reset
        self.set_parameters = set_parameters
        self.state = state
        """(r, r'): the reference (rad) and its rate (rad/s) now."""

    @property
    def r(self) -> float:
        """Filtered reference, rad."""
        return self.state()[0]

    @property
    def rdot(self) -> float:
        """Its rate, rad/s."""
        return self.state()[1]


class AdrcAxis:
    """ADRC of one axis: TD + ESO + PD law, gains changeable every step.

    ``update(command, y)`` (raw command and measurement, rad) returns the desired u; call
    ``set_applied(u)`` afterwards with the u the actuators could actually give: it returns the
    total-disturbance estimate z3 (rad/s^2) the step ended with, which the trace records.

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
        if dt_s <= 0.0:
            raise ValueError("dt_s must be > 0")
        self.dt_s = dt_s
        self.wo_ratio = wo_ratio
        self.use_td = use_td
        self.wrap = wrap
        self.td = td = TrackingDifferentiator(td_wn_rad_s, td_zeta, dt_s)
        td_update = td.update
        h, hh = dt_s, 0.5 * dt_s * dt_s
        fmod = math.fmod
        # state: the observer's estimates, b u of the last applied control, the applied u,
        # the unwrapped measurement (wrap) and the gains with what follows from them
        z1 = z2 = z3 = bu_prev = u_applied = 0.0
        y_prev = y_cont = 0.0
        bb = wc = wc2 = two_wc = l1 = l2 = l3 = 0.0

        def update(command: float, y: float) -> float:
            nonlocal z1, z2, z3, y_prev, y_cont
            if wrap:  # core.frames.wrap_pi(y - previous y) and wrap_pi(command - y)
                a = fmod(y - y_prev + _PI, _TWO_PI)
                if a <= 0.0:
                    a += _TWO_PI
                y_cont = yc = y_cont + (a - _PI)
                y_prev = y
                a = fmod(command - y + _PI, _TWO_PI)
                if a <= 0.0:
                    a += _TWO_PI
                command = yc + (a - _PI)
                y = yc
            acc = z3 + bu_prev
            p1 = z1 + h * z2 + hh * acc
            p2 = z2 + h * acc
            err = y - p1
            z1 = p1 = p1 + l1 * err
            z2 = p2 = p2 + l2 * err
            z3 = p3 = z3 + l3 * err
            if use_td:
                r, rdot = td_update(command)
            else:
                r, rdot = command, 0.0
            return (wc2 * (r - p1) + two_wc * (rdot - p2) - p3) / bb

        def set_applied(u: float) -> float:
            nonlocal bu_prev, u_applied
            u_applied = u
            bu_prev = bb * u
            return z3

        def set_gains(b_new: float, wc_new: float) -> None:
            nonlocal bb, wc, wc2, two_wc, l1, l2, l3
            if not (b_new > 0.0 and math.isfinite(b_new)):
                raise ValueError(f"ADRC b must be finite and > 0, got {b_new}")
            if not (wc_new > 0.0 and math.isfinite(wc_new)):
                raise ValueError(f"ADRC w_c must be finite and > 0, got {wc_new}")
            if wc_new != wc:
                l1, l2, l3 = observer_gains(wo_ratio * wc_new, h)
            bb, wc = b_new, wc_new
            wc2, two_wc = wc_new * wc_new, 2.0 * wc_new

        def reset(y0: float) -> None:
            nonlocal z1, z2, z3, bu_prev, u_applied, y_prev, y_cont
            z1, z2, z3 = y0, 0.0, 0.0
            bu_prev = u_applied = 0.0
            y_prev = y_cont = y0
            td.reset(y0, 0.0)

        def state() -> tuple[float, float, float, float, float, float, float]:
            return z1, z2, z3, u_applied, bb, wc, y_cont

        self.update = update
        self.set_applied = set_applied
        self.set_gains = set_gains
        self.reset = reset
        self._state = state
        set_gains(b, wc_rad_s)

    def set_td_bandwidth(self, wn_rad_s: float) -> None:
        """Change the TD natural frequency, keeping its state."""
        self.td.set_parameters(wn_rad_s, self.td.zeta)

    @property
    def b(self) -> float:
        """Control-gain estimate now."""
        return self._state()[4]

    @property
    def wc_rad_s(self) -> float:
        """Controller bandwidth w_c now, rad/s."""
        return self._state()[5]

    @property
    def u(self) -> float:
        """The control last applied (:meth:`set_applied`)."""
        return self._state()[3]

    @property
    def z3(self) -> float:
        """Total-disturbance estimate, rad/s^2."""
        return self._state()[2]

    @property
    def observer(self) -> tuple[float, float, float]:
        """The ESO's estimates (z1 rad, z2 rad/s, z3 rad/s^2); z1 is unwrapped for yaw."""
        return self._state()[:3]

    @property
    def observer_bandwidth_rad_s(self) -> float:
        """w_o = wo_ratio * w_c, rad/s."""
        return self.wo_ratio * self._state()[5]
