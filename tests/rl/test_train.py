"""A short training run, the numpy export against torch, and the CLI commands."""

from __future__ import annotations

import csv
import dataclasses

import numpy as np
import pytest

from sitl_bridge.policy import load_policy
from sitl_bridge.rl.env import EnvConfig
from sitl_bridge.rl.train import TrainConfig, train
from sitl_bridge.rl.train_config import TrainConfigError, load_train_config


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    root = tmp_path_factory.mktemp("train")
    cfg = TrainConfig(
        timesteps=1500, learning_starts=300, eval_every=0, eval_scenarios=("paper-step",), progress_bar=False,
        runs_dir=str(root / "runs"), env=EnvConfig(episode_s=1.0, action_repeat=20, reward_scale=0.01),
    )  # fmt: skip
    out = root / "pol"
    card = train(cfg, out)
    return out, card


@pytest.mark.slow
def test_training_writes_a_loadable_policy(trained):
    out, card = trained
    for f in ("actor.npz", "card.json", "card.md", "model.zip"):
        assert (out / f).is_file()
    assert not (out / "checkpoints").exists()
    d, actor, c = load_policy(out)
    assert c["timesteps"] == 1500 and c["evaluation"]["rows"]
    assert actor.meta["action_period_s"] == pytest.approx(0.02)


@pytest.mark.slow
def test_numpy_actor_matches_torch(trained):
    import torch
    from stable_baselines3 import DDPG

    out, _ = trained
    _, actor, _ = load_policy(out)
    model = DDPG.load(out / "model.zip", device="cpu")
    rng = np.random.default_rng(0)
    obs = rng.uniform(-0.4, 0.4, (64, actor.n_obs))
    z = actor.normalise(obs)
    with torch.no_grad():
        ref = model.actor(torch.as_tensor(z, dtype=torch.float32)).numpy()
    assert np.abs(actor.forward_normalised(z) - ref).max() < 1e-5


@pytest.mark.slow
def test_cli_run_writes_varying_gain_columns(trained, tmp_path):
    from sitl_bridge.cli import main

    out, _ = trained
    rc = main(["run", "paper-step", "--controller", "ddpg-adrc", "--policy", str(out), "--out", str(tmp_path / "run")])
    assert rc == 0
    with open(tmp_path / "run" / "trace.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    b = np.array([float(r["b_pitch"]) for r in rows])
    wc = np.array([float(r["wc_pitch"]) for r in rows])
    assert np.ptp(b) > 0 or np.ptp(wc) > 0
    assert np.all((b >= 12.0) & (b <= 20.0)) and np.all((wc >= 10.0) & (wc <= 45.0))


@pytest.mark.slow
def test_cli_evaluate_and_bad_policy(trained, capsys):
    from sitl_bridge.cli import main

    out, _ = trained
    argv = ["evaluate", "--suite", "quick", "--policy", str(out), "--scenarios", "paper-step", "--no-progress"]
    assert main([*argv, "--out", str(out.parent / "evaluate")]) == 0
    assert "adrc-b15" in capsys.readouterr().out
    assert main(["evaluate", "--policy", str(out / "nope")]) == 2


def test_train_config_rejects_unknown_keys(tmp_path):
    p = tmp_path / "t.toml"
    p.write_text("timesteps = 10\n[env]\naction_repeat = 5\n")
    cfg = load_train_config(p, seed=7)
    assert cfg.timesteps == 10 and cfg.env.action_repeat == 5 and cfg.seed == 7
    # an [env] table overrides the training defaults key by key
    assert cfg.env.r1_weight == TrainConfig().env.r1_weight
    p.write_text("timestep = 10\n")
    with pytest.raises(TrainConfigError, match="unknown key"):
        load_train_config(p)
    p.write_text("[env]\nbogus = 1\n")
    with pytest.raises(TrainConfigError, match="unknown key"):
        load_train_config(p)
    p.write_text('timesteps = "many"\n')
    with pytest.raises(TrainConfigError, match="expected int"):
        load_train_config(p)
    assert dataclasses.replace(cfg, algo="td3").algo == "td3"


def test_cli_run_shipped_policy(tmp_path):
    from sitl_bridge.cli import main
    from sitl_bridge.policy import default_policy_dir

    if not default_policy_dir().is_dir():
        pytest.skip("no shipped policy")
    assert main(["run", "paper-step", "--controller", "ddpg-adrc", "--out", str(tmp_path / "run")]) == 0
    with open(tmp_path / "run" / "trace.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    wc = np.array([float(r["wc_pitch"]) for r in rows])
    b = np.array([float(r["b_roll"]) for r in rows])
    assert np.ptp(wc) > 0 and np.ptp(b) > 0
