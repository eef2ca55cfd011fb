"""Issue 11: the extended observation (error rate, z3, z3/b, u, saturation) is the same in
training (QuadAttitudeEnv) and at run time (PolicyScheduler bound to the controller), and
the campaign-distribution environment runs."""

from __future__ import annotations

import numpy as np

from sitl_bridge.builders import make_controller
from sitl_bridge.config import load_scenario
from sitl_bridge.loop import run_inprocess
from sitl_bridge.policy import ActorNetwork, PolicyScheduler
from sitl_bridge.rl.env import EnvConfig, QuadAttitudeEnv


def extended_actor(seed: int = 3) -> ActorNetwork:
    rng = np.random.default_rng(seed)
    sizes = [7, 16, 16, 2]
    ws = tuple(rng.normal(0, 0.6, (a, b)) for a, b in zip(sizes[:-1], sizes[1:]))
    bs = tuple(rng.normal(0, 0.2, b) for b in sizes[1:])
    meta = {"observation": "extended", "action_period_s": 0.01, "axes": {"roll": "fixed", "pitch": "policy", "yaw": "fixed"}}
    mean = np.array([0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.05])
    var = np.array([0.01, 1e-4, 0.05, 4.0, 0.02, 0.3, 0.01])
    return ActorNetwork(ws, bs, mean, var, 10.0, 1e-8, np.array([12.0, 20.0]), np.array([20.0, 45.0]), meta)


def test_env_and_scheduler_see_the_same_extended_observation():
    actor = extended_actor()
    sc = load_scenario("paper-gust")
    env = QuadAttitudeEnv(EnvConfig(randomize=False, axis=1, observation="extended"), scenario=sc)
    obs, _ = env.reset(seed=0)
    env_gains = []
    done = False
    while not done:
        a = actor.forward_normalised(actor.normalise(obs.astype(np.float64)))
        obs, _r, term, trunc, info = env.step(a)
        env_gains.append((info["b"], info["wc_rad_s"]))
        done = term or trunc
    c = sc.controller
    sched = PolicyScheduler(actor, ((c.b, c.wc), (c.b, c.wc), (c.b_yaw, c.wc_yaw)), sc.sim.control_dt_s)
    res = run_inprocess(sc, make_controller(sc, "ddpg-adrc", sched))
    b_run = np.asarray(res.trace["b_pitch"])[::10][: len(env_gains)]
    wc_run = np.asarray(res.trace["wc_pitch"])[::10][: len(env_gains)]
    got = np.array(env_gains)
    # float32 observations in the env, float64 at run time: equal to well below a gain step
    assert np.allclose(got[:, 0], b_run, atol=1e-3) and np.allclose(got[:, 1], wc_run, atol=1e-3)
    assert np.ptp(got[:, 0]) > 0.5  # the actor really moves with the observation


def test_campaign_environment_draws_runs_and_rewards_the_trained_axis():
    cfg = EnvConfig(
        campaign="scenarios/campaigns/training.toml", axis=-1, observation="extended", reward="axis",
        other_gains=(18.0, 45.0), episode_s=0.5,
    )  # fmt: skip
    env = QuadAttitudeEnv(cfg)
    axes, payloads = set(), set()
    for ep in range(4):
        obs, info = env.reset(seed=ep)
        assert obs.shape == (7,) and np.isfinite(obs).all()
        axes.add(env._axis)
        payloads.add(info["payload"])
        for _ in range(5):
            obs, r, term, trunc, _ = env.step(np.zeros(2))
            assert np.isfinite(obs).all() and r <= 0.0
    assert len(payloads) == 4 and axes <= {0, 1}
    env.close()
