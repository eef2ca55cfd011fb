"""Gymnasium environment: the ADRC gains (b, w_c) of one attitude axis chosen by an agent.

The environment flies the very loop of ``sitl-bridge run`` (:class:`sitl_bridge.loop.
ScenarioLoop`: JSBSim plant, MAVLink-codec quantisation, ADRC, mixer, 5 ms rotor lag); the
agent's action sets the trained axis's (b, w_c) before the held steps
(:meth:`~sitl_bridge.loop.ScenarioLoop.set_axis_gains`), exactly where a decision of the
deployed :class:`sitl_bridge.policy.PolicyScheduler` takes effect.

Default (the paper's configuration, Section 3.3)
------------------------------------------------
* Observation: (command, tracking error) of the trained axis (pitch), rad, as the controller
  sees them at control step k. ``observation="command_error_rate"`` adds the error rate
  (rad/s, finite difference over one control step).
* Action: two numbers in [-1, 1] rescaled linearly to b in ``b_bounds`` and w_c in
  ``wc_bounds_rad_s``, held for ``action_repeat`` control steps.
* Reward: eqs. 9-11 per control step on the true attitude after the step (R1 = -||e||
  in rad, +5 / +3 when every axis is within 0.5 / 1 deg), summed over the held steps and
  multiplied by ``reward_scale``; -1000 (times ``reward_scale``) and termination when an
  axis error exceeds ``termination_deg`` or the loop diverges. Truncation at the end of the
  episode (``episode_s``).
* Episodes: the command (steps or a sine sweep), the payload (k_m, k_J) and a pitch torque
  gust window are drawn from the environment's own seeded generator (``EnvConfig``). With
  ``randomize=False`` an episode is exactly the base scenario (evaluation).

Bounds: the discrete ESO is stable for every w_c > 0, but with the 5 ms rotor lag the loop
rings into rotor saturation (a limit cycle) once the effective gain w_c b_true / b is too
high: measured on paper-step, b = 12 rings at w_c >= 50 rad/s, b = 14 at 55, b = 16 not at
55. Below w_c = 20 rad/s the loop is slower than the tracking differentiator (w_n = 20) and
only adds lag (a first policy with w_c down to 10 parked there at small errors and lost
20-25 % IAE on paper-step). ``b in [12, 20]``, ``w_c in [20, 45]`` keeps every corner of the
box free of rotor saturation on the nominal plant and on heavier payloads (k_J >= 1 lowers
b_true), and contains the paper's fixed gains (b 12..15, w_c 22.2) and the true
b = l / Jyy = 13.92.

Reward weight: in eqs. 9-11 the +5/+3 bonuses dwarf R1 (a 0.01 rad error costs 0.01 per
step), so the paper reward hardly distinguishes gains once the error is inside 0.5 deg.
``r1_weight`` scales R1 (default 1 = the paper); training uses 50 (see train.py).

The realistic world (issue 18, every option below off by default)
------------------------------------------------------------------
* ``observation="autopilot"``: only what the autopilot has. Per axis: the command, the
  tracking error against the *measured* attitude (the estimator's when the scenario's realism
  turns it on: the very input of the controller's step), the ESO's z2 (its rate estimate,
  rad/s) and z3 (rad/s^2), the applied control u (N), the current gains (b, w_c) and, over
  the steps since the last decision, the share of saturated mixer steps and the RMS of
  du/dt (N/s). Nothing is read from the true state
  (:func:`sitl_bridge.policy.autopilot_observation` builds the vector for the environment
  and for :class:`~sitl_bridge.policy.PolicyScheduler` alike).
* ``effort_weight``: the reward loses ``effort_weight * |du/dt|`` (N/s, the driven axis's
  applied control) every control step: control effort and chattering cost, and a sustained
  oscillation costs through both the error and the effort. ``gain_change_weight``: each
  decision loses ``gain_change_weight`` times the mean absolute change of the two actions
  (units of the [-1, 1] action) from the previous decision.
* ``termination_cost="remaining"``: a terminated episode also pays for every step it did not
  fly, at the termination error (with the realistic world's large per-step errors the fixed
  penalty made crashing early cheaper than flying on).
* ``campaign_seed``: the campaign's draws with another seed (a training stream of the
  validation distribution that never meets the validation or test seeds); ``mix_campaign``
  with ``mix_probability``: that share of episodes is drawn from a second campaign (e.g. the
  ideal-world robustness distribution, where high bandwidth pays).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from sitl_bridge.builders import fdm_config, make_controller
from sitl_bridge.config import PayloadConfig, Scenario, load_scenario
from sitl_bridge.core.frames import wrap_pi
from sitl_bridge.core.metrics import BONUS_LOOSE, BONUS_LOOSE_RAD, BONUS_TIGHT, BONUS_TIGHT_RAD, TERMINATION_PENALTY, step_reward
from sitl_bridge.core.profiles import StepsCommand, SweepCommand, TorqueWindow
from sitl_bridge.loop import ScenarioLoop
from sitl_bridge.policy import autopilot_observation
from sitl_bridge.sim.fdm import QuadrotorFDM
from sitl_bridge.stages import ScenarioTables

OBSERVATIONS = ("command_error", "command_error_rate", "extended", "autopilot")
#: Size of each observation (see :mod:`sitl_bridge.policy`, which computes the same vectors).
OBSERVATION_SIZES = {"command_error": 2, "command_error_rate": 3, "extended": 7, "autopilot": 9}
#: Bounds of the raw observation components (NaN -> 0, then clipped to +-these).
_OBS_HIGH = (math.pi, math.pi, 1e3, 1e4, 1e3, 1e2, 1.0)
#: Bounds of the ``autopilot`` observation: command, error (rad), ESO z2 (rad/s), z3 (rad/s^2),
#: u (N), b ((rad/s^2)/N), w_c (rad/s), saturated share, RMS du/dt (N/s).
_OBS_HIGH_AUTOPILOT = (math.pi, math.pi, 1e3, 1e4, 1e2, 1e3, 1e3, 1.0, 1e5)
REWARDS = ("paper", "axis")
TERMINATION_COSTS = ("fixed", "remaining")


@dataclass(frozen=True)
class EnvConfig:
    """Configuration of :class:`QuadAttitudeEnv` (all angles in the unit of the name).

    Attributes
    ----------
    base_scenario : str
        Shipped scenario name or file giving rates, initial state and fixed gains.
    axis : int
        Trained axis (0 roll, 1 pitch; -1: roll or pitch at random per episode).
    episode_s : float
        Episode length, s (truncation); ignored with ``randomize=False`` (scenario length).
    action_repeat : int
        Control steps per agent step (the action is held).
    b_bounds : (float, float)
        Range of b, (rad/s^2)/N.
    wc_bounds_rad_s : (float, float)
        Range of w_c, rad/s.
    reward_scale : float
        Multiplies the summed per-step reward (1 = the paper's).
    r1_weight : float
        Weight of the error term R1 = -||e|| (rad) against the +5/+3 bonuses (1 = the
        paper's eqs. 9-11; larger values make the error, not only the bonus count, matter).
    termination_deg : float
        Attitude error that ends an episode with the penalty.
    observation : str
        ``"command_error"`` (paper), ``"command_error_rate"`` or ``"extended"`` (issue 11:
        command, error, error rate, the ESO's disturbance estimate z3 (rad/s^2), the
        compensation z3/b (N), the applied control u (N) and the share of the last held
        steps in which the mixer saturated).
    reward : str
        ``"paper"``: eqs. 9-11 on all three axes (R1 scaled by ``r1_weight``); ``"axis"``:
        ``-r1_weight * |e|`` of the trained axis only (a yaw gust the rotors cannot hold,
        or the other axis's error, does not reach the agent's reward).
    campaign : str
        A campaign file (see :mod:`sitl_bridge.evaluation.campaign`): when set, every
        episode is a run of that campaign's distribution (payload, gusts on all axes, wind,
        commands on roll or pitch), drawn by the environment's generator; the step/sweep/
        payload/gust fields below are then unused.
    twin : str
        A twin file (``identify``'s NAME.twin.json, :mod:`sitl_bridge.twin`): every episode
        flies that vehicle, its drawn payloads on top ("": the base scenario's airframe).
    other_gains : (float, float)
        (b, w_c) of the roll/pitch axis the agent does not drive in an episode (axis = -1);
        () keeps the scenario's gains.
    randomize : bool
        Draw command, payload and gust per episode; False flies the base scenario.
    sweep_probability : float
        Probability of a sine sweep instead of steps.
    step_deg : (float, float)
        Magnitude range of each step, deg (sign random).
    second_step_s : (float, float)
        Time range of the second step, s.
    sweep_amplitude_deg, sweep_f0_hz, sweep_f1_hz : (float, float)
        Ranges of the chirp.
    payloads : tuple of (k_m, k_J)
        Payloads drawn uniformly (each needs its own JSBSim model, cached).
    gust_probability : float
        Probability of a torque window on the trained axis.
    gust_torque_nm : (float, float)
        Magnitude range, N m (sign random).
    gust_duration_s : (float, float)
        Duration range, s.
    effort_weight : float
        Reward lost per control step per N/s of |du/dt| of the driven axis (0: off).
    gain_change_weight : float
        Reward lost per decision per unit of mean |change| of the [-1, 1] actions (0: off).
    campaign_seed : int
        Seed of the campaign's run draws (-1: the campaign file's own).
    mix_campaign : str
        A second campaign file; ``mix_probability`` of the episodes are its runs ("": none).
    mix_probability : float
        Share of episodes drawn from ``mix_campaign``.
    termination_cost : str
        ``"fixed"``: the termination penalty only (the paper's); ``"remaining"``: plus
        ``r1_weight * termination_deg`` (in rad) for every control step the episode does not fly.
    """

    base_scenario: str = "paper-step"
    axis: int = 1
    episode_s: float = 4.0
    action_repeat: int = 10
    b_bounds: tuple[float, float] = (12.0, 20.0)
    wc_bounds_rad_s: tuple[float, float] = (20.0, 45.0)
    reward_scale: float = 1.0
    r1_weight: float = 1.0
    termination_deg: float = 30.0
    observation: str = "command_error"
    reward: str = "paper"
    campaign: str = ""
    twin: str = ""
    other_gains: tuple[float, ...] = ()
    randomize: bool = True
    sweep_probability: float = 0.35
    step_deg: tuple[float, float] = (2.0, 15.0)
    second_step_s: tuple[float, float] = (1.0, 3.0)
    sweep_amplitude_deg: tuple[float, float] = (5.0, 15.0)
    sweep_f0_hz: tuple[float, float] = (0.05, 0.3)
    sweep_f1_hz: tuple[float, float] = (0.5, 1.5)
    payloads: tuple[tuple[float, float], ...] = field(default=((1.0, 1.0), (1.0, 1.0), (1.2, 1.2), (1.0, 1.3), (0.9, 0.95)))
    gust_probability: float = 0.5
    gust_torque_nm: tuple[float, float] = (0.02, 0.15)
    gust_duration_s: tuple[float, float] = (0.2, 0.8)
    effort_weight: float = 0.0
    gain_change_weight: float = 0.0
    campaign_seed: int = -1
    mix_campaign: str = ""
    mix_probability: float = 0.0
    termination_cost: str = "fixed"

    def __post_init__(self) -> None:
        if self.observation not in OBSERVATIONS:
            raise ValueError(f"observation must be one of {OBSERVATIONS}, got {self.observation!r}")
        if self.axis not in (-1, 0, 1):
            raise ValueError("axis must be 0 (roll), 1 (pitch) or -1 (either, per episode)")
        if self.reward not in REWARDS:
            raise ValueError(f"reward must be one of {REWARDS}, got {self.reward!r}")
        if len(self.other_gains) not in (0, 2) or any(not (g > 0) for g in self.other_gains):
            raise ValueError("other_gains must be () or (b, w_c) > 0")
        if self.action_repeat < 1:
            raise ValueError("action_repeat must be >= 1")
        for name in ("b_bounds", "wc_bounds_rad_s"):
            lo, hi = getattr(self, name)
            if not (0.0 < lo <= hi):
                raise ValueError(f"{name} must satisfy 0 < low <= high")
        if self.episode_s <= 0 or self.termination_deg <= 0 or self.reward_scale <= 0 or self.r1_weight < 0:
            raise ValueError("episode_s, termination_deg and reward_scale must be > 0, r1_weight >= 0")
        if not self.payloads:
            raise ValueError("payloads must not be empty")
        if not (self.effort_weight >= 0.0 and self.gain_change_weight >= 0.0):
            raise ValueError("effort_weight and gain_change_weight must be >= 0")
        if self.termination_cost not in TERMINATION_COSTS:
            raise ValueError(f"termination_cost must be one of {TERMINATION_COSTS}, got {self.termination_cost!r}")
        if not 0.0 <= self.mix_probability <= 1.0:
            raise ValueError("mix_probability must be in 0..1")
        if self.mix_probability > 0.0 and not (self.mix_campaign and self.campaign):
            raise ValueError("mix_probability > 0 needs campaign and mix_campaign")


class _BoundedBox(spaces.Box):
    """gymnasium's Box for a float box bounded on every side, with a lean :meth:`sample`.

    ``Box.sample`` sorts the coordinates into four interval kinds with boolean masks on every
    call (about 20 us, the size of a held step of the environment); for a box bounded on every
    side only its uniform branch draws, and this does that draw alone: the same generator call
    on the same bounds, so the same samples (tests/rl/test_env_fast_path.py checks it against
    ``Box.sample``).
    """

    def __init__(self, low, high, shape=None, dtype=np.float32, seed=None) -> None:  # noqa: ANN001 - Box's
        super().__init__(low, high, shape, dtype, seed)
        if self.dtype.kind != "f" or not self.is_bounded("both"):
            raise ValueError("_BoundedBox needs a float box bounded on every side")

    def sample(self, mask: None = None, probability: None = None) -> np.ndarray:
        """A uniform sample of the box (as ``Box.sample``)."""
        if mask is not None or probability is not None:
            return super().sample(mask, probability)  # Box's own error
        return self.np_random.uniform(low=self.low, high=self.high, size=self.shape).astype(self.dtype)


class QuadAttitudeEnv(gym.Env):
    """ADRC gain scheduling of one attitude axis on the JSBSim quadrotor.

    The controller's gains change through actions only (``loop.set_axis_gains``).

    Parameters
    ----------
    config : EnvConfig, optional
    scenario : Scenario, optional
        Overrides ``config.base_scenario`` (e.g. a shipped paper scenario for evaluation).
    render_mode : None
        No rendering.
    """

    metadata = {"render_modes": []}

    def __init__(self, config: EnvConfig | None = None, scenario: Scenario | None = None, render_mode: str | None = None) -> None:
        self.config = config or EnvConfig()
        self.base = scenario if scenario is not None else load_scenario(self.config.base_scenario)
        self.render_mode = render_mode
        c = self.config
        if c.twin:
            from sitl_bridge.twin import apply_twin, load_twin

            self.base = apply_twin(self.base, load_twin(c.twin))
        n_obs = OBSERVATION_SIZES[c.observation]
        high = np.array(_OBS_HIGH_AUTOPILOT if c.observation == "autopilot" else _OBS_HIGH[:n_obs], dtype=np.float32)
        self.observation_space = spaces.Box(-high, high, dtype=np.float32)
        self.action_space = _BoundedBox(-1.0, 1.0, shape=(2,), dtype=np.float32)
        self._low = np.array([c.b_bounds[0], c.wc_bounds_rad_s[0]])
        self._high = np.array([c.b_bounds[1], c.wc_bounds_rad_s[1]])
        self._low_f = (float(c.b_bounds[0]), float(c.wc_bounds_rad_s[0]))
        self._high_f = (float(c.b_bounds[1]), float(c.wc_bounds_rad_s[1]))
        self._obs_high = tuple(float(h) for h in self.observation_space.high)
        self._fdms: dict = {}
        self._axis = c.axis if c.axis >= 0 else 1
        self._other = tuple(c.other_gains) if c.other_gains else None
        self._gains = (self.base.controller.b, self.base.controller.wc)  # the trained axis's (b, w_c) now
        self._campaign = self._load_campaign(c.campaign, c.campaign_seed) if c.campaign else None
        self._mix = self._load_campaign(c.mix_campaign, c.campaign_seed) if c.mix_campaign and c.mix_probability > 0 else None
        self._sat0 = 0
        self._du2 = 0.0  # sum of (du/dt)^2 of the driven axis over the last held steps, (N/s)^2
        self._u_prev = 0.0  # the driven axis's applied control before the next step, N
        self._action_prev: tuple[float, float] | None = None
        self._held_steps = 0
        # The agent's gains go straight into the loop (ScenarioLoop.set_axis_gains) before the
        # held steps: where a gain scheduler's answer would take effect, without asking one
        # every control step.
        self.controller = make_controller(self.base, "adrc")
        self._term_rad = math.radians(c.termination_deg)
        self.loop: ScenarioLoop | None = None
        self.scenario = self.base
        self._prev_err = 0.0

    def _load_campaign(self, name: str, seed: int):  # noqa: ANN202 - (CampaignSpec, tables)
        """A campaign file (path, or relative to ``scenarios/``) and its base tables; ``seed`` >= 0 replaces its seed."""
        from pathlib import Path

        from sitl_bridge.evaluation.campaign import base_tables, load_campaign
        from sitl_bridge.paths import scenarios_dir

        path = Path(name)
        if not path.is_file() and (scenarios_dir() / path).is_file():  # "campaigns/training.toml"
            path = scenarios_dir() / path
        spec = load_campaign(path)
        if seed >= 0:
            spec = dataclasses.replace(spec, seed=int(seed))
        if self.config.twin:
            from sitl_bridge.evaluation.campaign_spec import with_twin

            spec = with_twin(spec, self.config.twin)
        return spec, base_tables(spec)

    # -- episode generation ------------------------------------------------------------------
    def _u(self, r: tuple[float, float]) -> float:
        return float(self.np_random.uniform(r[0], r[1]))

    def _sign(self) -> float:
        return 1.0 if self.np_random.random() < 0.5 else -1.0

    def sample_scenario(self) -> Scenario:
        """A randomised episode scenario drawn from the environment's generator."""
        c = self.config
        base = self.base
        ax = self._axis
        rng = self.np_random
        if self._campaign is not None:
            return self._campaign_scenario()
        if rng.random() < c.sweep_probability:
            cmd = SweepCommand(
                ax, 0.0, c.episode_s, self._u(c.sweep_f0_hz), self._u(c.sweep_f1_hz),
                self._sign() * math.radians(self._u(c.sweep_amplitude_deg)),
            )  # fmt: skip
        else:
            a1 = self._sign() * math.radians(self._u(c.step_deg))
            a2 = self._sign() * math.radians(self._u(c.step_deg)) if rng.random() < 0.5 else a1 * float(rng.uniform(0.5, 1.0))
            cmd = StepsCommand(ax, ((0.0, a1), (self._u(c.second_step_s), a2)))
        km, kj = c.payloads[int(rng.integers(len(c.payloads)))]
        dist: tuple[TorqueWindow, ...] = ()
        if rng.random() < c.gust_probability:
            dur = self._u(c.gust_duration_s)
            t0 = float(rng.uniform(0.3, max(0.31, c.episode_s - dur)))
            tq = [0.0, 0.0, 0.0]
            tq[ax] = self._sign() * self._u(c.gust_torque_nm)
            dist = (TorqueWindow(t0, t0 + dur, "step" if rng.random() < 0.5 else "one-minus-cosine", tuple(tq)),)
        payload = PayloadConfig(mass_scale=km, inertia_scale=kj, cg_offset_m=base.payload.cg_offset_m,
                                inertia_axis_scale=base.payload.inertia_axis_scale)
        return dataclasses.replace(
            base, name=f"{base.name}-random", duration_s=c.episode_s, commands=(cmd,), disturbances=dist, payload=payload
        )

    def _campaign_scenario(self) -> Scenario:
        """A run of the training campaign: run index drawn from the environment's generator."""
        from sitl_bridge.config import scenario_from_dict
        from sitl_bridge.evaluation.campaign import run_document, sample_run
        from sitl_bridge.evaluation.controllers import ControllerChoice

        spec, tables = self._campaign
        if self._mix is not None and self.np_random.random() < self.config.mix_probability:
            spec, tables = self._mix
        k = int(self.np_random.integers(0, 2**31 - 1))
        doc = run_document(spec, sample_run(spec, k), ControllerChoice("adrc", "adrc"), tables)
        return scenario_from_dict(doc, f"{spec.source}#run{k}")

    def _fdm(self, sc: Scenario) -> QuadrotorFDM:
        cfg = fdm_config(sc)
        if self._campaign is not None:  # continuous payloads and wind: one model per episode (14 ms)
            for f in self._fdms.values():
                f.close()
            self._fdms.clear()
        fdm = self._fdms.get(cfg)
        if fdm is None:
            fdm = QuadrotorFDM(cfg)
            self._fdms[cfg] = fdm
        return fdm

    # -- gymnasium API -----------------------------------------------------------------------
    def reset(self, *, seed: int | None = None, options: dict | None = None):
        """Start an episode (randomised unless ``config.randomize`` is False)."""
        super().reset(seed=seed)
        if self.config.axis < 0:
            self._axis = int(self.np_random.integers(2))
        sc = self.sample_scenario() if self.config.randomize else self.base
        self.scenario = sc
        self.loop = ScenarioLoop(sc, self.controller, tables=ScenarioTables.from_scenario(sc), fdm=self._fdm(sc))
        self.loop.reset()
        self._gains = (sc.controller.b, sc.controller.wc)
        self.loop.set_axis_gains(self._axis, *self._gains)
        if self._other is not None:
            self.loop.set_axis_gains(1 - self._axis, *self._other)
        self._prev_err = self._observed_error()
        self._sat0 = self.controller.saturation_count
        self._held_steps = 0
        self._du2 = 0.0
        self._u_prev = self.controller.axes[self._axis].u
        self._action_prev = None
        return self._obs(), {"scenario": sc.name, "payload": (sc.payload.mass_scale, sc.payload.inertia_scale)}

    def _observed_error(self) -> float:
        """Command minus attitude of the trained axis, as the controller sees the current state (rad)."""
        loop = self.loop
        ax = self._axis
        cmd = loop.tables.setpoints[min(loop.k, loop.n_steps - 1)][ax]
        return cmd - loop.observed_attitude()[ax]

    def _observed_error_of(self, state, k: int) -> float:
        """:meth:`_observed_error` of an earlier true state ``state`` of step ``k``."""
        loop = self.loop
        v = loop.view() if state is loop.state else loop.observe(state)
        ax = self._axis
        cmd = loop.tables.setpoints[min(k, loop.n_steps - 1)][ax]
        return cmd - v[ax]

    def _obs(self) -> np.ndarray:
        loop = self.loop
        ax = self._axis
        cmd = loop.tables.setpoints[min(loop.k, loop.n_steps - 1)][ax]
        err = self._observed_error()
        kind = self.config.observation
        if kind == "autopilot":
            held = self._held_steps
            sat = (self.controller.saturation_count - self._sat0) / held if held else 0.0
            du_rms = math.sqrt(self._du2 / held) / self.base.sim.control_dt_s if held else 0.0
            a = self.controller.axes[ax]
            o = autopilot_observation(cmd, err, a.observer, a.u, self._gains, sat, du_rms)
        elif kind == "command_error":
            o = (cmd, err)
        elif kind == "command_error_rate":
            o = (cmd, err, (err - self._prev_err) / self.base.sim.control_dt_s)
        else:
            a = self.controller.axes[ax]
            z3 = a.z3
            sat = (self.controller.saturation_count - self._sat0) / self._held_steps if self._held_steps else 0.0
            o = (cmd, err, (err - self._prev_err) / self.base.sim.control_dt_s, z3, z3 / a.b, a.u, sat)
        # np.clip(np.nan_to_num(o), -high, high) on plain floats, then float32
        clipped = [0.0 if v != v else (h if v > h else -h if v < -h else v) for v, h in zip(o, self._obs_high)]
        return np.array(clipped, dtype=np.float32)

    def gains_from_action(self, action: np.ndarray) -> tuple[float, float]:
        """(b, w_c) for an action in [-1, 1]^2 (clipped)."""
        a_b, a_wc = np.asarray(action, dtype=np.float64).reshape(2).tolist()
        a_b = -1.0 if a_b < -1.0 else 1.0 if a_b > 1.0 else a_b
        a_wc = -1.0 if a_wc < -1.0 else 1.0 if a_wc > 1.0 else a_wc
        (lo_b, lo_wc), (hi_b, hi_wc) = self._low_f, self._high_f
        return lo_b + 0.5 * (a_b + 1.0) * (hi_b - lo_b), lo_wc + 0.5 * (a_wc + 1.0) * (hi_wc - lo_wc)

    def step(self, action):
        """Hold the action for ``action_repeat`` control steps; reward eqs. 9-11."""
        loop = self.loop
        if loop is None:
            raise RuntimeError("call reset() before step()")
        c = self.config
        gain_cost = 0.0
        if c.gain_change_weight > 0.0:
            act = tuple(min(1.0, max(-1.0, v)) for v in np.asarray(action, dtype=np.float64).reshape(2).tolist())
            if self._action_prev is not None:
                gain_cost = c.gain_change_weight * 0.5 * (abs(act[0] - self._action_prev[0]) + abs(act[1] - self._action_prev[1]))
            self._action_prev = act  # type: ignore[assignment]
        self._gains = self.gains_from_action(action)
        loop.set_axis_gains(self._axis, *self._gains)
        sps = loop.tables.setpoints
        n_last = loop.n_steps - 1
        term_rad = self._term_rad
        extra_r1 = c.r1_weight - 1.0
        axis_reward = c.reward == "axis"
        r1w = c.r1_weight
        ax = self._axis
        total = -gain_cost
        terminated = False
        reason = ""
        self._sat0 = self.controller.saturation_count
        # the driven axis's applied control: its du/dt for the effort term and the autopilot
        # observation's RMS (read after each step, as the scheduler reads it before the next)
        watch_u = c.observation == "autopilot" or c.effort_weight > 0.0
        u_of = type(self.controller.axes[ax]).u.fget
        axis_obj = self.controller.axes[ax]
        effort_per_n = c.effort_weight / loop.scenario.sim.control_dt_s  # reward per N of |du| in one step
        u_prev = self._u_prev
        du2 = 0.0
        k0 = loop.k
        s0 = loop.state
        before = [s0, s0]  # the true state before the latest step, and after it

        track = c.observation in ("command_error_rate", "extended")  # the error rate needs the state before the last step
        sqrt, fmod, isfinite = math.sqrt, math.fmod, math.isfinite
        pi, two_pi = math.pi, 2.0 * math.pi
        tight, loose = BONUS_TIGHT_RAD, BONUS_LOOSE_RAD

        def on_step(s, k):
            # eqs. 9-11 on the true attitude after the step against the setpoint of step k
            # (core.frames.wrap_pi and core.metrics.step_reward written out: this runs every
            # control step of training; tests/rl/test_env_fast_path.py holds it to them)
            nonlocal total, terminated, reason, u_prev, du2
            if track:
                before[0] = before[1]
                before[1] = s
            if watch_u:
                u = u_of(axis_obj)
                d = u - u_prev
                u_prev = u
                du2 += d * d
                total -= effort_per_n * abs(d)
            e = sps[k if k < n_last else n_last]
            er, ep = e[0] - s[11], e[1] - s[12]
            a = fmod(e[2] - s[13] + pi, two_pi)
            if a <= 0.0:
                a += two_pi
            ey = a - pi
            # max() of the absolute errors, NaN handling included (a NaN first stays)
            worst = abs(er)
            m = abs(ep)
            if m > worst:
                worst = m
            if not axis_reward:
                m = abs(ey)
                if m > worst:
                    worst = m
            if not (worst <= term_rad):
                terminated = True
                reason = f"attitude error beyond {c.termination_deg:g} deg at t = {s.t_s:.3f} s"
                total += step_reward(er, ep, ey, True) if isfinite(worst) else TERMINATION_PENALTY - pi
                return reason
            if axis_reward:
                total -= r1w * abs(ep if ax == 1 else er)
                return ""
            n2 = sqrt(er * er + ep * ep + ey * ey)
            r = -n2
            if worst <= tight:
                r += BONUS_TIGHT
            elif worst <= loose:
                r += BONUS_LOOSE
            total += r
            if extra_r1 != 0.0:
                total -= extra_r1 * n2
            return ""

        try:
            stop = loop.fly(c.action_repeat, None, on_step)
        finally:
            self._u_prev, self._du2 = u_prev, du2
        diverged = bool(stop) and not terminated  # a step that did not advance
        if diverged:
            terminated = True
            reason = stop
            s = loop.state
            e = sps[loop.k if loop.k < n_last else n_last]
            er, ep, ey = e[0] - s.roll_rad, e[1] - s.pitch_rad, wrap_pi(e[2] - s.yaw_rad)
            worst = max(abs(er), abs(ep)) if axis_reward else max(abs(er), abs(ep), abs(ey))
            total += step_reward(er, ep, ey, True) if math.isfinite(worst) else TERMINATION_PENALTY - math.pi
        if track:
            # The error rate's previous error: what the controller saw before the last step
            # it took (the current state if that step diverged; unchanged if none was taken).
            if diverged:
                self._prev_err = self._observed_error_of(loop.state, loop.k)
            elif loop.k > k0:
                self._prev_err = self._observed_error_of(before[0], loop.k - 1)
        self._held_steps = loop.k - k0
        if terminated and c.termination_cost == "remaining":
            # every control step not flown costs as much as flying it at the termination error:
            # ending an episode early never pays (with large per-step errors the fixed -1000
            # would be cheaper than flying on)
            total -= c.r1_weight * self._term_rad * max(0, loop.n_steps - loop.k)
        truncated = (not terminated) and loop.done
        info = {"b": self._gains[0], "wc_rad_s": self._gains[1]}
        if reason:
            info["reason"] = reason
        return self._obs(), float(total * c.reward_scale), terminated, truncated, info

    def close(self) -> None:
        """Release the cached FDMs."""
        for fdm in self._fdms.values():
            fdm.close()
        self._fdms.clear()
        self.loop = None
