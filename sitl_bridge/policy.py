"""Trained gain policies: loading a policy folder and compiled inference (no torch).

A policy folder (``policies/NAME/``) holds

* ``actor.npz`` -- the exported actor: ``w0, b0, w1, b1, ...`` (layer ``i`` maps
  ``x -> act(x @ w_i + b_i)``, ReLU between layers, tanh on the output), the observation
  normalisation ``obs_mean``, ``obs_var``, ``obs_clip``, ``obs_epsilon`` (VecNormalize's
  ``clip((obs - mean) / sqrt(var + eps), -clip, clip)``), the action bounds ``action_low``
  and ``action_high`` (b, w_c in rad/s) and a JSON string ``meta``;
* ``card.json`` / ``card.md`` -- the policy card (training configuration, evaluation table);
* ``model.zip`` -- the stable-baselines3 model (only needed to continue training).

The ``meta`` document says which observation the actor expects (``"command_error"``: the
paper's (command, tracking error) in rad of one axis, or ``"command_error_rate"`` with the
error rate in rad/s added, or ``"extended"``: command, error, error rate, the ESO's z3
(rad/s^2), z3/b (N), the applied control u (N) and the share of saturated mixer steps since
the last decision, read from the controller the scheduler is bound to with
:meth:`PolicyScheduler.bind`; or ``"autopilot"``, issue 18: only what the autopilot holds,
:func:`autopilot_observation`: command, error against the measured (estimated) attitude, the
ESO's z2 and z3, the applied u, the current b and w_c, the saturated share and the RMS du/dt
since the last decision), for how long an action is held (``action_period_s``) and which
axes it drives (``axes``: ``{"roll": "policy", "pitch": "policy", "yaw": "fixed"}`` for the
shipped policy: trained on pitch, shared by roll because Jxx = Jyy and the mixer is
symmetric; yaw keeps the scenario's fixed gains).

:class:`PolicyScheduler` implements :class:`sitl_bridge.core.controller.GainScheduler`. Its
forward pass is compiled (:class:`sitl_bridge.core._kernels.PolicyCore`: the observation
normalisation and every bias folded into the layer matrices, each output unit summed in a
fixed order, no BLAS), so its gains are the same bits on any CPU (for a given libm's tanh); :meth:`ActorNetwork.gains`
is the readable numpy statement of the same function (equal to about 1e-15,
``tests/rl/test_policy.py``). A non-finite output (for example from a corrupted state) falls
back to the axis's fixed gains for that step and is counted in
:attr:`PolicyScheduler.fallback_count`.
"""

from __future__ import annotations

import json
import logging
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from sitl_bridge.core.compiled import load_kernels
from sitl_bridge.paths import policies_dir

_k = load_kernels("sitl_bridge.core._kernels")

log = logging.getLogger(__name__)

DEFAULT_POLICY_NAME = "ddpg-adrc"
ACTOR_FILE = "actor.npz"
CARD_JSON = "card.json"
CARD_MD = "card.md"
OBSERVATIONS = {"command_error": 2, "command_error_rate": 3, "extended": 7, "autopilot": 9}
AXIS_NAMES = ("roll", "pitch", "yaw")


def autopilot_observation(
    command_rad: float,
    error_rad: float,
    observer: tuple[float, float, float],
    u_n: float,
    gains: tuple[float, float],
    saturated_share: float,
    du_dt_rms_n_s: float,
) -> tuple[float, ...]:
    """The ``autopilot`` observation of one ADRC axis: only what the autopilot itself holds.

    Parameters
    ----------
    command_rad : float
        The axis's attitude command, rad.
    error_rad : float
        Command minus the *measured* attitude (the controller's own input: the attitude
        estimator's output when the scenario's realism has one), rad.
    observer : (float, float, float)
        The axis's ESO estimates (z1 rad, z2 rad/s, z3 rad/s^2), ``AdrcAxis.observer``.
    u_n : float
        The control the axis last applied, N (``AdrcAxis.u``).
    gains : (float, float)
        The axis's current (b, w_c): the gains the scheduler (or the environment) last gave it.
    saturated_share : float
        Share of the control steps since the last decision in which the mixer saturated.
    du_dt_rms_n_s : float
        RMS of the applied control's rate over those steps, N/s.

    Returns
    -------
    tuple of float
        (command rad, error rad, ESO z2 rad/s, ESO z3 rad/s^2, applied u N, b (rad/s^2)/N,
        w_c rad/s, saturated share, RMS du/dt N/s). No component depends on the true state.
    """
    return (command_rad, error_rad, observer[1], observer[2], u_n, gains[0], gains[1], saturated_share, du_dt_rms_n_s)


class PolicyError(Exception):
    """A policy folder is missing, incomplete or corrupt (one-line message)."""


def default_policy_dir() -> Path:
    """The shipped policy folder, ``policies/ddpg-adrc`` (it may not exist)."""
    return policies_dir() / DEFAULT_POLICY_NAME


def resolve_policy_dir(policy: str | Path | None) -> Path:
    """A policy folder from a path or a name under ``policies/`` (None: the shipped one)."""
    if policy is None:
        return default_policy_dir()
    p = Path(policy)
    if p.is_dir() or p.is_absolute() or len(p.parts) > 1:
        return p
    return policies_dir() / p


@dataclass(frozen=True)
class ActorNetwork:
    """An exported actor: MLP weights, observation normalisation and action bounds.

    Attributes
    ----------
    weights : tuple of ndarray
        Layer matrices, shape (n_in, n_out) each.
    biases : tuple of ndarray
        Layer biases, shape (n_out,) each.
    obs_mean, obs_var : ndarray, shape (n_obs,)
        Observation normalisation statistics.
    obs_clip : float
        Clip of the normalised observation.
    obs_epsilon : float
        Added to the variance before the square root.
    action_low, action_high : ndarray, shape (2,)
        Bounds of (b, w_c in rad/s) that tanh's [-1, 1] maps onto.
    meta : dict
        ``observation``, ``action_period_s``, ``axes``, ``trained_axis`` ...
    """

    weights: tuple[np.ndarray, ...]
    biases: tuple[np.ndarray, ...]
    obs_mean: np.ndarray
    obs_var: np.ndarray
    obs_clip: float
    obs_epsilon: float
    action_low: np.ndarray
    action_high: np.ndarray
    meta: dict

    @property
    def n_obs(self) -> int:
        """Observation size."""
        return int(self.weights[0].shape[0])

    def normalise(self, obs: np.ndarray) -> np.ndarray:
        """VecNormalize's observation transform, obs shape (..., n_obs)."""
        z = (obs - self.obs_mean) / np.sqrt(self.obs_var + self.obs_epsilon)
        return np.clip(z, -self.obs_clip, self.obs_clip)

    def forward_normalised(self, z: np.ndarray) -> np.ndarray:
        """Actor output in [-1, 1] for normalised observations, shape (..., 2)."""
        x = z
        last = len(self.weights) - 1
        for i, (w, b) in enumerate(zip(self.weights, self.biases)):
            x = x @ w + b
            if i < last:
                np.maximum(x, 0.0, out=x)
        return np.tanh(x)

    def scale_action(self, a: np.ndarray) -> np.ndarray:
        """Map [-1, 1] actions to (b, w_c)."""
        return self.action_low + 0.5 * (a + 1.0) * (self.action_high - self.action_low)

    def gains(self, obs: np.ndarray) -> np.ndarray:
        """(b, w_c) for raw observations of shape (..., n_obs)."""
        return self.scale_action(self.forward_normalised(self.normalise(obs)))

    def save(self, path: Path) -> None:
        """Write ``actor.npz``."""
        arrays = {f"w{i}": w for i, w in enumerate(self.weights)}
        arrays.update({f"b{i}": b for i, b in enumerate(self.biases)})
        np.savez(
            path,
            obs_mean=self.obs_mean,
            obs_var=self.obs_var,
            obs_clip=np.float64(self.obs_clip),
            obs_epsilon=np.float64(self.obs_epsilon),
            action_low=self.action_low,
            action_high=self.action_high,
            meta=np.array(json.dumps(self.meta)),
            **arrays,
        )


def load_actor(path: str | Path) -> ActorNetwork:
    """Read an ``actor.npz`` (or the one in a policy folder) and check its consistency.

    Raises
    ------
    PolicyError
        Missing file, unreadable archive, missing arrays or inconsistent shapes.
    """
    p = Path(path)
    if p.is_dir():
        p = p / ACTOR_FILE
    if not p.is_file():
        raise PolicyError(f"policy actor {p} not found")
    try:
        with np.load(p, allow_pickle=False) as z:
            data = {k: z[k] for k in z.files}
    except Exception as exc:  # noqa: BLE001 - any unreadable archive is a corrupt policy
        raise PolicyError(f"policy actor {p} is unreadable: {type(exc).__name__}: {exc}") from None
    try:
        n_layers = sum(1 for k in data if k.startswith("w") and k[1:].isdigit())
        if n_layers < 1:
            raise KeyError("w0")
        weights = tuple(np.asarray(data[f"w{i}"], dtype=np.float64) for i in range(n_layers))
        biases = tuple(np.asarray(data[f"b{i}"], dtype=np.float64) for i in range(n_layers))
        meta = json.loads(str(data["meta"]))
        actor = ActorNetwork(
            weights,
            biases,
            np.asarray(data["obs_mean"], dtype=np.float64),
            np.asarray(data["obs_var"], dtype=np.float64),
            float(data["obs_clip"]),
            float(data["obs_epsilon"]),
            np.asarray(data["action_low"], dtype=np.float64),
            np.asarray(data["action_high"], dtype=np.float64),
            meta,
        )
    except KeyError as exc:
        raise PolicyError(f"policy actor {p} lacks {exc.args[0]!r}") from None
    except (ValueError, TypeError) as exc:
        raise PolicyError(f"policy actor {p} is corrupt: {exc}") from None
    _check_actor(actor, p)
    return actor


def _check_actor(a: ActorNetwork, p: Path) -> None:
    n = a.n_obs
    for i, (w, b) in enumerate(zip(a.weights, a.biases)):
        if w.ndim != 2 or b.shape != (w.shape[1],):
            raise PolicyError(f"policy actor {p}: layer {i} has shapes {w.shape} and {b.shape}")
        if i > 0 and w.shape[0] != a.weights[i - 1].shape[1]:
            raise PolicyError(f"policy actor {p}: layer {i} does not follow layer {i - 1}")
        if not (np.isfinite(w).all() and np.isfinite(b).all()):
            raise PolicyError(f"policy actor {p}: layer {i} has non-finite weights")
    if a.weights[-1].shape[1] != 2:
        raise PolicyError(f"policy actor {p}: output size {a.weights[-1].shape[1]}, expected 2 (b, w_c)")
    if a.obs_mean.shape != (n,) or a.obs_var.shape != (n,):
        raise PolicyError(f"policy actor {p}: normalisation shapes do not match {n} observations")
    lo, hi = a.action_low, a.action_high
    if lo.shape != (2,) or hi.shape != (2,) or not (lo > 0).all() or not (hi >= lo).all():
        raise PolicyError(f"policy actor {p}: action bounds must be 0 < low <= high for (b, w_c)")
    obs_kind = a.meta.get("observation", "command_error")
    if OBSERVATIONS.get(obs_kind) != n:
        raise PolicyError(f"policy actor {p}: observation {obs_kind!r} does not fit {n} inputs")


def load_card(policy_dir: str | Path) -> dict:
    """The policy card (``card.json``) of a folder; PolicyError when missing or corrupt."""
    p = Path(policy_dir) / CARD_JSON
    if not p.is_file():
        raise PolicyError(f"policy card {p} not found")
    try:
        return json.loads(p.read_text(encoding="utf-8"))
    except (OSError, ValueError) as exc:
        raise PolicyError(f"policy card {p} is corrupt: {exc}") from None


class PolicyScheduler:
    """GainScheduler running an exported actor, one compiled pass per driven axis and decision.

    Parameters
    ----------
    actor : ActorNetwork
    fixed_gains : sequence of (b, w_c) per axis
        Fallback gains (and the gains of axes the policy does not drive).
    dt_s : float
        Control sample time, s (the action is held for ``action_period_s`` of the actor,
        rounded to whole control steps, as in training; the error rate is a finite
        difference over dt_s).
    axes : sequence of int, optional
        Axes the policy drives (default from the actor's ``meta["axes"]``, else roll and
        pitch).

    Attributes
    ----------
    fallback_count : int
        Axis decisions replaced by the fixed gains because the output was not finite.
    decisions : int
        Number of forward passes.
    """

    def __init__(
        self,
        actor: ActorNetwork,
        fixed_gains: tuple[tuple[float, float], ...],
        dt_s: float,
        axes: tuple[int, ...] | None = None,
    ) -> None:
        self.actor = actor
        self.fixed_gains = tuple((float(b), float(wc)) for b, wc in fixed_gains)
        self.dt_s = float(dt_s)
        if axes is None:
            spec = actor.meta.get("axes", {"roll": "policy", "pitch": "policy", "yaw": "fixed"})
            axes = tuple(i for i, n in enumerate(AXIS_NAMES) if spec.get(n) == "policy")
        self.axes = tuple(axes)
        self.observation = actor.meta.get("observation", "command_error")
        period_s = float(actor.meta.get("action_period_s", self.dt_s))
        self.repeat = max(1, int(round(period_s / self.dt_s)))
        self._autopilot = self.observation == "autopilot"
        self._rate = self.observation in ("command_error_rate", "extended")
        self._extended = self.observation == "extended"
        self._controller = None
        self._u_of = None
        self.fallback_count = 0
        self.decisions = 0
        # Normalisation folded into layer 0: clip(z) with z = (obs - mean) / std equals
        # z of the raw obs clipped to mean +- clip * std; the bias rides on a constant 1 input.
        # Every bias folded into its matrix: each hidden layer gets one more unit that is the
        # constant 1 (weights 0, bias 1; ReLU(1) = 1), so a layer is one product and one ReLU.
        # Elementwise numpy only (no BLAS product): the folded weights are the same bits on any CPU.
        std = np.sqrt(actor.obs_var + actor.obs_epsilon)
        self._obs_lo = tuple(float(v) for v in actor.obs_mean - actor.obs_clip * std)
        self._obs_hi = tuple(float(v) for v in actor.obs_mean + actor.obs_clip * std)
        b0 = actor.biases[0].copy()
        for i, row in enumerate(actor.weights[0]):
            b0 -= (actor.obs_mean[i] / std[i]) * row
        n_layers = len(actor.weights)
        folded = []
        for i in range(n_layers):
            if i == 0:
                m = np.vstack([actor.weights[0] / std[:, None], b0])
            else:
                m = np.vstack([actor.weights[i], actor.biases[i]])
            if i < n_layers - 1:
                one = np.zeros((m.shape[0], 1))
                one[-1, 0] = 1.0
                m = np.hstack([m, one])
            folded.append(np.ascontiguousarray(m, dtype=np.float64))
        self._folded = tuple(folded)
        span = 0.5 * (actor.action_high - actor.action_low)
        mid = (float(actor.action_low[0] + span[0]), float(actor.action_low[1] + span[1]))
        self._core = _k.PolicyCore(self._folded, self._obs_lo, self._obs_hi, (float(span[0]), float(span[1])), mid)
        self.reset()

    def reset(self) -> None:
        """Forget the held action and the previous error (start of a run)."""
        self._k = 0
        self._held: tuple[tuple[float, float] | None, ...] = (None, None, None)
        self._prev_err = [0.0, 0.0, 0.0]
        self._sat0 = None
        self._u_prev = [0.0, 0.0, 0.0]  # autopilot: each axis's applied control at the last step, N
        self._du2 = [0.0, 0.0, 0.0]  # and the sum of its squared changes since the last decision, N^2

    def bind(self, controller) -> None:
        """Read the ESO state, applied control and saturation count of ``controller`` (an
        :class:`~sitl_bridge.core.controller.AttitudeController`) for the extended and the
        autopilot observations."""
        self._controller = controller
        self._u_of = type(controller.axes[0]).u.fget  # the applied-control property's getter, once

    def infer(self, obs: np.ndarray) -> np.ndarray:
        """(b, w_c) for raw observations of shape (n, n_obs): shape (n, 2) (NaN kept)."""
        forward = self._core.forward
        return np.array([forward(tuple(row)) for row in np.asarray(obs, dtype=np.float64).tolist()]).reshape(-1, 2)

    def gains(
        self, commands_rad: tuple[float, float, float], errors_rad: tuple[float, float, float]
    ) -> tuple[tuple[float, float] | None, ...]:
        """Per axis (b, w_c) or None (axes the policy does not drive keep their gains).

        Between decisions this only counts the step and hands back the held tuple.
        """
        k = self._k
        self._k = k + 1
        if self._autopilot:
            self._track_u(k)
        if k % self.repeat == 0:
            self._decide(k, commands_rad, errors_rad)
        if self._rate:
            self._prev_err = errors_rad if type(errors_rad) is tuple else [float(e) for e in errors_rad]
        return self._held

    def _track_u(self, k: int) -> None:
        """Autopilot observation: add the change of each driven axis's applied control over the
        last step (the control of step k - 1 against k - 2; nothing at k = 0)."""
        c = self._controller
        if c is None:
            raise RuntimeError("an 'autopilot' policy needs bind(controller) before use")
        if k == 0:
            for ax in self.axes:
                self._u_prev[ax] = c.axes[ax].u
            return
        caxes, prev, acc, u_of = c.axes, self._u_prev, self._du2, self._u_of
        for ax in self.axes:
            u = u_of(caxes[ax])
            d = u - prev[ax]
            prev[ax] = u
            acc[ax] += d * d

    def _decide(self, k: int, commands_rad: tuple[float, ...], errors_rad: tuple[float, ...]) -> None:
        """One forward pass for every driven axis; sets the held gains.

        Extended observation: (command, error, error rate, z3, z3/b, u, saturated share of the
        steps since the last decision) of each axis, read from the bound controller exactly
        where :class:`sitl_bridge.rl.env.QuadAttitudeEnv` reads them in training.
        """
        ext, rate = self._extended, self._rate
        if ext or self._autopilot:
            c = self._controller
            if c is None:
                raise RuntimeError(f"an {self.observation!r} policy needs bind(controller) before use")
            sat = (c.saturation_count - self._sat0) / self.repeat if k > 0 and self._sat0 is not None else 0.0
            self._sat0 = c.saturation_count
            caxes = c.axes
        dt, prev = self.dt_s, self._prev_err
        rows = []
        for ax in self.axes:
            e = errors_rad[ax]
            if self._autopilot:
                du_rms = math.sqrt(self._du2[ax] / self.repeat) / dt if k > 0 else 0.0
                self._du2[ax] = 0.0
                g = self._held[ax]
                g = g if g is not None else self.fixed_gains[ax]
                # the applied control as _track_u read it this very step
                rows.append(autopilot_observation(commands_rad[ax], e, caxes[ax].observer, self._u_prev[ax], g, sat, du_rms))
            elif ext:
                a = caxes[ax]
                z3 = a.z3
                rows.append((commands_rad[ax], e, (e - prev[ax]) / dt if k > 0 else 0.0, z3, z3 / a.b, a.u, sat))
            elif rate:
                rows.append((commands_rad[ax], e, (e - prev[ax]) / dt if k > 0 else 0.0))
            else:
                rows.append((commands_rad[ax], e))
        # clip, forward pass, tanh and scaling compiled; None where the output is not finite and positive
        out = self._core.decide(rows)
        self.decisions += 1
        held: list[tuple[float, float] | None] = [None, None, None]
        for ax, g in zip(self.axes, out):
            if g is None:
                self.fallback_count += 1
                g = self.fixed_gains[ax]
            held[ax] = g
        self._held = (held[0], held[1], held[2])


def load_policy(policy: str | Path | None) -> tuple[Path, ActorNetwork, dict]:
    """Folder, actor and card of a policy (None: the shipped one); PolicyError if unusable."""
    d = resolve_policy_dir(policy)
    if not d.is_dir():
        raise PolicyError(f"policy folder {d} not found")
    actor = load_actor(d)
    card = load_card(d)
    return d, actor, card


def load_scheduler(policy: str | Path | None, scenario) -> PolicyScheduler:
    """A :class:`PolicyScheduler` for ``scenario`` from a policy folder or name.

    Parameters
    ----------
    policy : str or Path or None
        Folder, or a name under ``policies/``; None means ``policies/ddpg-adrc``.
    scenario : sitl_bridge.config.Scenario
        Supplies the control sample time and the fixed (fallback) gains.

    Raises
    ------
    PolicyError
        The folder, its actor or its card is missing or corrupt.
    """
    d, actor, _card = load_policy(policy)
    c = scenario.controller
    fixed = ((c.b, c.wc), (c.b, c.wc), (c.b_yaw, c.wc_yaw))
    sched = PolicyScheduler(actor, fixed, scenario.sim.control_dt_s)
    log.debug("policy %s: axes %s, held %d steps", d, sched.axes, sched.repeat)
    return sched
