"""Row files, the merge of the two processes' rows and the end-of-run outputs of a long flight.

The merge in pieces (``fill_control`` over chunks, as ``merge_flight`` does it) equals the
merge at once (``merge_records``) and the dictionary merge it replaced; ``read_rows`` with
columns equals the rows' columns; ``trace.csv`` is byte-identical to ``csv.writer`` of the
values' ``repr``; the plot envelope keeps every extreme of a long line.
"""

from __future__ import annotations

import csv
import math

import numpy as np
import pytest

from sitl_bridge.output import envelope, write_trace_csv
from sitl_bridge.results import (
    CONTROL_INDEX,
    CONTROL_READ_COLUMNS,
    TRACE_COLUMNS,
    RowLog,
    RunResult,
    fill_control,
    iter_rows,
    merge_records,
    read_rows,
)

DT = 1e-3
N_COL = len(TRACE_COLUMNS)


def _sides(rng: np.random.Generator, n: int) -> tuple[np.ndarray, np.ndarray]:
    """Simulator rows 0..n-1 and controller rows with gaps, repeats (a restart) and us jitter."""
    sim = rng.normal(size=(n, N_COL))
    sim[:, 0] = np.arange(n) * DT
    sim[:, CONTROL_INDEX] = np.nan
    ks = np.concatenate([np.arange(0, n, 1), np.arange(n // 3, n // 2), rng.integers(0, n, 50)])
    ks = ks[(ks % 97) != 5]  # steps the controller never answered
    ctrl = np.full((len(ks), N_COL), np.nan)
    ctrl[:, 0] = ks * DT + rng.uniform(-4e-7, 4e-7, len(ks))  # MAVLink's us rounding
    ctrl[:, CONTROL_INDEX] = rng.normal(size=(len(ks), len(CONTROL_INDEX)))
    return sim, ctrl


def _dict_merge(sim: np.ndarray, ctrl: np.ndarray) -> tuple[np.ndarray, int]:
    """The merge before issue 12's memory work: a dict of the last controller row per step."""
    rows = sim.copy()
    k_sim = np.rint(rows[:, 0] / DT).astype(np.int64)
    k_ctrl = np.rint(ctrl[:, 0] / DT).astype(np.int64)
    last = {int(k): i for i, k in enumerate(k_ctrl)}
    idx = np.array([last.get(int(k), -1) for k in k_sim])
    found = idx >= 0
    rows[np.ix_(found, CONTROL_INDEX)] = ctrl[np.ix_(idx[found], CONTROL_INDEX)]
    return rows, int((~found).sum())


def _bits(a: np.ndarray) -> np.ndarray:
    return np.ascontiguousarray(a, dtype=np.float64).view(np.int64)


def test_merge_in_pieces_equals_the_merge_at_once_and_the_old_one(tmp_path) -> None:
    rng = np.random.default_rng(3)
    sim, ctrl = _sides(rng, 5000)
    want, want_missing = _dict_merge(sim, ctrl)
    got, missing = merge_records(sim, ctrl, DT)
    assert np.array_equal(_bits(got), _bits(want)) and missing == want_missing > 0
    # what merge_flight does: the controller's file read back in chunks, filled in place
    log = RowLog(tmp_path / "ctrl.bin")
    log.append(ctrl)
    log.close()
    rows = sim.copy()
    found = np.zeros(len(rows), dtype=bool)
    chunks = list(iter_rows(tmp_path / "ctrl.bin", CONTROL_READ_COLUMNS, chunk_rows=777))
    assert len(chunks) > 5
    for part in chunks:
        found |= fill_control(rows, part[:, 0], part[:, 1:], DT)
    assert np.array_equal(_bits(rows), _bits(want))
    assert len(rows) - found.sum() == want_missing


def test_merge_of_nothing() -> None:
    sim, _ = _sides(np.random.default_rng(0), 10)
    rows, missing = merge_records(sim, None, DT)
    assert missing == 10 and np.array_equal(_bits(rows), _bits(sim))
    assert merge_records(sim[:0], None, DT)[1] == 0
    assert not fill_control(sim.copy(), np.zeros(0), np.zeros((0, len(CONTROL_INDEX))), DT).any()


def test_read_rows_whole_columns_and_a_torn_tail(tmp_path) -> None:
    rows = np.random.default_rng(1).normal(size=(1000, N_COL))
    path = tmp_path / "rows.bin"
    log = RowLog(path)
    log.append(rows)
    log.close()
    with open(path, "ab") as f:
        f.write(b"\x01" * 100)  # a torn last row (a killed writer)
    assert np.array_equal(read_rows(path), rows)
    assert np.array_equal(read_rows(path, 400), rows[400:])
    cols = np.array([0, 5, 37])
    assert np.array_equal(read_rows(path, 10, columns=cols), rows[10:, cols])
    assert np.array_equal(np.concatenate(list(iter_rows(path, cols, chunk_rows=64))), rows[:, cols])
    assert read_rows(tmp_path / "missing.bin").shape == (0, N_COL)
    (tmp_path / "junk.bin").write_bytes(b"not a row log at all")
    assert read_rows(tmp_path / "junk.bin", columns=cols).shape == (0, 3)


def test_trace_csv_is_the_csv_writer_of_the_reprs(tmp_path) -> None:
    rng = np.random.default_rng(2)
    n = 20_000  # more than one block
    trace = {c: rng.normal(size=n) * 10.0 ** rng.integers(-12, 12, n) for c in TRACE_COLUMNS}
    trace["t_s"] = np.arange(n) * DT
    trace["b_roll"][::7] = math.nan
    trace["u_yaw"][3] = -0.0
    result = RunResult("s", "adrc", DT, trace, n * DT, 1.0, False)
    write_trace_csv(result, tmp_path / "trace.csv")
    with open(tmp_path / "want.csv", "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(TRACE_COLUMNS)
        for row in zip(*(trace[c] for c in TRACE_COLUMNS)):
            w.writerow([repr(float(v)) for v in row])
    assert (tmp_path / "trace.csv").read_bytes() == (tmp_path / "want.csv").read_bytes()


@pytest.mark.parametrize("n", [10, 8000, 123_457, 600_000])
def test_envelope_keeps_every_extreme(n: int) -> None:
    rng = np.random.default_rng(n)
    t = np.arange(n) * DT
    y = np.cumsum(rng.normal(size=n))
    y[n // 2] = 1e3  # one spike
    te, ye = envelope(t, y)
    if n <= 8000:
        assert te is t and ye is y
        return
    assert len(te) <= 8000 + n // (8000 // 2) and np.all(np.diff(te) > 0)
    assert ye.max() == y.max() == 1e3 and ye.min() == y.min()
    # every sample lies within the envelope of its run
    per = -(-n // 4000)
    for i in rng.integers(0, (n // per) * per, 200):
        run = slice((i // per) * per, (i // per + 1) * per)
        inside = (te >= t[run][0]) & (te <= t[run][-1])
        assert ye[inside].min() <= y[i] <= ye[inside].max()


def test_envelope_keeps_a_gap() -> None:
    t = np.arange(100_000) * DT
    y = np.sin(t)
    y[50_000:50_100] = np.nan
    _, ye = envelope(t, y)
    assert np.isnan(ye).any() and np.isfinite(ye).sum() > 7000


def test_trace_difference_fails_on_a_nan_on_one_side_only():
    from sitl_bridge.results import trace_difference

    nan, inf = float("nan"), float("inf")
    a = {"t_s": np.array([0.0, 1.0, 2.0]), "b_roll": np.array([nan, 12.0, 12.5])}
    same = {k: v.copy() for k, v in a.items()}
    assert trace_difference(a, same) == 0.0  # NaN at the same rows on both sides is equal
    off = {"t_s": a["t_s"], "b_roll": np.array([nan, 12.0, 12.25])}
    assert trace_difference(a, off) == 0.25
    one_side = {"t_s": a["t_s"], "b_roll": np.array([nan, nan, 12.5])}
    assert trace_difference(a, one_side) == inf and trace_difference(one_side, a) == inf
    assert trace_difference(a, {"t_s": a["t_s"][:2], "b_roll": a["b_roll"][:2]}) == inf  # another length
    assert trace_difference(a, {"t_s": a["t_s"][:2], "b_roll": a["b_roll"][:2]}, rows=2) == 0.0
    assert trace_difference(a, {"t_s": a["t_s"]}) == inf  # a column missing
    assert trace_difference(a, {"t_s": a["t_s"]}, columns=["t_s"]) == 0.0
    infs = {"t_s": np.array([inf, -inf, 1.0])}
    assert trace_difference(infs, {"t_s": np.array([inf, -inf, 1.0])}) == 0.0
    assert trace_difference(infs, {"t_s": np.array([inf, inf, 1.0])}) == inf
