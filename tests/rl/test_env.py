"""QuadAttitudeEnv: gymnasium API, determinism, registration."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import sitl_bridge.rl  # noqa: F401 - registers the environment
from sitl_bridge.rl.env import EnvConfig, QuadAttitudeEnv

SHORT = EnvConfig(episode_s=0.5, action_repeat=20)


def rollout(env, seed, n=40):
    obs, _ = env.reset(seed=seed)
    env.action_space.seed(seed)
    out = [obs]
    rs = []
    for _ in range(n):
        obs, r, term, trunc, _ = env.step(env.action_space.sample())
        out.append(obs)
        rs.append(r)
        if term or trunc:
            obs, _ = env.reset()
            out.append(obs)
    return np.array(out), np.array(rs)


def test_check_env_passes():
    env = QuadAttitudeEnv(SHORT)
    check_env(env, skip_render_check=True)
    env.close()


def test_check_env_rich_observation():
    env = QuadAttitudeEnv(EnvConfig(episode_s=0.3, action_repeat=20, observation="command_error_rate"))
    check_env(env, skip_render_check=True)
    assert env.observation_space.shape == (3,)
    env.close()


def test_same_seed_identical_different_seed_differs():
    env = QuadAttitudeEnv(SHORT)
    o1, r1 = rollout(env, 3)
    o2, r2 = rollout(env, 3)
    o3, r3 = rollout(env, 4)
    env.close()
    assert np.array_equal(o1, o2) and np.array_equal(r1, r2)
    assert not np.array_equal(o1, o3)


def test_registered_and_truncates_at_episode_end():
    env = gym.make("sitl_bridge/QuadAttitude-v0", config=EnvConfig(episode_s=0.2, action_repeat=50))
    env.reset(seed=0)
    flags = [env.step(np.zeros(2, dtype=np.float32))[3] for _ in range(4)]
    assert flags == [False, False, False, True]
    env.close()


def test_evaluation_mode_flies_the_base_scenario():
    env = QuadAttitudeEnv(EnvConfig(randomize=False, action_repeat=100))
    obs, _ = env.reset(seed=0)
    assert obs[0] == pytest.approx(np.radians(10.0))
    assert env.gains_from_action(np.array([-1.0, 1.0])) == (12.0, 45.0)
    env.close()
