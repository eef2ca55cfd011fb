"""Issue 18: the ``autopilot`` observation holds only what the autopilot has (the estimate, the
ESO, its own control and gains), is the same in training and at run time, and the realistic
reward terms (effort, gain changes) and campaign options do what they say."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from sitl_bridge.builders import make_controller
from sitl_bridge.config import load_scenario
from sitl_bridge.core.frames import euler_to_quat
from sitl_bridge.loop import run_inprocess
from sitl_bridge.policy import ActorNetwork, PolicyScheduler
from sitl_bridge.rl.env import EnvConfig, QuadAttitudeEnv
from sitl_bridge.rl.train_config import TrainConfigError, load_train_config

BOX = {"b_bounds": (10.0, 22.0), "wc_bounds_rad_s": (3.0, 30.0)}


def autopilot_actor(seed: int = 3, period_s: float = 0.02) -> ActorNetwork:
    rng = np.random.default_rng(seed)
    sizes = [9, 16, 16, 2]
    ws = tuple(rng.normal(0, 0.6, (a, b)) for a, b in zip(sizes[:-1], sizes[1:]))
    bs = tuple(rng.normal(0, 0.2, b) for b in sizes[1:])
    meta = {"observation": "autopilot", "action_period_s": period_s, "axes": {"roll": "fixed", "pitch": "policy", "yaw": "fixed"}}
    mean = np.array([0.0, 0.0, 0.0, 0.0, 0.0, 16.0, 15.0, 0.05, 50.0])
    var = np.array([0.01, 1e-4, 0.05, 4.0, 0.02, 16.0, 50.0, 0.01, 1e3])
    return ActorNetwork(ws, bs, mean, var, 10.0, 1e-8, np.array([10.0, 3.0]), np.array([22.0, 30.0]), meta)


def test_env_and_scheduler_give_the_same_gains_on_a_realistic_vehicle():
    """realistic-step: noisy IMU, PX4 estimator, delay, rotor lag; same gains in training and at run time."""
    actor = autopilot_actor()
    sc = load_scenario("realistic-step")
    assert sc.realism.estimator is not None and sc.realism.imu is not None
    env = QuadAttitudeEnv(EnvConfig(randomize=False, axis=1, observation="autopilot", action_repeat=20, **BOX), scenario=sc)
    obs, _ = env.reset(seed=0)
    assert obs.shape == (9,)
    env_gains, done = [], False
    while not done:
        obs, _r, term, trunc, info = env.step(actor.forward_normalised(actor.normalise(obs.astype(np.float64))))
        env_gains.append((info["b"], info["wc_rad_s"]))
        done = term or trunc
    c = sc.controller
    sched = PolicyScheduler(actor, ((c.b, c.wc), (c.b, c.wc), (c.b_yaw, c.wc_yaw)), sc.sim.control_dt_s)
    res = run_inprocess(sc, make_controller(sc, "ddpg-adrc", sched))
    got = np.array(env_gains)
    run = np.column_stack([np.asarray(res.trace["b_pitch"])[::20], np.asarray(res.trace["wc_pitch"])[::20]])[: len(got)]
    # float32 observations in the env, float64 at run time
    assert len(got) == 250 and np.allclose(got, run, atol=1e-3)
    assert np.ptp(got[:, 0]) > 1e-4 or np.ptp(got[:, 1]) > 1e-4  # the actor moves with the observation


def _moved(s, d_roll: float, d_pitch: float, d_q: float):
    """The true state with the attitude turned (Euler angles and quaternion alike) and the pitch rate changed."""
    roll, pitch = s.roll_rad + d_roll, s.pitch_rad + d_pitch
    qw, qx, qy, qz = euler_to_quat(roll, pitch, s.yaw_rad)
    return s._replace(roll_rad=roll, pitch_rad=pitch, qw=qw, qx=qx, qy=qy, qz=qz, q_rad_s=s.q_rad_s + d_q)


def _env_after(scenario: str, n: int) -> QuadAttitudeEnv:
    env = QuadAttitudeEnv(EnvConfig(randomize=False, axis=1, observation="autopilot", action_repeat=10, **BOX),
                          scenario=load_scenario(scenario))  # fmt: skip
    env.reset(seed=0)
    for _ in range(n):
        env.step(np.array([0.0, -0.5]))
    return env


def test_the_true_state_does_not_reach_the_observation():
    """Perturbing the true state while the autopilot's view (its estimate) stays leaves the
    observation unchanged; the error is the estimate's, not the truth's."""
    env = _env_after("realistic-step", 30)
    loop = env.loop
    obs = env._obs()
    s = loop.state
    cmd = loop.tables.setpoints[loop.k][1]
    view = loop.view()
    assert obs[1] == pytest.approx(cmd - view[1], abs=1e-6)  # the controller's own input
    assert abs((cmd - s.pitch_rad) - (cmd - view[1])) > 1e-5  # ... which is not the truth here
    # the vehicle moves, the autopilot has not seen it yet (its view stays the estimate)
    loop.state = _moved(s, -0.2, 0.3, 2.0)
    loop._view_of = loop.state
    assert np.array_equal(env._obs(), obs)
    env.close()


def test_the_same_perturbation_is_seen_once_the_autopilot_measures_it():
    """The check above can fail: in the ideal world (view = the state through the codec) the
    same perturbation, measured, changes the observation."""
    env = _env_after("paper-step", 30)
    loop = env.loop
    obs = env._obs()
    s = loop.state
    loop.state = _moved(s, 0.0, 0.3, 2.0)
    assert env._obs()[1] == pytest.approx(obs[1] - 0.3, abs=1e-5)
    env.close()


def _rewards(cfg: EnvConfig, actions) -> list[float]:
    env = QuadAttitudeEnv(cfg, scenario=load_scenario("realistic-step"))
    env.reset(seed=0)
    out = [env.step(np.asarray(a, dtype=np.float32))[1] for a in actions]
    env.close()
    return out


def test_effort_term_is_linear_in_its_weight_and_costs():
    base = EnvConfig(randomize=False, axis=1, observation="autopilot", action_repeat=10, reward="axis", **BOX)
    actions = [(0.0, 1.0)] * 20
    r0 = np.array(_rewards(base, actions))
    r1 = np.array(_rewards(EnvConfig(**{**base.__dict__, "effort_weight": 0.01}), actions))
    r2 = np.array(_rewards(EnvConfig(**{**base.__dict__, "effort_weight": 0.02}), actions))
    cost = r0 - r1
    assert (cost > 0).all()
    assert np.allclose(r0 - r2, 2 * cost, rtol=1e-9, atol=1e-12)


def test_gain_change_term_costs_the_mean_action_change():
    base = EnvConfig(randomize=False, axis=1, observation="autopilot", action_repeat=10, reward="axis", reward_scale=0.5, **BOX)
    w = EnvConfig(**{**base.__dict__, "gain_change_weight": 3.0})
    actions = [(1.0, 1.0), (-1.0, -1.0), (-1.0, -1.0), (1.0, 0.0)]
    diff = np.array(_rewards(base, actions)) - np.array(_rewards(w, actions))
    # first decision: no previous one; then |change| 2 and 2, 0 and 0, 2 and 1 (mean 2, 0, 1.5)
    assert diff == pytest.approx([0.0, 3.0 * 2.0 * 0.5, 0.0, 3.0 * 1.5 * 0.5], abs=1e-9)


def test_campaign_seed_draws_another_stream_and_mixing_draws_the_second_campaign():
    common = dict(campaign="campaigns/realistic-validation.toml", axis=1, observation="autopilot", episode_s=0.2, **BOX)
    own, other = QuadAttitudeEnv(EnvConfig(**common)), QuadAttitudeEnv(EnvConfig(**common, campaign_seed=18))
    p_own, p_other = [], []
    for ep in range(3):
        p_own.append(own.reset(seed=ep)[1]["payload"])
        p_other.append(other.reset(seed=ep)[1]["payload"])
    assert all(a != b for a, b in zip(p_own, p_other))
    mixed = QuadAttitudeEnv(EnvConfig(**common, mix_campaign="campaigns/training.toml", mix_probability=1.0))
    mixed.reset(seed=0)
    assert mixed.scenario.realism.imu is None and own.scenario.realism is not None
    assert math.isclose(mixed.scenario.duration_s, 4.0)
    for e in (own, other, mixed):
        e.close()
    with pytest.raises(ValueError, match="mix_probability"):
        EnvConfig(mix_probability=0.5)


def test_realistic_training_config_loads_with_its_own_seed_stream(tmp_path):
    cfg = load_train_config("scenarios/training/realistic.toml")
    e = cfg.env
    assert e.observation == "autopilot" and e.campaign_seed not in (2026, 2027)
    assert e.campaign.endswith("realistic-validation.toml")
    assert e.b_bounds[0] <= 16.0 <= e.b_bounds[1] and e.wc_bounds_rad_s[0] <= 6.0 <= e.wc_bounds_rad_s[1]
    p = tmp_path / "t.toml"
    p.write_text("[env]\neffort_weight = -1.0\n")
    with pytest.raises(TrainConfigError, match="effort_weight"):
        load_train_config(p)


def test_remaining_termination_cost_charges_the_steps_not_flown():
    base = EnvConfig(randomize=False, axis=1, observation="autopilot", action_repeat=10, reward="axis", termination_deg=1.0,
                     r1_weight=50.0, **BOX)  # fmt: skip
    out = {}
    for cost in ("fixed", "remaining"):
        env = QuadAttitudeEnv(dataclasses.replace(base, termination_cost=cost), scenario=load_scenario("paper-step"))
        env.reset(seed=0)
        _obs, r, term, _trunc, info = env.step(np.zeros(2))
        assert term and "beyond 1 deg" in info["reason"]
        out[cost] = (r, env.loop.k, env.loop.n_steps)
        env.close()
    (r_fixed, k, n), (r_rem, k2, _) = out["fixed"], out["remaining"]
    assert k == k2 == 1  # the 10 deg step is beyond 1 deg at once
    assert r_fixed - r_rem == pytest.approx(50.0 * math.radians(1.0) * (n - k), rel=1e-12)
    with pytest.raises(ValueError, match="termination_cost"):
        EnvConfig(termination_cost="never")
