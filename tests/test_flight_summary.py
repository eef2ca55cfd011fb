"""The end of an ``up`` flight in bounded memory (issue 22): the summary from the row files a chunk at a time.

``summarize_flight`` gives the summary that ``merge_flight(...).summary()`` (the whole merged
trace in memory, the way before) gives, to float rounding, on row files with every oddity
the merge handles (gaps, repeats, a restarted autopilot, MAVLink's us jitter); its peak
memory (tracemalloc) for 10N steps is that for N, while the old way's grows tenfold; the
streamed plot lines and trace.csv are those of the whole trace.
"""

from __future__ import annotations

import dataclasses
import gc
import math
import tracemalloc

import numpy as np
import pytest

from sitl_bridge.config import load_scenario
from sitl_bridge.output import Envelope, PlotLines, TraceCsvWriter, envelope, write_trace_csv
from sitl_bridge.results import COLUMN_INDEX, CONTROL_INDEX, TRACE_COLUMNS, RowLog, RunResult, columns
from sitl_bridge.transport.launch import FlightPlan, merge_flight, summarize_flight

N_COL = len(TRACE_COLUMNS)


def _plan(tmp_path, duration_s: float = 5.0) -> FlightPlan:
    sc = dataclasses.replace(load_scenario("paper-step"), duration_s=duration_s)
    return FlightPlan(sc, None, None, record_dir=tmp_path, transport="mavlink-up")


def _write_flight(plan: FlightPlan, n: int, seed: int = 0, block: int = 50_000, gaps: bool = True) -> None:
    """Row files of an n-step flight: the simulator's, and two autopilots' (the second after a restart);
    with ``gaps``, steps no autopilot answered."""
    rng = np.random.default_rng(seed)
    dt = plan.scenario.sim.control_dt_s
    sim, first, second = RowLog(plan.sim_rows), RowLog(plan.controller_rows(0)), RowLog(plan.controller_rows(1))
    restart = n // 2
    for k0 in range(0, n, block):
        k = np.arange(k0, min(n, k0 + block))
        t = k * dt
        rows = np.full((len(k), N_COL), np.nan)
        rows[:, 0] = t
        for c in ("roll_rad", "pitch_rad", "yaw_rad"):
            rows[:, COLUMN_INDEX[c]] = 0.01 * np.sin(2 * math.pi * 3.0 * t) + rng.normal(scale=1e-3, size=len(k))
        for c in SIM_ONLY:
            rows[:, COLUMN_INDEX[c]] = rng.normal(size=len(k))
        for i in range(1, 5):
            rows[:, COLUMN_INDEX[f"motor{i}_cmd_rad_s"]] = 530.0 + rng.normal(scale=20.0, size=len(k))
        rows[:: 89, COLUMN_INDEX["motor2_cmd_rad_s"]] = 0.0
        sim.append(rows)
        ctrl = np.full((len(k), N_COL), np.nan)
        ctrl[:, 0] = t + rng.uniform(-4e-7, 4e-7, len(k))  # MAVLink's us rounding
        ctrl[:, CONTROL_INDEX] = rng.normal(scale=0.01, size=(len(k), len(CONTROL_INDEX)))
        ctrl[:, COLUMN_INDEX["pitch_cmd_rad"]] = np.where(t < 2.0, math.radians(10.0), math.radians(8.0))
        keep = ((k % 101) != 7) | (not gaps)  # steps never answered
        before, after = keep & (k < restart + 40), keep & (k >= restart)  # the two overlap by 40 steps
        dup = before & (k % 13 == 0)  # resent states answered twice
        first.append(np.concatenate([ctrl[before], ctrl[dup]])[np.argsort(np.concatenate([k[before], k[dup]]), kind="stable")])
        second.append(ctrl[after])
    for f in (sim, first, second):
        f.close()


SIM_ONLY = ("p_rad_s", "q_rad_s", "r_rad_s", "north_m", "east_m", "alt_m", "vd_m_s", "motor1_rad_s", "dist_y_nm")


def _close(a, b, path: str = "") -> None:
    """Equal documents, floats to 1e-9 relative (sums added in another order)."""
    if isinstance(a, dict):
        assert a.keys() == b.keys(), path
        for k in a:
            _close(a[k], b[k], f"{path}.{k}")
    elif isinstance(a, float) and isinstance(b, float):
        assert (math.isnan(a) and math.isnan(b)) or a == pytest.approx(b, rel=1e-9, abs=1e-12), (path, a, b)
    else:
        assert a == b, (path, a, b)


@pytest.mark.parametrize("gaps", [True, False])
def test_the_streamed_summary_is_the_merged_one(tmp_path, gaps: bool) -> None:
    plan = _plan(tmp_path, 30.0)
    _write_flight(plan, 30_000, block=7_000, gaps=gaps)
    old = merge_flight(plan, 2)
    lines = PlotLines(30_000, plan.scenario.commanded_axes)
    new = summarize_flight(plan, 2, consumers=(lines,), chunk_rows=4_096)
    assert new.trace["t_s"].shape == (0,) and new.steps == 30_000 == old.steps
    assert new.extra["missing_controller_rows"] == old.extra["missing_controller_rows"] == (297 if gaps else 0)
    a, b = old.summary(), new.summary()
    _close(a, b)
    if not gaps:  # a step without its control has no command nor du/dt: NaN figures then, in both
        assert a["effort"]["time_at_motor_limit"] > 0.0 and a["effort"]["motor_power_above_10hz"] > 100.0
        assert a["metrics"]["pitch"]["itae"] > 0.0 and a["paper_metrics"]["reward"] != 0.0
    # the same, kept: the merged trace itself
    kept = summarize_flight(plan, 2, keep_trace=True, chunk_rows=999)
    for c in TRACE_COLUMNS:
        assert np.array_equal(kept.trace[c], old.trace[c], equal_nan=True), c
    # the plot's lines, streamed, are the envelope of the whole columns
    for c, env in lines.lines.items():
        want = envelope(old.trace["t_s"], old.trace[c])
        assert all(np.array_equal(x, y, equal_nan=True) for x, y in zip(env.line(), want)), c


def _peak_bytes(fn) -> int:
    gc.collect()
    tracemalloc.start()
    try:
        fn()
        return tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()


def test_the_streamed_summary_needs_the_same_memory_for_ten_times_the_steps(tmp_path) -> None:
    """Peak memory (tracemalloc) of the end-of-flight summary at N and 10N steps: flat; the old way's grows ~10x."""
    n = 20_000
    import scipy.signal  # noqa: F401 - imported before measuring: its import is not the summary's memory

    peaks, old_peaks = [], []
    for steps in (n, 10 * n):
        d = tmp_path / str(steps)
        d.mkdir()
        plan = _plan(d, steps * 1e-3)
        _write_flight(plan, steps)

        def streamed(plan: FlightPlan = plan, steps: int = steps) -> None:
            lines = PlotLines(steps, plan.scenario.commanded_axes)
            summarize_flight(plan, 2, consumers=(lines,), max_window_s=2.0).summary()

        peaks.append(_peak_bytes(streamed))
        old_peaks.append(_peak_bytes(lambda plan=plan: merge_flight(plan, 2).summary()))
    assert peaks[1] < 1.15 * peaks[0], peaks  # flat within 15 %
    assert peaks[1] < 15e6, peaks  # a few 4096-row chunks and the 2 s window (measured 10 MB)
    assert old_peaks[1] > 8 * old_peaks[0] and old_peaks[1] > 5 * peaks[1], old_peaks  # what it replaces


def test_envelope_in_chunks_is_the_envelope_of_the_whole_line() -> None:
    rng = np.random.default_rng(5)
    for n in (10, 8000, 8001, 20_000, 123_457):
        t = np.arange(n) * 1e-3
        y = rng.normal(size=n).cumsum()
        y[rng.integers(0, n, 3)] = np.nan
        want = envelope(t, y)
        for chunk in (1_000, 3_333, n):
            env = Envelope(n)
            for a in range(0, n, chunk):
                env.add(t[a : a + chunk], y[a : a + chunk])
            got = env.line()
            assert all(np.array_equal(g, w, equal_nan=True) for g, w in zip(got, want)), (n, chunk)
    assert len(want[0]) <= 8000 + 2 * 1000


def test_trace_csv_in_chunks_is_the_trace_csv_of_the_whole(tmp_path) -> None:
    rng = np.random.default_rng(6)
    n = 20_000
    rows = rng.normal(size=(n, N_COL))
    rows[:, 0] = np.arange(n) * 1e-3
    rows[::5, 4] = np.nan
    result = RunResult("s", "adrc", 1e-3, columns(rows), n * 1e-3, 1.0, False)
    for every in (1, 20):
        write_trace_csv(result, tmp_path / "whole.csv", every)
        w = TraceCsvWriter(tmp_path / "chunks.csv", every)
        for a in range(0, n, 3_001):
            w.add(rows[a : a + 3_001])
        w.close()
        assert (tmp_path / "chunks.csv").read_bytes() == (tmp_path / "whole.csv").read_bytes()
        assert (tmp_path / "whole.csv").read_text().count("\n") == 1 + n // every


def test_a_controller_row_later_than_its_chunk_is_counted_not_lost_silently(tmp_path) -> None:
    """Rows come in step order from a lockstep or loopback link; one out of order by more than a
    chunk cannot be merged once its chunk is summarised: it is counted (and said in the faults)."""
    plan = _plan(tmp_path, 3.0)
    dt = plan.scenario.sim.control_dt_s
    sim = np.full((3000, N_COL), np.nan)
    sim[:, 0] = np.arange(3000) * dt
    sim[:, COLUMN_INDEX["pitch_rad"]] = 0.0
    ctrl = np.full((3000, N_COL), np.nan)
    ctrl[:, 0] = sim[:, 0]
    ctrl[:, CONTROL_INDEX] = 0.5
    order = np.arange(3000)
    order = np.concatenate([order[:100], order[101:2500], [100], order[2500:]])  # step 100 arrives 2400 rows late
    for path, rows in ((plan.sim_rows, sim), (plan.controller_rows(0), ctrl[order])):
        f = RowLog(path)
        f.append(rows)
        f.close()
    new = summarize_flight(plan, 1, keep_trace=True, chunk_rows=512)
    assert new.extra["missing_controller_rows"] == 1
    assert "1 autopilot rows out of order, not merged" in new.extra["process_faults"]
    assert np.isnan(new.trace["pitch_cmd_rad"][100]) and np.all(new.trace["pitch_cmd_rad"][101:] == 0.5)
    old = merge_flight(plan, 1)  # the whole-trace merge takes it wherever it is
    assert old.extra["missing_controller_rows"] == 0


def test_trace_csv_writer_that_cannot_start_raises_at_close_only(tmp_path) -> None:
    (tmp_path / "trace.csv").mkdir()  # a folder where the file goes
    w = TraceCsvWriter(tmp_path / "trace.csv")
    w.add(np.zeros((10, N_COL)))  # the other consumers of the chunks go on
    with pytest.raises(IsADirectoryError):
        w.close()
    assert [p.name for p in tmp_path.iterdir()] == ["trace.csv"]  # no temporary left
