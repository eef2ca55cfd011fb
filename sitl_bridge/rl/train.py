"""DDPG (or TD3) training of the ADRC gain policy, evaluation and export.

``train(config, out_dir)`` trains stable-baselines3 DDPG/TD3 on :class:`QuadAttitudeEnv`
with Gaussian or Ornstein-Uhlenbeck action noise and VecNormalize observation normalisation,
logs to tensorboard and keeps checkpoints under ``runs/`` (never in the policy folder),
evaluates periodically on the shipped paper scenarios with the exported numpy actor, and
writes the policy folder: ``model.zip`` (SB3 model, no replay buffer), ``vecnormalize.pkl``,
``actor.npz`` (numpy export, see :mod:`sitl_bridge.policy`), ``card.json`` and ``card.md``.

``evaluate(actor, scenarios)`` compares a policy with the fixed-gain ADRC of the paper
(w_c = 22.2 rad/s, b = 12, 13, 14, 15) with :func:`sitl_bridge.loop.run_inprocess` on the
shipped scenarios (deterministic).
"""

from __future__ import annotations

import dataclasses
import json
import logging
import math
import subprocess
import time
from pathlib import Path

import numpy as np

from sitl_bridge.builders import make_controller
from sitl_bridge.config import load_scenario
from sitl_bridge.core.controller import PAPER_WC_RAD_S
from sitl_bridge.fileio import write_text
from sitl_bridge.loop import run_inprocess
from sitl_bridge.policy import ACTOR_FILE, CARD_JSON, CARD_MD, ActorNetwork, PolicyScheduler
from sitl_bridge.rl.env import EnvConfig, QuadAttitudeEnv
from sitl_bridge.rl.train_config import PAPER_SCENARIOS, TrainConfig
from sitl_bridge.twin import airframe_text

log = logging.getLogger(__name__)

BASELINE_B = (12.0, 13.0, 14.0, 15.0)
METRICS = ("itae", "itse", "iae")


# -- evaluation ----------------------------------------------------------------------------


def _row(sc_name: str, label: str, res, axis: str = "pitch") -> dict:
    pm = res.paper_metrics()[axis]
    si = res.metrics()[axis]
    return {
        "scenario": sc_name,
        "controller": label,
        "paper": {"itae": pm.itae, "itse": pm.itse, "iae": pm.iae},
        "si": {"itae": si.itae, "itse": si.itse, "iae": si.iae},
        "reward": res.reward(),
        "diverged": res.diverged,
        "saturated_steps": int(res.extra.get("saturated_steps", 0)),
    }


_BASELINE_CACHE: dict[tuple[str, str], list[dict]] = {}


def _scenario(sc_name: str, twin: str = ""):  # noqa: ANN202 - Scenario
    """The scenario, flying ``twin`` when one is given (:mod:`sitl_bridge.twin`)."""
    sc = load_scenario(sc_name)
    if not twin:
        return sc
    from sitl_bridge.twin import apply_twin, load_twin

    return apply_twin(sc, load_twin(twin))


def baseline_rows(sc_name: str, twin: str = "") -> list[dict]:
    """Fixed-gain ADRC (w_c = 22.2, b = 12..15 on roll and pitch) on one scenario (cached)."""
    if (sc_name, twin) not in _BASELINE_CACHE:
        sc = _scenario(sc_name, twin)
        rows = []
        for b in BASELINE_B:
            ctrl = make_controller(sc, "adrc")
            ctrl.set_gains(0, b, PAPER_WC_RAD_S)
            ctrl.set_gains(1, b, PAPER_WC_RAD_S)
            rows.append(_row(sc.name, f"adrc b={b:g} wc={PAPER_WC_RAD_S:g}", run_inprocess(sc, ctrl)))
        _BASELINE_CACHE[(sc_name, twin)] = rows
    return _BASELINE_CACHE[(sc_name, twin)]


def evaluate(actor: ActorNetwork, scenarios=PAPER_SCENARIOS, label: str = "ddpg-adrc", twin: str = "") -> dict:
    """Policy against the best fixed ADRC per metric on each scenario (on ``twin`` when given).

    Returns
    -------
    dict
        ``rows`` (all runs), ``comparison`` (per scenario: policy and best-fixed paper
        figures and improvement in %, positive = policy better), ``score`` (mean ratio
        policy / best fixed over scenarios and metrics, < 1 is better), ``beats_all``,
        ``fallbacks``.
    """
    rows: list[dict] = []
    comparison = {}
    ratios = []
    beats = True
    fallbacks = 0
    for name in scenarios:
        sc = _scenario(name, twin)
        base = baseline_rows(name, twin)
        c = sc.controller
        sched = PolicyScheduler(actor, ((c.b, c.wc), (c.b, c.wc), (c.b_yaw, c.wc_yaw)), sc.sim.control_dt_s)
        res = run_inprocess(sc, make_controller(sc, "ddpg-adrc", sched))
        fallbacks += sched.fallback_count
        prow = _row(sc.name, label, res)
        tr = res.trace
        prow["b_pitch_range"] = [float(tr["b_pitch"].min()), float(tr["b_pitch"].max())]
        prow["wc_pitch_range"] = [float(tr["wc_pitch"].min()), float(tr["wc_pitch"].max())]
        rows.extend(base)
        rows.append(prow)
        cmp = {}
        for m in METRICS:
            best = min(r["paper"][m] for r in base)
            val = prow["paper"][m]
            cmp[m] = {"policy": val, "best_fixed": best, "improvement_pct": 100.0 * (best - val) / best}
            ratios.append(val / best if best > 0 else math.inf)
            beats = beats and val < best and not prow["diverged"]
        best_r = max(r["reward"] for r in base)
        cmp["reward"] = {"policy": prow["reward"], "best_fixed": best_r}
        comparison[name] = cmp
    score = float(np.mean(ratios)) if ratios else math.inf
    if not math.isfinite(score):
        score = math.inf
    return {"rows": rows, "comparison": comparison, "score": score, "beats_all": beats, "fallbacks": fallbacks}


def format_table(ev: dict) -> str:
    """Plain-text evaluation table (paper convention, SI, reward)."""
    head = (
        f"{'scenario':<12} {'controller':<22} {'ITAE':>9} {'ITSE':>8} {'IAE':>8} |"
        f" {'ITAE_SI':>9} {'ITSE_SI':>10} {'IAE_SI':>8} | {'reward':>9}"
    )
    lines = ["paper convention (sums over 1 kHz samples) | SI integrals (rad s^2, rad^2 s^2, rad s)", head, "-" * len(head)]
    for r in ev["rows"]:
        p, s = r["paper"], r["si"]
        flag = " DIVERGED" if r["diverged"] else ""
        lines.append(
            f"{r['scenario']:<12} {r['controller']:<22} {p['itae']:9.4f} {p['itse']:8.5f} {p['iae']:8.4f} |"
            f" {s['itae']:9.6f} {s['itse']:10.7f} {s['iae']:8.5f} | {r['reward']:9.1f}{flag}"
        )
    lines.append("")
    lines.append("improvement of the policy over the best fixed ADRC per metric (positive = better):")
    for name, cmp in ev["comparison"].items():
        parts = [f"{m.upper()} {cmp[m]['improvement_pct']:+.2f}%" for m in METRICS]
        lines.append(f"  {name:<12} " + ", ".join(parts))
    lines.append(f"beats the best fixed ADRC on every metric and scenario: {'yes' if ev['beats_all'] else 'no'}")
    return "\n".join(lines)


# -- export ----------------------------------------------------------------------------------


def export_actor(model, vecnorm, env_cfg: EnvConfig, control_dt_s: float, extra_meta: dict | None = None) -> ActorNetwork:
    """Numpy copy of an SB3 DDPG/TD3 actor (``model.actor.mu``) with its normalisation."""
    import torch

    weights, biases = [], []
    for mod in model.actor.mu:
        if isinstance(mod, torch.nn.Linear):
            weights.append(mod.weight.detach().cpu().numpy().astype(np.float64).T.copy())
            biases.append(mod.bias.detach().cpu().numpy().astype(np.float64).copy())
    n_obs = weights[0].shape[0]
    if vecnorm is not None and vecnorm.norm_obs:
        mean = np.asarray(vecnorm.obs_rms.mean, dtype=np.float64)
        var = np.asarray(vecnorm.obs_rms.var, dtype=np.float64)
        clip, eps = float(vecnorm.clip_obs), float(vecnorm.epsilon)
    else:
        mean, var, clip, eps = np.zeros(n_obs), np.ones(n_obs), 1e9, 0.0
    axis_name = ("roll", "pitch", "roll+pitch")[env_cfg.axis]
    meta = {
        "format": 1,
        "observation": env_cfg.observation,
        "trained_axis": axis_name,
        "axes": {"roll": "policy", "pitch": "policy", "yaw": "fixed"},
        "action": ["b", "wc_rad_s"],
        "action_period_s": env_cfg.action_repeat * control_dt_s,
        "activation": "relu",
        "output": "tanh",
    }
    meta.update(extra_meta or {})
    return ActorNetwork(
        tuple(weights), tuple(biases), mean, var, clip, eps,
        np.array([env_cfg.b_bounds[0], env_cfg.wc_bounds_rad_s[0]], dtype=np.float64),
        np.array([env_cfg.b_bounds[1], env_cfg.wc_bounds_rad_s[1]], dtype=np.float64),
        meta,
    )  # fmt: skip


def git_commit() -> str:
    """The repository's HEAD commit (with ``-dirty``), or ``unknown``."""
    try:
        root = Path(__file__).resolve().parents[2]
        h = subprocess.run(["git", "rev-parse", "HEAD"], cwd=root, capture_output=True, text=True, timeout=5).stdout.strip()
        dirty = subprocess.run(
            ["git", "status", "--porcelain", "--untracked-files=no"], cwd=root, capture_output=True, text=True, timeout=5
        ).stdout.strip()
        return (h + ("-dirty" if dirty else "")) or "unknown"
    except (OSError, subprocess.SubprocessError):
        return "unknown"


def _make_env(cfg: TrainConfig, seed: int):
    from stable_baselines3.common.monitor import Monitor

    def thunk():
        env = Monitor(QuadAttitudeEnv(cfg.env))
        env.reset(seed=seed)
        env.action_space.seed(seed)
        return env

    return thunk


def _make_callback(cfg: TrainConfig, run_dir: Path, dt_s: float, state: dict):
    from stable_baselines3.common.callbacks import BaseCallback

    class EvalOnPaperScenarios(BaseCallback):
        """Every ``eval_every`` steps: export, evaluate on the paper scenarios, keep the best."""

        def _on_step(self) -> bool:
            if cfg.eval_every > 0 and self.num_timesteps % cfg.eval_every == 0 and self.num_timesteps >= cfg.learning_starts:
                self.run_eval()
            return True

        def run_eval(self) -> None:
            actor = export_actor(self.model, self.model.get_vec_normalize_env(), cfg.env, dt_s)
            ev = evaluate(actor, cfg.eval_scenarios, twin=cfg.env.twin)
            for name, cmp in ev["comparison"].items():
                for m in METRICS:
                    self.logger.record(f"eval/{name}/{m}_improvement_pct", cmp[m]["improvement_pct"])
            self.logger.record("eval/score", ev["score"])
            log.info("step %d: eval score %.4f (beats all: %s)", self.num_timesteps, ev["score"], ev["beats_all"])
            state["history"].append({"timesteps": self.num_timesteps, "score": ev["score"], "beats_all": ev["beats_all"]})
            if ev["score"] < state["best_score"]:
                state.update(best_score=ev["score"], best_actor=actor, best_eval=ev, best_step=self.num_timesteps)
                self.model.save(run_dir / "best_model.zip")

    return EvalOnPaperScenarios()


def train(cfg: TrainConfig, out_dir: str | Path, name: str | None = None) -> dict:
    """Train, evaluate and write the policy folder ``out_dir``; returns the card dict."""
    import torch
    from stable_baselines3 import DDPG, TD3
    from stable_baselines3.common.callbacks import CallbackList, CheckpointCallback
    from stable_baselines3.common.noise import NormalActionNoise, OrnsteinUhlenbeckActionNoise
    from stable_baselines3.common.vec_env import DummyVecEnv, VecNormalize

    out = Path(out_dir)
    name = name or out.name
    run_dir = Path(cfg.runs_dir) / f"train-{name}"
    run_dir.mkdir(parents=True, exist_ok=True)
    torch.set_num_threads(max(1, cfg.torch_threads))
    base = load_scenario(cfg.env.base_scenario)
    dt_s = base.sim.control_dt_s

    venv = VecNormalize(
        DummyVecEnv([_make_env(cfg, cfg.seed)]), norm_obs=True, norm_reward=False, clip_obs=cfg.clip_obs, gamma=cfg.gamma
    )
    venv.seed(cfg.seed)
    sigma = cfg.noise_sigma * np.ones(2)
    noise = NormalActionNoise(np.zeros(2), sigma) if cfg.noise == "normal" else OrnsteinUhlenbeckActionNoise(np.zeros(2), sigma)
    algo = DDPG if cfg.algo == "ddpg" else TD3
    tb = None
    try:
        import tensorboard  # noqa: F401

        tb = str(run_dir / "tb")
    except ImportError:  # pragma: no cover
        log.warning("tensorboard not installed: no training logs")
    model = algo(
        "MlpPolicy", venv,
        learning_rate=cfg.learning_rate, buffer_size=cfg.buffer_size, learning_starts=cfg.learning_starts,
        batch_size=cfg.batch_size, tau=cfg.tau, gamma=cfg.gamma, train_freq=cfg.train_freq,
        gradient_steps=cfg.gradient_steps, action_noise=noise,
        policy_kwargs={"net_arch": list(cfg.net_arch)}, tensorboard_log=tb, seed=cfg.seed, verbose=0,
    )  # fmt: skip
    state: dict = {"best_score": math.inf, "best_actor": None, "best_eval": None, "best_step": None, "history": []}
    evalcb = _make_callback(cfg, run_dir, dt_s, state)
    ckpt = CheckpointCallback(save_freq=max(cfg.eval_every, 1000) * 2, save_path=str(run_dir / "checkpoints"), name_prefix=name)
    wall0 = time.perf_counter()
    model.learn(
        total_timesteps=cfg.timesteps, callback=CallbackList([ckpt, evalcb]), progress_bar=cfg.progress_bar, tb_log_name=name
    )
    wall_s = time.perf_counter() - wall0

    last_actor = export_actor(model, venv, cfg.env, dt_s)
    last_eval = evaluate(last_actor, cfg.eval_scenarios, twin=cfg.env.twin)
    state["history"].append({"timesteps": cfg.timesteps, "score": last_eval["score"], "beats_all": last_eval["beats_all"]})
    actor, ev, chosen_step = last_actor, last_eval, cfg.timesteps
    if cfg.select == "best" and state["best_actor"] is not None and state["best_score"] < last_eval["score"]:
        actor, ev, chosen_step = state["best_actor"], state["best_eval"], state["best_step"]
        model = algo.load(run_dir / "best_model.zip", device="cpu")

    out.mkdir(parents=True, exist_ok=True)
    meta = {"algo": cfg.algo, "seed": cfg.seed, "timesteps": chosen_step}
    actor = dataclasses.replace(actor, meta={**actor.meta, **meta})
    actor.save(out / ACTOR_FILE)
    model.save(out / "model.zip", exclude=["replay_buffer", "_last_obs", "_last_original_obs", "tensorboard_log"])
    venv.save(str(out / "vecnormalize.pkl"))
    card = {
        "name": name,
        "algo": cfg.algo,
        "seed": cfg.seed,
        "git_commit": git_commit(),
        "timesteps": cfg.timesteps,
        "selected_timesteps": chosen_step,
        "selection": cfg.select,
        "control_steps": cfg.timesteps * cfg.env.action_repeat,
        "wall_time_s": wall_s,
        "train_steps_per_s": cfg.timesteps / wall_s if wall_s > 0 else None,
        "config": cfg.as_dict(),
        "actor": actor.meta,
        "per_axis": {
            "pitch": "policy (trained axis)",
            "roll": "the same policy on roll's own (command, error): Jxx = Jyy and the mixer is symmetric",
            "yaw": "fixed gains of the scenario (b_yaw, wc_yaw)",
        },
        "evaluation": {"rows": ev["rows"], "comparison": ev["comparison"], "score": ev["score"], "beats_all": ev["beats_all"]},
        "eval_history": state["history"],
        "torch": torch.__version__,
        "airframe": airframe_text(_scenario(cfg.env.base_scenario, cfg.env.twin)),
    }
    write_text(out / CARD_JSON, json.dumps(card, indent=2) + "\n")
    write_text(out / CARD_MD, card_markdown(card, ev))
    venv.close()
    log.info("wrote %s (%.0f s wall, beats all: %s)", out, wall_s, ev["beats_all"])
    return card


def card_markdown(card: dict, ev: dict) -> str:
    """The human-readable policy card."""
    c = card["config"]
    e = c["env"]
    lines = [
        f"# Policy card: {card['name']}",
        "",
        "DDPG-ADRC gain policy (paper Section 3.3): an MLP maps the pitch (command, tracking error)",
        "to the ADRC gains (b, w_c) every few control steps.",
        "",
        f"- algorithm: {card['algo']}, seed {card['seed']}, git commit `{card['git_commit']}`, torch {card['torch']}",
        f"- timesteps: {card['timesteps']} agent steps ({card['control_steps']} control steps at action repeat "
        f"{e['action_repeat']}); selected actor: {card['selection']} at {card['selected_timesteps']} steps",
        f"- wall time: {card['wall_time_s']:.1f} s ({card['train_steps_per_s']:.0f} agent steps/s)",
        f"- airframe (trained and evaluated on): {card.get('airframe', 'the paper quadrotor (Table 1)')}",
        f"- network: {list(c['net_arch'])} ReLU, tanh output; noise {c['noise']} sigma {c['noise_sigma']}; "
        f"lr {c['learning_rate']}, batch {c['batch_size']}, gamma {c['gamma']}, tau {c['tau']}",
        f"- observation: {e['observation']} of {card['actor']['trained_axis']}, VecNormalize (clip {c['clip_obs']})",
        f"- action: b in {list(e['b_bounds'])}, w_c in {list(e['wc_bounds_rad_s'])} rad/s, held "
        f"{card['actor']['action_period_s'] * 1000:.0f} ms",
        f"- reward: eqs. 9-11 per control step (rad), summed over the held steps, times {e['reward_scale']}; "
        f"termination beyond {e['termination_deg']} deg",
        f"- episodes: {e['episode_s']} s, steps or sweeps (p = {e['sweep_probability']}), payloads (k_m, k_J) "
        f"{[list(p) for p in e['payloads']]}, gust probability {e['gust_probability']}",
        "",
        "## Axes",
        "",
    ]
    lines += [f"- {k}: {v}" for k, v in card["per_axis"].items()]
    lines += [
        "",
        "## Evaluation (run_inprocess on the shipped scenarios, deterministic)",
        "",
        "Fixed-gain baseline: ADRC w_c = 22.2 rad/s, b = 12, 13, 14, 15. Paper convention = sums over",
        "1 kHz samples without dt (Tables 2-4); SI = integrals with dt.",
        "",
        "| scenario | controller | ITAE | ITSE | IAE | ITAE SI | ITSE SI | IAE SI | reward |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for r in ev["rows"]:
        p, s = r["paper"], r["si"]
        lines.append(
            f"| {r['scenario']} | {r['controller']} | {p['itae']:.4f} | {p['itse']:.5f} | {p['iae']:.4f} | "
            f"{s['itae']:.6f} | {s['itse']:.7f} | {s['iae']:.5f} | {r['reward']:.1f} |"
        )
    lines += ["", "Improvement over the best fixed ADRC for each metric (positive = policy better):", ""]
    lines += ["| scenario | ITAE | ITSE | IAE |", "|---|---|---|---|"]
    for name, cmp in ev["comparison"].items():
        lines.append(f"| {name} | " + " | ".join(f"{cmp[m]['improvement_pct']:+.2f} %" for m in METRICS) + " |")
    lines += ["", f"Beats the best fixed ADRC on every metric and scenario: **{'yes' if ev['beats_all'] else 'no'}**", ""]
    return "\n".join(lines)
