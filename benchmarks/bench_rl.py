"""RL benchmarks: env steps/s, training steps/s, policy inference time per control step.

Run: ``.venv/bin/python benchmarks/bench_rl.py [--policy DIR] [--train-steps N]``. Prints
one block of figures measured in this run (numpy vs torch inference for 3 axes).
"""

from __future__ import annotations

import argparse
import tempfile
import time

import numpy as np


def bench_env(n_agent_steps: int, action_repeat: int) -> tuple[float, float]:
    """Agent steps/s and control steps/s of QuadAttitudeEnv with random actions."""
    from sitl_bridge.rl.env import EnvConfig, QuadAttitudeEnv

    env = QuadAttitudeEnv(EnvConfig(action_repeat=action_repeat))
    env.reset(seed=0)
    env.action_space.seed(0)
    t0 = time.perf_counter()
    for _ in range(n_agent_steps):
        _, _, term, trunc, _ = env.step(env.action_space.sample())
        if term or trunc:
            env.reset()
    dt = time.perf_counter() - t0
    env.close()
    return n_agent_steps / dt, n_agent_steps * action_repeat / dt


def bench_train(n_steps: int) -> tuple[float, str]:
    """Agent steps/s of DDPG learning (1 gradient step per env step) and the policy folder."""
    from sitl_bridge.rl.train import TrainConfig, train

    tmp = tempfile.mkdtemp(prefix="bench_rl_")
    cfg = TrainConfig(
        timesteps=n_steps,
        learning_starts=min(500, n_steps // 2),
        eval_every=0,
        eval_scenarios=("paper-step",),
        progress_bar=False,
        runs_dir=tmp,
    )
    t0 = time.perf_counter()
    card = train(cfg, f"{tmp}/pol")
    total = time.perf_counter() - t0
    return n_steps / card["wall_time_s"], f"{tmp}/pol (learn {card['wall_time_s']:.1f} s, total with export/eval {total:.1f} s)"


def bench_inference(policy_dir: str, n: int = 20000) -> dict[str, float]:
    """Microseconds per control step for the 3-axis decision: numpy scheduler vs torch actor."""
    import torch
    from stable_baselines3 import DDPG

    from sitl_bridge.policy import PolicyScheduler, load_policy

    torch.set_num_threads(1)
    _, actor, _ = load_policy(policy_dir)
    fixed = ((12.0, 22.2), (12.0, 22.2), (2.0, 10.0))
    sched = PolicyScheduler(actor, fixed, 1e-3)
    cmds, errs = (0.0, 0.17, 0.0), (0.001, 0.02, 0.0)
    res = {}
    sched.repeat = 1  # a decision every step: worst case
    t0 = time.perf_counter()
    for _ in range(n):
        sched.gains(cmds, errs)
    res["numpy_decision_every_step_us"] = (time.perf_counter() - t0) / n * 1e6
    sched2 = PolicyScheduler(actor, fixed, 1e-3)
    t0 = time.perf_counter()
    for _ in range(n):
        sched2.gains(cmds, errs)
    res[f"numpy_held_{sched2.repeat}_steps_us"] = (time.perf_counter() - t0) / n * 1e6
    model = DDPG.load(f"{policy_dir}/model.zip", device="cpu")
    obs = np.zeros((len(sched.axes), actor.n_obs), dtype=np.float32)
    with torch.no_grad():
        t0 = time.perf_counter()
        for _ in range(n // 4):
            obs[:, 0] = cmds[1]
            obs[:, 1] = errs[1]
            z = actor.normalise(obs).astype(np.float32)
            model.actor(torch.as_tensor(z)).numpy()
        res["torch_decision_every_step_us"] = (time.perf_counter() - t0) / (n // 4) * 1e6
    return res


def main() -> None:
    """Run all benchmarks and print the figures."""
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--policy", default=None, help="policy folder for inference (default: the one trained here)")
    p.add_argument("--train-steps", type=int, default=3000)
    p.add_argument("--env-steps", type=int, default=3000)
    a = p.parse_args()
    for rep in (1, 10):
        sps, cps = bench_env(a.env_steps if rep > 1 else a.env_steps * 5, rep)
        print(f"env (no learning), action repeat {rep:>2}: {sps:9.0f} agent steps/s  {cps:9.0f} control steps/s")
    tps, where = bench_train(a.train_steps)
    print(f"DDPG training (learning, repeat 10):  {tps:9.0f} agent steps/s  [{where}]")
    pol = a.policy or where.split(" ")[0]
    for k, v in bench_inference(pol).items():
        print(f"inference {k:<34} {v:7.2f} us per control step (3 axes)")


if __name__ == "__main__":
    main()
