"""The summary's figures a chunk at a time (issue 22: a long flight's summary in bounded memory).

Fed the whole trace at once, :class:`FlightFigures` gives bit for bit what the summary computed
before (the formulas of ``RunResult`` at 12de95d, written out below over the whole arrays);
fed in chunks of any size, the same to float rounding; the oscillation window is capped.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from sitl_bridge.core.figures import FlightFigures
from sitl_bridge.core.metrics import (
    band_power,
    control_rate_rms,
    paper_metrics,
    quiet_oscillation,
    rewards,
    settled_from_s,
    time_at_limit,
    tracking_metrics,
)

DT = 1e-3
TOP = 800.0


def _trace(rng: np.random.Generator, n: int) -> dict[str, np.ndarray]:
    """A step response with ringing, noise, a yaw wrap, rotor commands at the limits now and then."""
    t = np.arange(n) * DT
    cmd = np.zeros((n, 3))
    cmd[t >= 0.5, 1] = math.radians(10.0)
    cmd[t >= 2.0, 1] = math.radians(8.0)
    cmd[:, 2] = math.pi - 0.01  # near the wrap
    att = cmd - 0.05 * np.exp(-t / 0.3)[:, None] * np.cos(2 * math.pi * 7.0 * t)[:, None]
    att += rng.normal(scale=1e-3, size=(n, 3))
    att[:, 2] = (att[:, 2] + math.pi) % (2 * math.pi) - math.pi  # attitude wrapped, command not
    att[t > 3.0, 0] += 0.02 * np.sin(2 * math.pi * 5.0 * t[t > 3.0])  # a sustained roll oscillation
    u = rng.normal(size=(n, 3)).cumsum(axis=0) * 1e-2
    motors = 530.0 + rng.normal(scale=30.0, size=(n, 4)) + 40.0 * np.sin(2 * math.pi * 25.0 * t)[:, None]
    motors[::97, 0] = TOP
    motors[::131, 2] = 0.0
    return {"t": t, "cmd": cmd, "e": _wrap(cmd - att), "u": u, "motors": motors}


def _wrap(e: np.ndarray) -> np.ndarray:
    e = e.copy()
    e[:, 2] = (e[:, 2] + math.pi) % (2 * math.pi) - math.pi
    return e


def _old_summary(tr: dict[str, np.ndarray], axes: tuple[int, ...]) -> dict:
    """The figures as ``RunResult`` computed them before issue 22 (whole arrays)."""
    t, e, u, motors = tr["t"], tr["e"], tr["u"], tr["motors"]
    rate = control_rate_rms(u, DT)
    _, any_at = time_at_limit(motors, 0.0, TOP, tolerance=1e-6)
    osc = {i: quiet_oscillation(t, e[:, i], tr["cmd"][:, i]) for i in axes}  # the whole trace's quiet windows
    return {
        "metrics": {i: tracking_metrics(t, e[:, i], DT) for i in axes},
        "paper": {i: paper_metrics(t, e[:, i], DT) for i in axes},
        "reward": float(rewards(e).sum()),
        "du": rate,
        "power": float(band_power(motors, DT).sum()),
        "at_limit": any_at,
        "osc": osc,
    }


def _new_summary(tr: dict[str, np.ndarray], axes: tuple[int, ...], chunk: int | None, **kw) -> dict:
    n = len(tr["t"])
    fig = FlightFigures(n, DT, axes, TOP, **kw)
    step = chunk or n
    for a in range(0, n, step):
        s = slice(a, a + step)
        fig.add(tr["t"][s], tr["e"][s], tr["cmd"][s], tr["u"][s], tr["motors"][s])
    eff = fig.effort(("roll", "pitch", "yaw"))
    return {
        "metrics": fig.metrics(),
        "paper": fig.paper_metrics(),
        "reward": fig.reward_sum(),
        "du": np.array(list(eff["du_dt_rms"].values())),
        "power": eff["motor_power_above_10hz"],
        "at_limit": eff["time_at_motor_limit"],
        "osc": {i: fig.oscillation(i) for i in axes},
    }


AXES3 = (0, 1, 2)


def test_one_chunk_is_bit_for_bit_the_old_summary() -> None:
    tr = _trace(np.random.default_rng(1), 5000)
    old, new = _old_summary(tr, AXES3), _new_summary(tr, AXES3, None)
    assert new["metrics"] == old["metrics"] and new["paper"] == old["paper"]
    assert new["reward"] == old["reward"] and new["power"] == old["power"] and new["at_limit"] == old["at_limit"]
    assert np.array_equal(new["du"], old["du"])
    for i in AXES3:
        assert np.array_equal(np.array(new["osc"][i]), np.array(old["osc"][i]), equal_nan=True)
    assert old["osc"][0].detected and not old["osc"][1].detected  # the trace has both cases
    assert 0.0 < old["at_limit"] < 0.05 and old["power"] > 100.0


@pytest.mark.parametrize("chunk", [1, 7, 499, 500, 1000, 1001, 4096])
def test_chunks_of_any_size_give_the_old_summary_to_rounding(chunk: int) -> None:
    tr = _trace(np.random.default_rng(2), 5000 if chunk > 1 else 2100)
    old, new = _old_summary(tr, AXES3), _new_summary(tr, AXES3, chunk)
    for i in AXES3:
        assert np.allclose(new["metrics"][i], old["metrics"][i], rtol=1e-12, atol=0.0)
        assert np.allclose(new["paper"][i], old["paper"][i], rtol=1e-12, atol=0.0)
        assert np.allclose(np.array(new["osc"][i]), np.array(old["osc"][i]), rtol=1e-9, equal_nan=True)
        assert new["osc"][i].detected == old["osc"][i].detected
    assert new["reward"] == pytest.approx(old["reward"], rel=1e-12)
    assert np.allclose(new["du"], old["du"], rtol=1e-12) and new["at_limit"] == old["at_limit"]
    assert new["power"] == pytest.approx(old["power"], rel=1e-12)


def test_effort_is_nan_for_a_short_or_nonfinite_control() -> None:
    tr = _trace(np.random.default_rng(3), 3000)
    tr["u"][1234, 1] = math.nan
    new = _new_summary(tr, (1,), 1000)
    assert np.all(np.isnan(new["du"])) and math.isnan(new["power"])
    short = _new_summary(_trace(np.random.default_rng(3), 15), (1,), None)
    assert math.isnan(short["at_limit"])


def test_the_oscillation_window_is_capped_and_an_empty_trace_has_no_figures() -> None:
    tr = _trace(np.random.default_rng(4), 6000)
    capped = _new_summary(tr, (0,), 1000, max_window_s=1.5)["osc"][0]
    # the cap: the last 1.5 s (from 4.5 s), its quiet windows opening no earlier than the
    # settling time after the last command change before it (1.0 s), not the whole flight's
    settled = settled_from_s(tr["t"], tr["cmd"][:, 0])
    assert settled == pytest.approx(1.0)
    x = 4.5 - 1.0  # the instant break that opens the tail's first window at 4.5 s
    want = quiet_oscillation(tr["t"][-1500:], tr["e"][-1500:, 0], tr["cmd"][-1500:, 0], ((x, x),))
    assert np.array_equal(np.array(capped), np.array(want), equal_nan=True)
    assert capped.start_s >= 4.5 - 1e-9 and capped.detected
    whole = quiet_oscillation(tr["t"], tr["e"][:, 0], tr["cmd"][:, 0])
    assert whole.start_s < 4.5  # without the cap an earlier window is judged
    empty = FlightFigures(0, DT, (1,), TOP)
    assert not empty.oscillation(1).detected and empty.metrics()[1].itae == 0.0
    assert math.isnan(empty.effort(("roll", "pitch", "yaw"))["motor_power_above_10hz"])
