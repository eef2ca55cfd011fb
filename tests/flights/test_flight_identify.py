"""Identification: recovers b where the truth is known (our own run), refuses where it is not."""

from __future__ import annotations

import json
import math
import re
import subprocess
import sys

import numpy as np
import pytest
from conftest import ALL_LOGS, ARDU_BIN, BF_AR8, BF_GECKO, PX4_S250, PX4_SITL, log_path

from sitl_bridge.core.params import NOMINAL
from sitl_bridge.flights import FlightLogError
from sitl_bridge.flights import instrumental as iv
from sitl_bridge.flights.commands import identify_log
from sitl_bridge.flights.identify import identify_arrays, identify_flight, identify_trace_csv, savgol
from sitl_bridge.flights.model import sitl_bridge_mixer

B_TRUE = NOMINAL.b_pitch  # l / Jyy = 13.92 (rad/s^2)/N


@pytest.fixture(scope="module")
def paper_step_trace(tmp_path_factory):
    """trace.csv of `sitl-bridge run paper-step --controller adrc` (the stable CLI path)."""
    out = tmp_path_factory.mktemp("paper-step")
    cmd = [sys.executable, "-m", "sitl_bridge", "run", "paper-step", "--controller", "adrc", "--out", str(out)]
    subprocess.run(cmd, check=True, capture_output=True, timeout=300)
    return out / "trace.csv"


@pytest.mark.parametrize("motors", ["command", "actual"])
@pytest.mark.slow
def test_pitch_b_within_5_percent_on_our_trace(paper_step_trace, motors) -> None:
    r = identify_trace_csv(paper_step_trace, motors=motors)
    p = r.axes["pitch"]
    assert p.identifiable, p.reason
    assert p.b == pytest.approx(B_TRUE, rel=0.05)
    assert p.r2 > 0.99 and p.b_unit == "N" and p.rate_hz == pytest.approx(1000.0)
    if motors == "command":
        assert p.tau_s == pytest.approx(NOMINAL.rotor_time_constant_s, abs=0.0025)  # the rotor lag
    else:
        assert p.tau_s <= 0.0025  # actual rotor speeds: lag already applied
    # paper-step excites pitch only
    for a in ("roll", "yaw"):
        assert not r.axes[a].identifiable and "excitation too small" in r.axes[a].reason


@pytest.mark.slow
def test_identify_log_writes_json_and_toml(paper_step_trace, tmp_path) -> None:
    out = tmp_path / "identify.json"
    d = identify_log(str(paper_step_trace), ("roll", "pitch", "yaw"), out)
    assert set(d) == {"roll", "pitch", "yaw"}
    assert {"b", "r2", "delay_s", "tau_s", "disturbance", "identifiable", "reason"} <= set(d["pitch"])
    assert json.loads(out.read_text())["pitch"]["b"] == pytest.approx(d["pitch"]["b"])
    toml = (tmp_path / "identify.toml").read_text()
    try:
        import tomllib
    except ModuleNotFoundError:  # Python 3.10
        import tomli as tomllib
    cfg = tomllib.loads(toml)
    assert cfg["controller"]["b"] == pytest.approx(d["pitch"]["b"], rel=1e-3)
    assert cfg["payload"]["inertia_scale"] == pytest.approx(B_TRUE / d["pitch"]["b"], rel=1e-3)
    with pytest.raises(FlightLogError, match="roll: not identifiable"):
        identify_log(str(paper_step_trace), ("roll",), tmp_path / "r.json")
    with pytest.raises(FlightLogError, match="not identifiable"):
        identify_log(str(paper_step_trace), ("roll", "pitch"), tmp_path / "s.json", strict=True)


@pytest.mark.parametrize(
    ("name", "reason"),
    [
        (ARDU_BIN, "multi-step prediction too poor"),  # 50 Hz gyro and motors: the multi-step fit, R^2 0.01-0.02
        (PX4_SITL, "multi-step prediction too poor|excitation too small on yaw"),  # 10 Hz motors
        (PX4_S250, "no motor outputs"),
        ("px4-auav-x21-handheld.ulg", "did not fly"),
        ("arducopter-3.4-ground.tlog", "did not fly"),
    ],
)
def test_refuses_on_the_shipped_real_logs(flight, tmp_path, name, reason) -> None:
    r = identify_flight(flight(name))
    for a in ("roll", "pitch", "yaw"):
        assert not r.axes[a].identifiable and r.axes[a].b is None
        assert r.axes[a].reason.startswith("not identifiable") and re.search(reason, r.axes[a].reason)
    with pytest.raises(FlightLogError, match="not identifiable") as info:
        identify_log(str(log_path(name)), out_path=tmp_path / "identify.json")
    assert "\n" not in str(info.value)
    assert not json.loads((tmp_path / "identify.json").read_text())["pitch"]["identifiable"]


def test_forced_past_the_rate_check_the_fit_is_still_refused(flight) -> None:
    """Even with the rate floor removed, decimated closed-loop data give a poor R^2."""
    r = identify_flight(flight(ARDU_BIN), min_rate_hz=0.0, method="derivative")
    for a in ("roll", "pitch", "yaw"):
        ax = r.axes[a]
        assert not ax.identifiable
        assert ax.r2 is None or ax.r2 < 0.7, (a, ax.r2, ax.reason)


def test_wrong_sign_and_low_rate_are_refused() -> None:
    rng = np.random.default_rng(0)
    dt, n, b, tau = 0.002, 5000, 20.0, 0.01
    t = np.arange(n) * dt
    mixer = sitl_bridge_mixer()
    hover = 528.0
    dw = 30.0 * np.sign(np.sin(2 * np.pi * 0.7 * t)) + 10 * rng.standard_normal(n)
    motors = np.column_stack([hover - dw, hover - dw, hover + dw, hover + dw])  # pitch only
    u = motors**2 @ mixer.coefficients("pitch") * mixer.ct
    ul = np.zeros(n)
    for k in range(1, n):
        ul[k] = ul[k - 1] + (1 - np.exp(-dt / tau)) * (u[k] - ul[k - 1])
    q = np.cumsum(b * ul + 0.3) * dt + 1e-4 * rng.standard_normal(n)
    rates = np.column_stack([np.zeros(n), q, np.zeros(n)])
    ok = identify_arrays(t, rates, motors, mixer, ("pitch",))
    assert ok.axes["pitch"].identifiable and ok.axes["pitch"].b == pytest.approx(b, rel=0.03)
    assert ok.axes["pitch"].tau_s == pytest.approx(tau, abs=0.003)
    assert ok.axes["pitch"].disturbance == pytest.approx(0.3, abs=0.2)
    flipped = identify_arrays(t, -rates, motors, mixer, ("pitch",))
    assert "wrong sign" in flipped.axes["pitch"].reason
    slow = identify_arrays(t[::20], rates[::20], motors[::20], mixer, ("pitch",), method="derivative")
    assert "gyro at 25 Hz and actuator outputs at 25 Hz < 200 Hz" in slow.axes["pitch"].reason
    # at 25 Hz the multi-step prediction fit takes over, and says how sure it is
    ms = identify_arrays(t[::20], rates[::20], motors[::20], mixer, ("pitch",)).axes["pitch"]
    assert ms.method == "multistep" and ms.identifiable, ms.reason
    assert ms.b == pytest.approx(b, rel=0.1) and ms.b_ci95[0] < ms.b < ms.b_ci95[1]
    unrelated = np.column_stack([np.zeros(n), np.cumsum(rng.standard_normal(n)) * 0.05, np.zeros(n)])
    poor = identify_arrays(t, unrelated, motors, mixer, ("pitch",))
    assert not poor.axes["pitch"].identifiable and "R^2" in poor.axes["pitch"].reason


def test_savgol_derivative_of_a_parabola_is_exact() -> None:
    t = np.arange(100) * 0.01
    d = savgol(3 * t**2, 11, 2, 1, 0.01)
    assert np.allclose(d[5:-5], 6 * t[5:-5])
    assert np.isnan(d[:5]).all()


@pytest.mark.parametrize("name", ALL_LOGS)
def test_identify_never_raises_anything_else(flight, name) -> None:
    identify_flight(flight(name), ("pitch",))


def _identify_cli(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "sitl_bridge", "identify", *args], capture_output=True, text=True,
                          timeout=300)  # fmt: skip


def test_identify_cli_exit_status_and_one_refusal_each(paper_step_trace, tmp_path) -> None:
    # pitch identified, roll not: the files hold pitch, exit 0 with a warning naming roll
    out = tmp_path / "some.json"
    r = _identify_cli(str(paper_step_trace), "--axis", "roll", "--axis", "pitch", "--out", str(out))
    assert r.returncode == 0, r.stderr
    assert "roll: not identifiable: " in r.stdout and "not identifiable: not identifiable" not in r.stdout + r.stderr
    assert "WARNING" in r.stderr and "roll not identifiable" in r.stderr
    assert json.loads(out.read_text())["pitch"]["identifiable"] is True
    # --strict: any refused axis is exit 2, the files still written
    r = _identify_cli(str(paper_step_trace), "--axis", "roll", "--axis", "pitch", "--out", str(tmp_path / "s.json"),
                      "--strict")  # fmt: skip
    err = [line for line in r.stderr.splitlines() if line.startswith("sitl-bridge: error")]
    assert r.returncode == 2 and len(err) == 1 and err[0].count("not identifiable") == 1 and "Traceback" not in r.stderr
    assert (tmp_path / "s.json").is_file()
    # none identified: exit 2 without --strict
    r = _identify_cli(str(paper_step_trace), "--axis", "roll", "--out", str(tmp_path / "r.json"))
    assert r.returncode == 2 and "not identifiable: not identifiable" not in r.stderr


def _decimated_trace(src, dst, step: int) -> None:
    """Every ``step``-th row of a trace.csv (what a log at a lower rate holds: snapshots)."""
    lines = src.read_text().splitlines()
    dst.write_text("\n".join([lines[0], *lines[1::step]]) + "\n")


def test_decimated_to_50_hz_the_multistep_fit_agrees_with_the_full_rate_fit(paper_step_trace, tmp_path) -> None:
    """Issue 19 check: a high-rate log decimated to 50 Hz gives the full-rate b within 15 %.

    The shipped high-rate logs (Betaflight, 500 Hz / 1 kHz) are refused at full rate (R^2 0.3-0.5
    for both methods, acro flips), so the check runs on our own 1 kHz run."""
    full = identify_trace_csv(paper_step_trace, ("pitch",)).axes["pitch"]
    assert full.identifiable and full.method == "derivative"
    low = tmp_path / "trace-50hz.csv"
    _decimated_trace(paper_step_trace, low, 20)
    r = identify_trace_csv(low, ("roll", "pitch"))
    p = r.axes["pitch"]
    assert p.identifiable, p.reason
    assert p.method == "multistep" and p.rate_hz == pytest.approx(50.0)
    assert p.b == pytest.approx(full.b, rel=0.15)
    lo, hi = p.b_ci95
    assert lo < p.b < hi and hi - lo < 0.5 * p.b  # an interval, and a useful one
    # no excitation on roll: still refused, and it says why
    assert not r.axes["roll"].identifiable and "excitation too small on roll" in r.axes["roll"].reason
    # at 10 Hz the snapshots miss the step response: refused (no closed loop for a trace.csv)
    very_low = tmp_path / "trace-10hz.csv"
    _decimated_trace(paper_step_trace, very_low, 100)
    q = identify_trace_csv(very_low, ("pitch",)).axes["pitch"]
    assert not q.identifiable and q.b is None and q.b_ci95 is not None


def test_the_shipped_high_rate_logs_are_refused_at_full_rate_and_at_50_hz(flight) -> None:
    from dataclasses import replace

    from sitl_bridge.flights.model import Series

    f = flight(BF_AR8)
    for method in ("derivative", "multistep"):
        r = identify_flight(f, ("roll", "pitch"), method=method, closed_loop=False, instrumental=False)
        for a in ("roll", "pitch"):
            assert not r.axes[a].identifiable and "R^2" in r.axes[a].reason, (method, r.axes[a].reason)
    dec = {k: Series(s.name, s.t_s[::20], s.values[::20], s.unit, s.source, s.rate_hz / 20, s.columns)
           for k, s in f.series.items()}  # fmt: skip
    r = identify_flight(replace(f, series=dec), ("pitch",), closed_loop=False, instrumental=False)
    assert r.axes["pitch"].method == "multistep" and not r.axes["pitch"].identifiable


def _decimated(f, k: int):
    from dataclasses import replace

    from sitl_bridge.flights.model import Series

    return replace(f, series={n: Series(s.name, s.t_s[::k], s.values[::k], s.unit, s.source, s.rate_hz / k, s.columns)
                              for n, s in f.series.items()})  # fmt: skip


def test_the_ar8_log_decimated_to_50_hz_gives_the_full_rate_b(flight) -> None:
    """Issue 19: a shipped high-rate log decimated to 50 Hz gives the full-rate b within 15 %.
    The open-loop fits are refused (above); with the pilot's rate setpoint as instrument the
    1 kHz AR8 flight is identified at full rate and at 50 Hz (README: the figures)."""
    f = flight(BF_AR8)
    full = identify_flight(f, ("roll", "pitch"), closed_loop=False)
    low = identify_flight(_decimated(f, 20), ("roll",), closed_loop=False)
    for r, hz in ((full.axes["roll"], 1000.0), (full.axes["pitch"], 1000.0), (low.axes["roll"], 50.0)):
        assert r.identifiable and r.method == "instrumental", r.reason
        assert r.rate_hz == pytest.approx(hz, rel=0.01)
        lo, hi = r.b_ci95
        assert lo <= r.b <= hi and 0.5 * (hi - lo) <= iv.MAX_REL_CI * r.b
    assert low.axes["roll"].b == pytest.approx(full.axes["roll"].b, rel=0.15)
    # the logged differential per unit of Betaflight's PID sum / 1000: its mixer adds +-pid/1000 to
    # each normalised motor, so 4 sqrt(1/2) on a unit arm (TPA and mix scaling move it a little)
    assert full.axes["roll"].k_out == pytest.approx(4.0 * math.sqrt(0.5), rel=0.1)


def test_the_gecko_log_is_refused_for_a_weak_instrument(flight) -> None:
    """The Gecko's freestyle flight: the pilot's setpoint explains under 30 % of the band-limited
    differential (the rest is the PID answering propwash and disturbances), at full rate and at 50 Hz."""
    f = flight(BF_GECKO)
    for g, hz in ((f, 500.0), (_decimated(f, 10), 50.0)):
        r = identify_flight(g, ("roll", "pitch"), closed_loop=False)
        for a in ("roll", "pitch"):
            ax = r.axes[a]
            assert not ax.identifiable and ax.method == "instrumental" and ax.rate_hz == pytest.approx(hz, rel=0.01)
            assert f"weak instrument on {a}" in ax.reason and "R^2" in ax.reason, ax.reason
            share = float(ax.reason.split("the setpoint explains ")[1].split("%")[0])
            assert share < 100 * iv.MIN_FIRST_STAGE_R2
