"""``QuadAttitudeEnv.step`` (one ``ScenarioLoop.fly`` with a per-step reward hook) equals the
step it replaced (a ``ScenarioLoop.step`` call per control step), bit for bit.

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

from sitl_bridge.core.frames import wrap_pi
from sitl_bridge.core.metrics import TERMINATION_PENALTY, step_reward
from sitl_bridge.rl.env import EnvConfig, QuadAttitudeEnv


def _reference_step(env: QuadAttitudeEnv, action):
    loop = env.loop
    env._sched.value = env.gains_from_action(action)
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
    info = {"b": env._sched.value[0], "wc_rad_s": env._sched.value[1]}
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
}


@pytest.mark.parametrize("name", list(CASES))
def test_step_equals_the_per_step_reference(name: str) -> None:
    cfg = CASES[name]
    fast, ref = QuadAttitudeEnv(cfg), QuadAttitudeEnv(cfg)
    rng = np.random.default_rng(7)
    reasons: list[str] = []
    for episode in range(4):
        o1, _ = fast.reset(seed=episode)
        o2, _ = ref.reset(seed=episode)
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
