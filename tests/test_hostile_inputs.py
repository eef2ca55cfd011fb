"""Hostile inputs of `run` (issue 21, item 4): a scenario's series `file` that is a FIFO, a
device or too large is one line and exit 2, at once, through the real command line."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

from sitl_bridge.config import MAX_SERIES_FILE_BYTES, ScenarioError, load_scenario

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
