"""Policy folders: numpy inference, loading errors, fallback, the shipped policy."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from sitl_bridge.policy import (
    ActorNetwork,
    PolicyError,
    PolicyScheduler,
    default_policy_dir,
    load_actor,
    load_policy,
    load_scheduler,
)


def make_actor(seed: int = 0, n_obs: int = 2, hidden: int = 8, meta: dict | None = None) -> ActorNetwork:
    rng = np.random.default_rng(seed)
    sizes = [n_obs, hidden, hidden, 2]
    ws = tuple(rng.normal(0, 0.5, (a, b)) for a, b in zip(sizes[:-1], sizes[1:]))
    bs = tuple(rng.normal(0, 0.1, b) for b in sizes[1:])
    m = {"observation": "command_error", "action_period_s": 0.01, "axes": {"roll": "policy", "pitch": "policy", "yaw": "fixed"}}
    m.update(meta or {})
    return ActorNetwork(ws, bs, np.zeros(n_obs), np.ones(n_obs), 10.0, 1e-8, np.array([12.0, 10.0]), np.array([20.0, 45.0]), m)


def write_policy(d, actor: ActorNetwork) -> None:
    d.mkdir(parents=True, exist_ok=True)
    actor.save(d / "actor.npz")
    (d / "card.json").write_text(json.dumps({"name": d.name}))
    (d / "card.md").write_text("# card\n")


FIXED = ((12.0, 22.2), (12.0, 22.2), (2.0, 10.0))


def test_round_trip_and_scheduler_matches_reference(tmp_path):
    actor = make_actor()
    write_policy(tmp_path / "p", actor)
    _, loaded, card = load_policy(tmp_path / "p")
    assert card["name"] == "p"
    obs = np.array([[0.1, 0.02], [0.0, -0.01]])
    sched = PolicyScheduler(loaded, FIXED, 1e-3)
    assert np.allclose(sched.infer(obs.copy()), actor.gains(obs), atol=1e-12)
    g = sched.gains((0.0, 0.1, 0.0), (-0.01, 0.02, 0.0))
    assert g[2] is None
    assert g[1] == pytest.approx(tuple(actor.gains(obs[0])))
    assert 12.0 <= g[0][0] <= 20.0 and 10.0 <= g[0][1] <= 45.0
    # held for action_period_s = 10 control steps
    assert sched.repeat == 10
    for _ in range(9):
        assert sched.gains((0.0, 0.5, 0.0), (0.0, 0.3, 0.0)) == g
    assert sched.gains((0.0, 0.5, 0.0), (0.0, 0.3, 0.0)) != g


def test_non_finite_action_falls_back_and_is_counted():
    sched = PolicyScheduler(make_actor(), FIXED, 1e-3)
    g = sched.gains((0.0, math.nan, 0.0), (0.0, 0.0, 0.0))
    assert g[1] == FIXED[1] and g[0] != FIXED[0]
    assert sched.fallback_count == 1


@pytest.mark.parametrize(
    "damage", ["missing_dir", "missing_actor", "garbage", "missing_key", "bad_shape", "missing_card", "bad_card"]
)
def test_corrupt_or_missing_policy_raises_policy_error(tmp_path, damage):
    d = tmp_path / "p"
    actor = make_actor()
    if damage != "missing_dir":
        write_policy(d, actor)
    if damage == "missing_actor":
        (d / "actor.npz").unlink()
    elif damage == "garbage":
        (d / "actor.npz").write_bytes(b"not a zip at all")
    elif damage == "missing_key":
        with np.load(d / "actor.npz") as z:
            data = {k: z[k] for k in z.files if k != "obs_var"}
        np.savez(d / "actor.npz", **data)
    elif damage == "bad_shape":
        with np.load(d / "actor.npz") as z:
            data = {k: z[k] for k in z.files}
        data["w1"] = data["w1"][:3]
        np.savez(d / "actor.npz", **data)
    elif damage == "missing_card":
        (d / "card.json").unlink()
    elif damage == "bad_card":
        (d / "card.json").write_text("{not json")
    with pytest.raises(PolicyError) as info:
        load_policy(d)
    assert "\n" not in str(info.value)


def test_shipped_policy_gives_finite_in_bounds_actions():
    d = default_policy_dir()
    if not d.is_dir():
        pytest.skip("no shipped policy")
    from sitl_bridge.builders import make_controller
    from sitl_bridge.config import load_scenario

    sc = load_scenario("paper-step")
    sched = load_scheduler(None, sc)
    make_controller(sc, "ddpg-adrc", sched)  # binds it: an "extended" actor reads the ESO state
    lo, hi = sched.actor.action_low, sched.actor.action_high
    rng = np.random.default_rng(0)
    for _ in range(200):
        sched.reset()
        c = rng.uniform(-0.5, 0.5, 3)
        e = rng.uniform(-0.5, 0.5, 3)
        g = sched.gains(tuple(c), tuple(e))
        for ax in sched.axes:
            assert np.all(np.isfinite(g[ax])) and lo[0] <= g[ax][0] <= hi[0] and lo[1] <= g[ax][1] <= hi[1]
    assert sched.fallback_count == 0
    assert load_actor(d).n_obs in (2, 3, 7)


def _python_forward(sched: PolicyScheduler, row: tuple[float, ...]) -> tuple[float, float]:
    """The compiled pass's definition in Python floats (IEEE doubles): clip, then per output unit
    sum_i x_i * W[i, j] from i = 0 upwards (a multiply, then an add), ReLU between layers."""
    x = [lo if v < lo else hi if v > hi else v for v, lo, hi in zip(row, sched._obs_lo, sched._obs_hi)] + [1.0]
    last = len(sched._folded) - 1
    for k, m in enumerate(sched._folded):
        w = m.tolist()
        y = []
        for j in range(len(w[0])):
            acc = 0.0
            for i, xi in enumerate(x):
                acc = acc + xi * w[i][j]
            y.append(0.0 if k < last and acc < 0.0 else acc)
        x = y
    span = 0.5 * (sched.actor.action_high - sched.actor.action_low)
    lo = sched.actor.action_low
    return (float(lo[0] + span[0]) + float(span[0]) * math.tanh(x[0]), float(lo[1] + span[1]) + float(span[1]) * math.tanh(x[1]))


@pytest.mark.parametrize("hidden", [1, 7, 8, 15, 16, 64])
def test_compiled_forward_is_the_fixed_order_sum_bit_for_bit(hidden):
    # widths below, at and between the 8-output SIMD blocks: the block path and the tail path
    # must both be the plain sequential sum (so a policy flies the same bits on any CPU and BLAS)
    actor = make_actor(seed=hidden, n_obs=3, hidden=hidden, meta={"observation": "command_error_rate"})
    sched = PolicyScheduler(actor, FIXED, 1e-3)
    rng = np.random.default_rng(1)
    for row in rng.normal(0.0, 2.0, (50, 3)).tolist():
        row[0] = 40.0 if row[0] > 3.0 else row[0]  # some beyond the clip
        got = sched._core.forward(tuple(row))
        assert got == _python_forward(sched, tuple(row))
        assert got == pytest.approx(tuple(actor.gains(np.array(row))), rel=1e-12)


@pytest.mark.parametrize("name", ["ddpg-adrc", "ddpg-adrc-realistic"])
def test_shipped_policies_compiled_pass_is_the_fixed_order_sum(name):
    _, actor, _ = load_policy(name)
    sched = PolicyScheduler(actor, FIXED, 1e-3)
    rng = np.random.default_rng(2)
    obs = rng.normal(size=(20, actor.n_obs)) * np.sqrt(actor.obs_var) + actor.obs_mean
    for row in obs.tolist():
        assert sched._core.forward(tuple(row)) == _python_forward(sched, tuple(row))


def test_compiled_pass_keeps_nan_and_refuses_bad_input():
    sched = PolicyScheduler(make_actor(), FIXED, 1e-3)
    b, wc = sched._core.forward((math.nan, 0.0))
    assert math.isnan(b) and math.isnan(wc)  # ReLU and clipping let NaN through: the fallback sees it
    assert sched._core.decide([(math.nan, 0.0), (0.0, 0.01)])[0] is None
    with pytest.raises(ValueError, match="expected 2"):
        sched._core.forward((0.0, 0.0, 0.0))
    with pytest.raises(TypeError):
        sched._core.decide([[0.0, 0.0]])  # rows are tuples (what the scheduler builds)
    b, wc = sched._core.forward((math.inf, 0.0))  # an infinite input is clipped like any other
    assert math.isfinite(b) and math.isfinite(wc)


def test_compiled_pass_takes_read_only_matrices():
    from sitl_bridge.core._kernels import PolicyCore

    sched = PolicyScheduler(make_actor(), FIXED, 1e-3)
    layers = [m.copy() for m in sched._folded]
    for m in layers:
        m.flags.writeable = False  # e.g. arrays memory-mapped from a read-only actor.npz
    span = 0.5 * (sched.actor.action_high - sched.actor.action_low)
    mid = tuple(float(v) for v in sched.actor.action_low + span)
    core = PolicyCore(layers, sched._obs_lo, sched._obs_hi, tuple(float(v) for v in span), mid)
    assert core.forward((0.1, 0.02)) == sched._core.forward((0.1, 0.02))
    with pytest.raises(ValueError, match="inputs"):
        PolicyCore(layers[1:], sched._obs_lo, sched._obs_hi, (1.0, 1.0), (1.0, 1.0))
