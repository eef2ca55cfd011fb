"""Linear MPC of one attitude axis on the paper's design model y'' = b u (Section 4.1).

The paper compares its ADRC with an MPC "designed on the same second-order system with a
gain b" and gives neither horizon nor weights. This module is that baseline:

* Prediction model: the exact ZOH discretisation of the double integrator y'' = b u at the
  prediction step ``h`` (the control step unless ``pred_dt_s`` is given), state
  x = (angle, rate) = (y, y'), input u in the axis's own unit (N of differential force for
  roll and pitch, N m for yaw, as in :mod:`sitl_bridge.core.mixer`).
* Cost over the horizon of N moves (``h`` scales every stage so the weights mean the same at
  any rate: the sum approximates the integral of q_a e^2 + q_r e'^2 + r (u / u_max)^2)::

      J = sum_{k=1}^{N-1} h [q_a (y_k - r_k)^2 + q_r (y'_k - r'_k)^2]
          + (x_N - x_ref,N)' P_N (x_N - x_ref,N)
          + sum_{k=0}^{N-1} h r (u_k / u_max)^2

  with the terminal weight P_N the infinite-horizon (DARE) solution by default
  (``terminal="lqr"``: with the bounds inactive the first move is then exactly the
  infinite-horizon LQR's, whatever N) or the stage weight (``terminal="stage"``: plain
  finite-horizon LQ). The input is penalised as a fraction of its limit, so one set of
  weights fits roll/pitch (N) and yaw (N m) alike.
* Constraints: |u_k| <= u_max on every move (the differential force the mixer can deliver,
  see :func:`input_limits`).
* Solver: OSQP on the condensed QP (decision variables u_0..u_{N-1} only, constraint matrix
  the identity). P, A and the maps from the state and reference to the linear term are built
  once; each step only the linear term q is updated, and the solver is warm-started with the
  previous solution shifted by one move. A change of b rebuilds the numbers (not the
  sparsity) through ``OSQP.update(Px=...)``, and only when b really changes.

Reference: the raw command held over the horizon (r' = 0) by default. The MPC itself shapes
the transient within the input bound, which is the point of using it; a tracking
differentiator in front adds the TD's lag (about 0.1 s at w_n = 20 rad/s) to the error
against the raw command, on which the paper's indices are computed. With ``use_td`` the
reference is the :class:`~sitl_bridge.core.adrc.TrackingDifferentiator` output and its
exact preview over the horizon (the TD driven by the command held constant).

There is no disturbance model or integral action (the design model has none): a constant
disturbance torque leaves a steady offset, which is part of what the paper's gust case
shows.
"""

from __future__ import annotations

import math

import numpy as np
import osqp
import scipy.linalg
import scipy.sparse as sp

from sitl_bridge.core.adrc import TrackingDifferentiator, td_coefficients
from sitl_bridge.core.frames import wrap_pi
from sitl_bridge.core.params import QuadrotorParams

#: Defaults chosen on the paper-step scenario (see README, "MPC baseline").
DEFAULT_HORIZON = 20
DEFAULT_Q_ANGLE = 30.0
DEFAULT_Q_RATE = 0.066
DEFAULT_R = 1.0
CHECK_EVERY = 5


def input_limits(params: QuadrotorParams) -> tuple[float, float, float]:
    """Largest single-axis (u_roll N, u_pitch N, u_yaw N m) the mixer gives at hover.

    The mixer moves each rotor force by +-u/4 about the collective share F_h = m g / 4 and
    keeps thrust only while every rotor stays inside [F_min, F_max]; the bound that keeps the
    hover thrust is 4 min(F_h - F_min, F_max - F_h) (13.7 N for Table 1 with F_min = 0).
    Yaw moves the rotor pairs by the same amount through C_M / C_T.

    Parameters
    ----------
    params : QuadrotorParams
        Nominal model.
    """
    ct = params.ct_n_per_rad2_s2
    f_min = ct * params.rotor_min_rad_s**2
    f_max = ct * params.rotor_max_rad_s**2
    f_hover = params.mass_kg * 9.80665 / 4.0
    margin = min(f_hover - f_min, f_max - f_hover)
    if margin <= 0.0:
        raise ValueError("rotors cannot carry the weight: no differential force left")
    u = 4.0 * margin
    return u, u, u * params.cm_nm_per_rad2_s2 / ct


def double_integrator(b: float, h_s: float) -> tuple[np.ndarray, np.ndarray]:
    """ZOH model of y'' = b u at step h: A (2, 2), B (2,)."""
    return np.array([[1.0, h_s], [0.0, 1.0]]), np.array([0.5 * b * h_s * h_s, b * h_s])


class MpcAxis:
    """Constrained linear MPC of one axis, solved by OSQP every step.

    Same interface as :class:`~sitl_bridge.core.pid.PidAxis` (``update`` takes the body
    rate) and close to :class:`~sitl_bridge.core.adrc.AdrcAxis`.

    Parameters
    ----------
    b : float
        Model gain, (rad/s^2) per unit u.
    dt_s : float
        Control sample time, s.
    u_max : float
        Input bound (N for roll/pitch, N m for yaw), > 0.
    horizon : int
        Number of moves N (>= 1).
    q_angle : float
        Angle-error weight, 1/(rad^2 s).
    q_rate : float
        Rate-error weight, 1/((rad/s)^2 s).
    r : float
        Input weight on (u / u_max)^2, 1/s (> 0).
    pred_dt_s : float, optional
        Prediction step h (default: ``dt_s``). A multiple of ``dt_s`` stretches the horizon
        to N h at the same cost per solve.
    terminal : {"lqr", "stage"}
        Terminal weight: the DARE solution, or the stage weight.
    use_td : bool
        Track the TD output and its preview instead of the raw command.
    td_wn_rad_s, td_zeta : float
        TD parameters (as the ADRC's).
    wrap : bool
        Angle wraps at +-pi (yaw).
    eps : float
        OSQP absolute and relative tolerance.
    warm_start : bool
        Warm-start each solve from the previous plan shifted by one move (default). Off:
        every solve starts cold (for tests and timing).
    """

    def __init__(
        self,
        b: float,
        dt_s: float,
        u_max: float,
        horizon: int = DEFAULT_HORIZON,
        q_angle: float = DEFAULT_Q_ANGLE,
        q_rate: float = DEFAULT_Q_RATE,
        r: float = DEFAULT_R,
        pred_dt_s: float | None = None,
        terminal: str = "lqr",
        use_td: bool = False,
        td_wn_rad_s: float = 20.0,
        td_zeta: float = 1.0,
        wrap: bool = False,
        eps: float = 1e-6,
        warm_start: bool = True,
    ) -> None:
        if not (dt_s > 0.0 and math.isfinite(dt_s)):
            raise ValueError(f"MPC dt_s must be finite and > 0, got {dt_s}")
        if not (u_max > 0.0 and math.isfinite(u_max)):
            raise ValueError(f"MPC u_max must be finite and > 0, got {u_max}")
        if not (isinstance(horizon, int) and horizon >= 1):
            raise ValueError(f"MPC horizon must be an integer >= 1, got {horizon!r}")
        for nm, v in (("q_angle", q_angle), ("q_rate", q_rate)):
            if not (v >= 0.0 and math.isfinite(v)):
                raise ValueError(f"MPC {nm} must be finite and >= 0, got {v}")
        if not (r > 0.0 and math.isfinite(r)):
            raise ValueError(f"MPC r must be finite and > 0, got {r}")
        if terminal not in ("lqr", "stage"):
            raise ValueError(f"MPC terminal must be 'lqr' or 'stage', got {terminal!r}")
        h = dt_s if pred_dt_s is None else pred_dt_s
        if not (h > 0.0 and math.isfinite(h)):
            raise ValueError(f"MPC pred_dt_s must be finite and > 0, got {pred_dt_s}")
        self.dt_s = dt_s
        self.pred_dt_s = h
        self.u_max = u_max
        self.horizon = horizon
        self.q_angle = q_angle
        self.q_rate = q_rate
        self.r = r
        self.terminal = terminal
        self.use_td = use_td
        self.wrap = wrap
        self.wc_rad_s = math.nan
        self.z3 = math.nan
        self.td = TrackingDifferentiator(td_wn_rad_s, td_zeta, dt_s)
        self._td_pred = td_coefficients(td_wn_rad_s, td_zeta, h)  # the TD on the prediction grid
        self._eps = eps
        self.warm = warm_start
        self.build_count = 0
        self.b = math.nan
        self._solver: osqp.OSQP | None = None
        self.last_iterations = 0
        self.last_status = ""
        self.solve_count = 0
        self.set_gains(b, math.nan)
        self.reset(0.0)

    # -- construction -------------------------------------------------------------------

    def _build(self, b: float) -> None:
        """Condensed QP for gain b: H (upper triangle), maps to q; set up or update OSQP."""
        n, h = self.horizon, self.pred_dt_s
        a, bv = double_integrator(b, h)
        q_stage = np.diag([self.q_angle * h, self.q_rate * h])
        r_stage = self.r * h / (self.u_max * self.u_max)
        if self.terminal == "lqr":
            p_term = scipy.linalg.solve_discrete_are(a, bv.reshape(2, 1), q_stage, np.array([[r_stage]]))
        else:
            p_term = q_stage
        # x_k = A^k x0 + sum_j A^(k-1-j) B u_j, stacked for k = 1..N.
        powers = [np.eye(2)]
        for _ in range(n):
            powers.append(a @ powers[-1])
        sx = np.vstack(powers[1:])  # (2N, 2)
        su = np.zeros((2 * n, n))
        ab = [p @ bv for p in powers[:n]]  # A^i B
        for k in range(n):
            for j in range(k + 1):
                su[2 * k : 2 * k + 2, j] = ab[k - j]
        qbar = np.zeros((2 * n, 2 * n))
        for k in range(n - 1):
            qbar[2 * k : 2 * k + 2, 2 * k : 2 * k + 2] = q_stage
        qbar[2 * n - 2 :, 2 * n - 2 :] = p_term
        hess = su.T @ qbar @ su + r_stage * np.eye(n)
        scale = 1.0 / float(hess.diagonal().max())  # conditioning only: same minimiser
        hess *= scale
        g = scale * (su.T @ qbar)  # (N, 2N): q = g (Sx x0 - Xref)
        self._gx = g @ sx  # (N, 2)
        self._g = g
        # Reference preview: raw command held (x_ref,k = (v, 0)), or the TD driven by v.
        self._gv = g @ np.tile([1.0, 0.0], n)  # (N,)
        p11, p12, g1, p21, p22, g2 = self._td_pred
        phi = np.array([[p11, p12], [p21, p22]])
        gam = np.array([g1, g2])
        tx = np.zeros((2 * n, 2))
        tv = np.zeros(2 * n)
        m, c = np.eye(2), np.zeros(2)
        for k in range(n):
            m, c = phi @ m, phi @ c + gam
            tx[2 * k : 2 * k + 2] = m
            tv[2 * k : 2 * k + 2] = c
        self._g_tdx = g @ tx  # (N, 2)
        self._g_tdv = g @ tv  # (N,)
        # Dense upper triangle: keep every entry structurally even if it is 0 for this b.
        rows, cols = np.triu_indices(n)
        order = np.lexsort((rows, cols))  # CSC order: by column, then row
        rows, cols = rows[order], cols[order]
        px = hess[rows, cols]
        if self._solver is None:
            p_upper = sp.csc_matrix((px, (rows, cols)), shape=(n, n))
            self._solver = osqp.OSQP()
            bound = np.full(n, self.u_max)
            self._solver.setup(
                P=p_upper,
                q=np.zeros(n),
                A=sp.identity(n, format="csc"),
                l=-bound,
                u=bound,
                verbose=False,
                warm_starting=self.warm,
                polishing=False,
                eps_abs=self._eps,
                eps_rel=self._eps,
                max_iter=4000,
                check_termination=CHECK_EVERY,
            )
        else:
            self._solver.update(Px=px)
        self.p_terminal = p_term
        self.build_count += 1

    # -- the AdrcAxis-shaped interface ---------------------------------------------------

    def set_gains(self, b: float, wc_rad_s: float = math.nan) -> None:
        """Set the model gain b (rebuilds only if it changed); w_c is ignored."""
        if not (b > 0.0 and math.isfinite(b)):
            raise ValueError(f"MPC b must be finite and > 0, got {b}")
        if b != self.b:
            self._build(b)
            self.b = b

    def reset(self, y0: float) -> None:
        """Start at rest at angle y0 (rad): TD at y0, no warm-start data."""
        self._y_meas_prev = y0
        self._y_cont = y0
        self.td.reset(y0, 0.0)
        self.u = 0.0
        self._u_plan = np.zeros(self.horizon)
        self._y_dual = np.zeros(self.horizon)

    def linear_term(self, command: float, y: float, rate_rad_s: float) -> np.ndarray:
        """The QP's q for this step (advances the TD if used). Exposed for tests."""
        x0 = np.array([y, rate_rad_s])
        if self.use_td:
            r, rd = self.td.update(command)
            return self._gx @ x0 - self._g_tdx @ np.array([r, rd]) - self._g_tdv * command
        return self._gx @ x0 - self._gv * command

    def update(self, command: float, y: float, rate_rad_s: float) -> float:
        """One control step: command and angle (rad), body rate (rad/s) in; u out."""
        if self.wrap:
            y_cont = self._y_cont + wrap_pi(y - self._y_meas_prev)
            self._y_meas_prev = y
            self._y_cont = y_cont
            command = y_cont + wrap_pi(command - y)
            y = y_cont
        q = self.linear_term(command, y, rate_rad_s)
        solver = self._solver
        solver.update(q=q)
        # Warm start: previous plan shifted by one move (last move repeated).
        plan, dual = self._u_plan, self._y_dual
        if self.warm:
            solver.warm_start(x=np.append(plan[1:], plan[-1]), y=np.append(dual[1:], dual[-1]))
        res = solver.solve(raise_error=False)
        self.solve_count += 1
        self.last_iterations = int(res.info.iter)
        self.last_status = str(res.info.status)
        x = res.x
        if x is None or not np.all(np.isfinite(x)):
            # Not solved (should not happen: the box is always feasible): hold last plan.
            u = float(np.clip(plan[1] if self.horizon > 1 else plan[0], -self.u_max, self.u_max))
        else:
            self._u_plan = np.clip(x, -self.u_max, self.u_max)
            self._y_dual = res.y
            u = float(self._u_plan[0])
        self.u = u
        return u

    def set_applied(self, u_applied: float) -> float:
        """Record the u the mixer actually applied (the model has no memory of u); returns z3 (NaN: none)."""
        self.u = u_applied
        return self.z3
