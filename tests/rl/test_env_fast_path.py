"""``QuadAttitudeEnv.step`` (one ``ScenarioLoop.fly`` with a per-step reward hook, the agent's
gains set on the loop) equals the step it replaced (a gain scheduler answering every control
step, a ``ScenarioLoop.step`` call per control step), bit for bit.

The reference below is the environment's step before the speed work of issue 12, kept here
verbatim in substance: the observation, reward, flags, info and the controller's state after
every agent step must be the same, for every observation kind, both rewards, episodes ended by
the attitude-error termination and episodes ended by a divergence (a step that does not
advance).
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from sitl_bridge.builders import make_controller
from sitl_bridge.core.frames import wrap_pi
from sitl_bridge.core.metrics import TERMINATION_PENALTY, step_reward
from sitl_bridge.rl.env import EnvConfig, QuadAttitudeEnv


class _HeldGains:
    """The environment's gain scheduler before issue 12: the agent's (b, w_c) every step."""

    def __init__(self, axis: int, gains: tuple[float, float], other: tuple[float, float] | None = None) -> None:
        self.axis = axis
        self.value = gains
        self.other = other

    def gains(self, commands_rad, errors_rad):
        out = [None, None, None]
        if self.other is not None:
            out[1 - self.axis] = self.other
        out[self.axis] = self.value
        return tuple(out)


def _reference_env(cfg: EnvConfig) -> QuadAttitudeEnv:
    env = QuadAttitudeEnv(cfg)
    sched = _HeldGains(env._axis, env._gains, tuple(cfg.other_gains) or None)
    env.controller = make_controller(env.base, "ddpg-adrc", sched)
    env._ref_sched = sched
    return env


def _reference_reset(env: QuadAttitudeEnv, seed: int):
    out = env.reset(seed=seed)
    env._ref_sched.axis = env._axis
    env._ref_sched.value = (env.scenario.controller.b, env.scenario.controller.wc)
    return out


def _reference_step(env: QuadAttitudeEnv, action):
    loop = env.loop
    env._ref_sched.value = env.gains_from_action(action)
    c = env.config
    sps = loop.tables.setpoints
    n_last = loop.n_steps - 1
    term_rad = env._term_rad
    extra_r1 = c.r1_weight - 1.0
    axis_reward = c.reward == "axis"
    total, terminated, reason = 0.0, False, ""
    rate = c.observation != "command_error"
    env._sat0 = env.controller.saturation_count
    k0 = loop.k
    for _ in range(c.action_repeat):
        if loop.done:
            break
        if rate:
            env._prev_err = env._observed_error()
        reason = loop.step()
        s = loop.state
        e = sps[loop.k if loop.k < n_last else n_last]
        er, ep, ey = e[0] - s.roll_rad, e[1] - s.pitch_rad, wrap_pi(e[2] - s.yaw_rad)
        worst = max(abs(er), abs(ep)) if axis_reward else max(abs(er), abs(ep), abs(ey))
        if reason or not (worst <= term_rad):
            terminated = True
            reason = reason or f"attitude error beyond {c.termination_deg:g} deg at t = {s.t_s:.3f} s"
            total += step_reward(er, ep, ey, True) if math.isfinite(worst) else TERMINATION_PENALTY - math.pi
            break
        if axis_reward:
            total -= c.r1_weight * abs(ep if env._axis == 1 else er)
            continue
        total += step_reward(er, ep, ey)
        if extra_r1 != 0.0:
            total -= extra_r1 * math.sqrt(er * er + ep * ep + ey * ey)
    env._held_steps = loop.k - k0
    truncated = (not terminated) and loop.done
    info = {"b": env._ref_sched.value[0], "wc_rad_s": env._ref_sched.value[1]}
    if reason:
        info["reason"] = reason
    return env._obs(), float(total * c.reward_scale), terminated, truncated, info


def _controller_state(env: QuadAttitudeEnv) -> tuple:
    c = env.controller
    out = [c.saturation_count, c.altitude.integral_m_s2, env._prev_err, env.loop.k, *env.loop.state]
    for a in c.axes:
        out += [a.b, a.wc_rad_s, a.u, a._bu_prev, a.eso.z1, a.eso.z2, a.eso.z3, a.td.r, a.td.rdot, a._y_cont]
    return tuple(out)


CASES = {
    "paper": EnvConfig(episode_s=1.5, action_repeat=10, r1_weight=50.0),
    "rate, axis reward": EnvConfig(episode_s=1.5, action_repeat=7, observation="command_error_rate", reward="axis"),
    "extended, terminations": EnvConfig(episode_s=1.5, action_repeat=10, observation="extended", termination_deg=4.0,
                                        step_deg=(8.0, 15.0)),  # fmt: skip
    "extended, divergence": EnvConfig(episode_s=1.5, action_repeat=10, observation="extended", termination_deg=179.0,
                                      gust_probability=1.0, gust_torque_nm=(3.0, 4.0), gust_duration_s=(0.6, 0.8)),  # fmt: skip
    "repeat 1": EnvConfig(episode_s=0.3, action_repeat=1, observation="command_error_rate"),
    "either axis, other gains": EnvConfig(episode_s=1.0, action_repeat=10, axis=-1, other_gains=(14.0, 30.0),
                                          observation="extended"),  # fmt: skip
}


@pytest.mark.parametrize("name", list(CASES))
def test_step_equals_the_per_step_reference(name: str) -> None:
    cfg = CASES[name]
    fast, ref = QuadAttitudeEnv(cfg), _reference_env(cfg)
    rng = np.random.default_rng(7)
    reasons: list[str] = []
    for episode in range(4):
        o1, _ = fast.reset(seed=episode)
        o2, _ = _reference_reset(ref, episode)
        assert np.array_equal(o1, o2)
        for _ in range(400):
            a = rng.uniform(-1.0, 1.0, size=2).astype(np.float32)
            got, want = fast.step(a), _reference_step(ref, a)
            assert np.array_equal(got[0], want[0]) and got[1:] == want[1:], (episode, got, want)
            assert _controller_state(fast) == _controller_state(ref)
            if got[2] or got[3]:
                reasons.append(got[4].get("reason", "truncated"))
                break
    fast.close()
    ref.close()
    if name == "extended, terminations":
        assert any(r.startswith("attitude error beyond") for r in reasons), reasons
    if name == "extended, divergence":
        assert any(r.startswith("attitude beyond") for r in reasons), reasons  # the loop's own divergence


def test_action_space_samples_as_gymnasium_box() -> None:
    """The environment's action space draws exactly what gymnasium's Box.sample draws."""
    from gymnasium import spaces

    env = QuadAttitudeEnv(CASES["paper"])
    ours = env.action_space
    theirs = spaces.Box(-1.0, 1.0, shape=(2,), dtype=np.float32)
    assert isinstance(ours, spaces.Box) and ours == theirs
    ours.seed(11)
    theirs.seed(11)
    a = np.array([ours.sample() for _ in range(500)])
    b = np.array([theirs.sample() for _ in range(500)])
    assert a.dtype == b.dtype == np.float32 and np.array_equal(a, b)
    assert a.min() >= -1.0 and a.max() <= 1.0 and a.std() > 0.4
    env.close()
