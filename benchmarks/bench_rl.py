"""RL benchmarks: env steps/s against bare JSBSim, training steps/s and peak RSS, inference time.

Run: ``.venv/bin/python benchmarks/bench_rl.py [--policy DIR] [--train-steps N]``. The
environment cases and a bare-JSBSim baseline are measured in the same run, interleaved, best
of ``--repeats`` (the machine is shared and noisy); each is reported in agent steps/s,
control steps/s, us per control step and as the ratio of its control-step rate to bare
JSBSim ``run()``. "random actions" samples ``action_space`` every step as an agent's
exploration would (gymnasium's Box.sample is part of that figure); "fixed actions" steps
pre-drawn actions, the environment alone. The short training run (DDPG, one gradient step
per agent step) runs in a child process, which reports its own peak RSS
(``resource.getrusage``). Target (issue 12): the environment at least 2x its steps/s of
commit ddae0a9.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time

import numpy as np
from baselines import bare_jsbsim


def bench_env(
    n_agent_steps: int, action_repeat: int, random_actions: bool, observation: str = "command_error", config=None  # noqa: ANN001
) -> float:
    """Seconds per agent step of QuadAttitudeEnv (resets included, as in training); ``config`` replaces the EnvConfig."""
    from sitl_bridge.rl.env import EnvConfig, QuadAttitudeEnv

    env = QuadAttitudeEnv(config or EnvConfig(action_repeat=action_repeat, observation=observation))
    env.reset(seed=0)
    env.action_space.seed(0)
    fixed = [env.action_space.sample() for _ in range(256)]
    t0 = time.perf_counter()
    for i in range(n_agent_steps):
        a = env.action_space.sample() if random_actions else fixed[i & 255]
        _, _, term, trunc, _ = env.step(a)
        if term or trunc:
            env.reset()
    dt = time.perf_counter() - t0
    env.close()
    return dt / n_agent_steps


_TRAIN_CHILD = """
import json, resource, sys, tempfile
from sitl_bridge.rl.train import TrainConfig, train
n = int(sys.argv[1])
tmp = tempfile.mkdtemp(prefix="bench_rl_")
cfg = TrainConfig(timesteps=n, learning_starts=min(500, n // 2), eval_every=0, eval_scenarios=("paper-step",),
                  progress_bar=False, runs_dir=tmp)
card = train(cfg, f"{tmp}/pol")
print("RESULT", json.dumps({"steps_per_s": n / card["wall_time_s"], "learn_s": card["wall_time_s"], "policy": f"{tmp}/pol",
      "maxrss_kb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss}))
"""


def bench_train(n_steps: int) -> dict:
    """Agent steps/s of a short DDPG run, its policy folder and peak RSS, from a child process."""
    t0 = time.perf_counter()
    p = subprocess.run([sys.executable, "-c", _TRAIN_CHILD, str(n_steps)], capture_output=True, text=True, check=True)
    res = json.loads(next(ln for ln in p.stdout.splitlines() if ln.startswith("RESULT"))[7:])
    res["total_s"] = time.perf_counter() - t0
    return res


def bench_inference(policy_dir: str, n: int = 20000) -> dict[str, float]:
    """Microseconds per control step for the 3-axis decision: the compiled scheduler vs the torch actor."""
    import torch
    from stable_baselines3 import DDPG, TD3

    from sitl_bridge.builders import make_controller
    from sitl_bridge.config import load_scenario
    from sitl_bridge.policy import PolicyScheduler, load_policy

    torch.set_num_threads(1)
    _, actor, card = load_policy(policy_dir)
    fixed = ((12.0, 22.2), (12.0, 22.2), (2.0, 10.0))
    ctrl = make_controller(load_scenario("paper-step"), "adrc")  # what an extended observation reads

    def bound(axes=None):
        s = PolicyScheduler(actor, fixed, 1e-3, axes)
        s.bind(ctrl)
        return s

    sched = bound()
    cmds, errs = (0.0, 0.17, 0.0), (0.001, 0.02, 0.0)
    res = {}
    sched.repeat = 1  # a decision every step: worst case
    t0 = time.perf_counter()
    for _ in range(n):
        sched.gains(cmds, errs)
    res[f"compiled_decision_every_step_{len(sched.axes)}_axes_us"] = (time.perf_counter() - t0) / n * 1e6
    sched3 = bound((0, 1, 2))  # the policy on all three axes, a decision every step (issue 11: < 10 us)
    sched3.repeat = 1
    t0 = time.perf_counter()
    for _ in range(n):
        sched3.gains(cmds, errs)
    res["compiled_decision_every_step_3_axes_us"] = (time.perf_counter() - t0) / n * 1e6
    sched4 = bound((0, 1, 2))  # all three axes at the actor's own action period (deployment)
    t0 = time.perf_counter()
    for _ in range(n):
        sched4.gains(cmds, errs)
    res[f"compiled_held_{sched4.repeat}_steps_3_axes_us"] = (time.perf_counter() - t0) / n * 1e6
    sched2 = bound()
    t0 = time.perf_counter()
    for _ in range(n):
        sched2.gains(cmds, errs)
    res[f"compiled_held_{sched2.repeat}_steps_us"] = (time.perf_counter() - t0) / n * 1e6
    model = (TD3 if card.get("algo") == "td3" else DDPG).load(f"{policy_dir}/model.zip", device="cpu")
    obs = np.zeros((len(sched.axes), actor.n_obs), dtype=np.float32)
    with torch.no_grad():
        t0 = time.perf_counter()
        for _ in range(n // 4):
            obs[:, 0] = cmds[1]  # the other inputs stay 0: the cost does not depend on them
            obs[:, 1] = errs[1]
            z = actor.normalise(obs).astype(np.float32)
            model.actor(torch.as_tensor(z)).numpy()
        res["torch_decision_every_step_us"] = (time.perf_counter() - t0) / (n // 4) * 1e6
    return res


_BASELINE_CHILD = """
import json, sys
tree, bench, n10 = sys.argv[1], sys.argv[2], int(sys.argv[3])
sys.path[:0] = [tree, bench]
import sitl_bridge
assert sitl_bridge.__file__.startswith(tree), sitl_bridge.__file__
from bench_rl import env_cases
print("RESULT", json.dumps({k: f() for k, (_, f) in env_cases(n10).items()}))
"""


def env_cases(n10: int) -> dict:
    """The environment cases: name -> (action repeat, callable giving seconds per agent step)."""
    return {
        "env repeat 10, random actions": (10, lambda: bench_env(n10, 10, True)),
        "env repeat 10, fixed actions": (10, lambda: bench_env(n10, 10, False)),
        "env repeat 1, random actions": (1, lambda: bench_env(n10 * 5, 1, True)),
        "env repeat 10, error-rate obs, fixed actions": (10, lambda: bench_env(n10, 10, False, "command_error_rate")),
    }


def realistic_case(n: int) -> tuple[float, int]:
    """Seconds per agent step, and the action repeat, of the realistic training environment
    (scenarios/training/realistic.toml's [env]: realistic campaign episodes, autopilot
    observation, a decision every 20 ms), fixed actions."""
    from sitl_bridge.rl.train_config import load_train_config

    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    cfg = load_train_config(os.path.join(root, "scenarios", "training", "realistic.toml")).env
    return bench_env(n, cfg.action_repeat, False, config=cfg), cfg.action_repeat


def baseline_tree(rev: str, dest: str) -> str:
    """The package of commit ``rev`` of this repository extracted under ``dest`` (``git archive``)."""
    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    tar = subprocess.run(["git", "-C", root, "archive", rev, "sitl_bridge", "aircraft", "policies", "scenarios"],
                         capture_output=True, check=True).stdout  # fmt: skip
    subprocess.run(["tar", "-x", "-C", dest], input=tar, check=True)
    return dest


def bench_baseline(tree: str, n10: int) -> dict[str, float]:
    """Seconds per agent step of each environment case of the package in ``tree``, from a child process."""
    bench = os.path.dirname(os.path.abspath(__file__))
    p = subprocess.run([sys.executable, "-c", _BASELINE_CHILD, tree, bench, str(n10)], capture_output=True, text=True, check=True)
    return json.loads(next(ln for ln in p.stdout.splitlines() if ln.startswith("RESULT"))[7:])


def main() -> None:
    """Run all benchmarks and print the figures."""
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--policy", default=None, help="policy folder for inference (default: the one trained here)")
    p.add_argument("--train-steps", type=int, default=3000)
    p.add_argument("--env-steps", type=int, default=3000, help="agent steps per case at action repeat 10")
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--no-train", action="store_true")
    p.add_argument("--json", default=None, help="also write the figures to this file")
    p.add_argument(
        "--baseline-rev", default=None, help="also measure the environment of this commit (e.g. ddae0a9), interleaved"
    )
    a = p.parse_args()
    n10 = a.env_steps
    cases = env_cases(n10)
    best = {k: float("inf") for k in cases}
    old = {k: float("inf") for k in cases}
    base = float("inf")
    with tempfile.TemporaryDirectory(prefix="bench_rl_base_") as tmp:
        tree = baseline_tree(a.baseline_rev, tmp) if a.baseline_rev else None
        for _ in range(a.repeats):  # interleaved so load changes hit every case alike
            base = min(base, bare_jsbsim(20000) / 20000)
            for k, (_, f) in cases.items():
                best[k] = min(best[k], f())
            if tree is not None:
                for k, t in bench_baseline(tree, n10).items():
                    old[k] = min(old[k], t)
    doc: dict = {"bare_jsbsim_us": base * 1e6, "cases": {}}
    print(f"bare JSBSim run(): {base * 1e6:.2f} us ({1.0 / base:.0f} steps/s); env cases best of {a.repeats} interleaved")
    print(f"{'case':<46} {'agent/s':>8} {'control/s':>10} {'us/control':>11} {'vs bare':>8}" + ("  vs base" if tree else ""))
    for k, (rep, _) in cases.items():
        t = best[k]
        per_ctrl = t / rep
        vs_old = f"  {old[k] / t:>6.2f}x" if tree else ""
        print(f"{k:<46} {1.0 / t:>8.0f} {1.0 / per_ctrl:>10.0f} {per_ctrl * 1e6:>11.2f} {base / per_ctrl:>8.3f}{vs_old}")
        doc["cases"][k] = {"agent_steps_per_s": 1.0 / t, "control_steps_per_s": 1.0 / per_ctrl, "vs_bare": base / per_ctrl}
        if tree:
            doc["cases"][k]["baseline_agent_steps_per_s"] = 1.0 / old[k]
            doc["cases"][k]["vs_baseline"] = old[k] / t
    t_real, rep = realistic_case(max(200, n10 // 2))
    print(f"{'env realistic training (autopilot obs)':<46} {1.0 / t_real:>8.0f} {rep / t_real:>10.0f} "
          f"{t_real / rep * 1e6:>11.2f} {base / (t_real / rep):>8.3f}  (one pass, not interleaved)")  # fmt: skip
    doc["cases"]["env realistic training"] = {"agent_steps_per_s": 1.0 / t_real, "control_steps_per_s": rep / t_real}
    if tree:
        print(f"baseline {a.baseline_rev}: " + ", ".join(f"{k} {1.0 / old[k]:.0f}/s" for k in cases))
        print("target (issue 12): the environment at least 2x its steps/s of ddae0a9")
    pol = a.policy
    if not a.no_train:
        tr = bench_train(a.train_steps)
        print(
            f"DDPG training, {a.train_steps} steps (learning, repeat 10): {tr['steps_per_s']:.0f} agent steps/s "
            f"(learn {tr['learn_s']:.1f} s, child total {tr['total_s']:.1f} s), peak RSS {tr['maxrss_kb'] / 1024:.0f} MB"
        )
        doc["train"] = tr
        pol = pol or tr["policy"]
    if pol:
        for k, v in bench_inference(pol).items():
            print(f"inference {k:<40} {v:7.2f} us per control step")
            doc[k] = v
    if a.json:
        with open(a.json, "w", encoding="utf-8") as fh:
            json.dump(doc, fh, indent=2)


if __name__ == "__main__":
    main()
