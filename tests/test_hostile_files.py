"""Hostile files around `run` (issue 21, items 4, 10, 11): a scenario's series `file` that is
a FIFO, a device or too large is one line and exit 2, at once; links planted in the output
folder are replaced, never written through; a full disk (a real 2 MB tmpfs) stops the run
with one line, keeping what was written and leaving no temporary file."""

from __future__ import annotations

import contextlib
import os
import subprocess
import sys
import uuid
from pathlib import Path

import numpy as np
import pytest

from sitl_bridge.config import MAX_SERIES_FILE_BYTES, ScenarioError, load_scenario
from sitl_bridge.output import LiveTrace
from sitl_bridge.results import TRACE_COLUMNS, RowLog

ROOT = Path(__file__).resolve().parents[1]

SERIES = """
name = "series"
duration_s = 0.2
[[command]]
axis = "pitch"
kind = "series"
file = "{file}"
column = "pitch_deg"
"""


def _cli(*args: str, timeout: float = 60.0) -> subprocess.CompletedProcess:
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    return subprocess.run(
        [sys.executable, "-m", "sitl_bridge", *args], capture_output=True, text=True, timeout=timeout, env=env, cwd=ROOT
    )


def test_series_file_that_is_a_fifo_is_refused_not_waited_on(tmp_path) -> None:
    fifo = tmp_path / "setpoints.csv"
    os.mkfifo(fifo)
    scen = tmp_path / "s.toml"
    scen.write_text(SERIES.format(file="setpoints.csv"))
    proc = _cli("run", str(scen), "--controller", "adrc", "--out", str(tmp_path / "out"), timeout=60.0)
    assert proc.returncode == 2, proc.stderr
    line = proc.stderr.strip().splitlines()[-1]
    assert "not a regular file (a FIFO)" in line and "Traceback" not in proc.stderr


def test_series_file_that_is_dev_zero_is_refused(tmp_path) -> None:
    scen = tmp_path / "s.toml"
    scen.write_text(SERIES.format(file="/dev/zero"))
    with pytest.raises(ScenarioError) as info:
        load_scenario(scen)
    assert "a character device" in str(info.value) and "file" in str(info.value)


def test_series_file_larger_than_the_cap_is_refused_before_reading(tmp_path) -> None:
    big = tmp_path / "setpoints.csv"
    with big.open("wb") as fh:  # sparse: costs no disk
        fh.write(b"t_s,pitch_deg\n")
        fh.truncate(MAX_SERIES_FILE_BYTES + 1)
    scen = tmp_path / "s.toml"
    scen.write_text(SERIES.format(file="setpoints.csv"))
    with pytest.raises(ScenarioError) as info:
        load_scenario(scen)
    assert f"larger than {MAX_SERIES_FILE_BYTES}" in str(info.value)


def test_regular_series_file_still_loads(tmp_path) -> None:
    (tmp_path / "setpoints.csv").write_text("t_s,pitch_deg\n0.0,1.0\n0.1,2.0\n")
    scen = tmp_path / "s.toml"
    scen.write_text(SERIES.format(file="setpoints.csv"))
    s = load_scenario(scen)
    assert s.commands[0].steps == ((0.0, pytest.approx(0.017453292519943295)), (0.1, pytest.approx(0.03490658503988659)))


def test_run_replaces_links_planted_in_its_output_folder(tmp_path) -> None:
    out = tmp_path / "out"
    out.mkdir()
    outside = tmp_path / "outside"
    outside.mkdir()
    names = ["summary.json", "trace.csv", "response.png", ".trace.csv.tmp", ".summary.json.tmp", ".response.png.tmp"]
    for name in names:
        (outside / name).write_text("precious\n")
        (out / name).symlink_to(outside / name)
    proc = _cli("run", "paper-step", "--controller", "adrc", "--out", str(out))
    assert proc.returncode == 0, proc.stderr
    assert all((outside / n).read_text() == "precious\n" for n in names)
    for name in ("summary.json", "trace.csv", "response.png"):
        assert (out / name).is_file() and not (out / name).is_symlink()
    assert len((out / "trace.csv").read_text().splitlines()) == 5001


def test_row_log_replaces_a_planted_link(tmp_path) -> None:
    victim = tmp_path / "victim"
    victim.write_text("precious\n")
    (tmp_path / "sim.rows").symlink_to(victim)
    rows = RowLog(tmp_path / "sim.rows", 3)
    rows.append([(1.0, 2.0, 3.0)])
    rows.close()
    assert victim.read_text() == "precious\n" and not (tmp_path / "sim.rows").is_symlink()


@contextlib.contextmanager
def _tmpfs(tmp_path: Path, size: str = "2m"):
    """A real small tmpfs mounted for the test (root only), else skip saying why."""
    mnt = tmp_path / f"tmpfs-{uuid.uuid4().hex[:8]}"
    mnt.mkdir()
    if os.geteuid() != 0:
        pytest.skip("a full disk needs a small tmpfs: mounting one needs root")
    proc = subprocess.run(["mount", "-t", "tmpfs", "-o", f"size={size}", "tmpfs", str(mnt)], capture_output=True, text=True)
    if proc.returncode != 0:
        pytest.skip(f"cannot mount a tmpfs here: {proc.stderr.strip()}")
    try:
        yield mnt
    finally:
        subprocess.run(["umount", "-l", str(mnt)], capture_output=True)


def test_run_on_a_full_disk_is_one_line_and_keeps_what_was_written(tmp_path) -> None:
    with _tmpfs(tmp_path) as mnt:
        out = mnt / "run"
        proc = _cli("run", "paper-step", "--controller", "adrc", "--out", str(out))
        assert proc.returncode == 2, proc.stderr
        assert "Traceback" not in proc.stderr
        last = proc.stderr.strip().splitlines()[-1]
        assert last.startswith("sitl-bridge: error: ") and "No space left on device" in last
        names = sorted(p.name for p in out.iterdir())
        assert names == ["summary.json"], names  # written first, kept; no temporary left behind
        assert '"scenario": "paper-step"' in (out / "summary.json").read_text()


def test_live_trace_on_a_full_disk_stops_cleanly(tmp_path) -> None:
    """The `up` trace writer: rows stream in, the disk fills, the rows written stay readable,
    close() raises nothing (it raised ENOSPC, after four log lines a second)."""
    sim_rows = tmp_path / "sim.rows"
    rows = RowLog(sim_rows)  # full trace width, the controller's columns NaN, as the simulator writes
    with _tmpfs(tmp_path, "64k") as mnt:
        trace = LiveTrace(mnt / "trace.csv", sim_rows, lambda: [], dt_s=0.001, lag_s=0.0)
        k0 = 0
        for _ in range(40):
            block = np.full((500, len(TRACE_COLUMNS)), np.nan)
            block[:, 1:4] = 0.0
            block[:, 0] = (np.arange(k0, k0 + 500) + 1) * 0.001
            k0 += 500
            rows.append(block)
            trace.update()
        trace.close()
        rows.close()
        assert trace.failed is not None and trace.failed.errno == 28
        text = (mnt / "trace.csv").read_text()
        lines = text.splitlines()
        assert lines[0] == ",".join(TRACE_COLUMNS)
        complete = [line for line in lines[1:] if line.count(",") == len(TRACE_COLUMNS) - 1]
        assert 0 < len(complete) < k0
        assert float(complete[0].split(",")[0]) == pytest.approx(0.001)


def test_up_on_a_full_disk_stops_cleanly_keeping_what_was_written(tmp_path) -> None:
    """`up --out` on a 2 MB tmpfs: each writer reports the full disk once (the tlog logged it
    four times a second), the live trace.csv and flight.tlog stay, summary.json is written
    (the hidden row files are removed first; the plot and report.html too where they fit), and
    the command ends in one line, exit 2 --
    unless the end of the flight, with the row files' space freed, could write the whole
    trace.csv again: then nothing was lost and it is exit 0 (which of the two depends on how
    far the live trace got, so the test takes both, each with what it must leave)."""
    with _tmpfs(tmp_path) as mnt:
        out = mnt / "up"
        proc = _cli("up", "paper-step", "--out", str(out), timeout=180.0)
        assert proc.returncode in (0, 2), proc.stderr[-2000:]
        assert "Traceback" not in proc.stderr
        assert "simulator died" not in proc.stderr  # it finished; only its report could not be written
        assert proc.stderr.count("tlog") <= 2 and proc.stderr.count("trace stopped") == 1
        names = sorted(p.name for p in out.iterdir())
        lines = (out / "trace.csv").read_text().splitlines()
        assert lines[0] == ",".join(TRACE_COLUMNS) and len(lines) > 100
        assert '"scenario": "paper-step"' in (out / "summary.json").read_text()
        last = proc.stderr.strip().splitlines()[-1]
        if proc.returncode == 2 and "could not write its record" in last:
            # a third ending: the simulator's rows were cut by the full disk, and the shorter trace
            # then fit (with its plot and report): what was kept is written, the loss said, exit 2
            assert last == (f"sitl-bridge: error: {out / 'trace.csv'}: the simulator could not write its record "
                            f"(disk full?): {len(lines) - 1} steps kept, later ones lost")  # fmt: skip
            assert {"flight.tlog", "summary.json", "trace.csv"} <= set(names) <= {
                "flight.tlog", "summary.json", "trace.csv", "response.png", "report.html"}  # fmt: skip
            return
        # the plot and report too when they fitted (the row files' space is free)
        assert {"flight.tlog", "summary.json", "trace.csv"} <= set(names) <= {
            "flight.tlog", "summary.json", "trace.csv", "response.png", "report.html"}, names  # fmt: skip
        if proc.returncode == 2:
            assert last == f"sitl-bridge: error: {out / 'trace.csv'}: No space left on device"
        else:
            assert len(lines) == 1 + 5000  # the whole flight, every step
