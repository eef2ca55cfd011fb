"""Truncated, corrupted and wrong-format files: one-line FlightLogError, never another exception."""

from __future__ import annotations

import pytest
from conftest import ARDU_BIN, PX4_SITL, broken_files, log_path

from sitl_bridge.flights import FlightLogError, load_flight
from sitl_bridge.flights.commands import identify_log, log_info


def test_twenty_broken_files_are_refused_in_one_line(tmp_path, capsys) -> None:
    cases = broken_files()
    assert len(cases) >= 20
    for name, data in cases.items():
        p = tmp_path / name
        p.write_bytes(data)
        with pytest.raises(FlightLogError) as info:
            load_flight(p)
        msg = str(info.value)
        assert "\n" not in msg and str(p) in msg and len(msg) < 400, (name, msg)
        with pytest.raises(FlightLogError):
            log_info(str(p))
    out = capsys.readouterr()
    assert out.out == "" and out.err == "", "parsing libraries printed to the terminal"


def test_missing_file_and_directory(tmp_path) -> None:
    for p in (tmp_path / "nope.ulg", tmp_path):
        with pytest.raises(FlightLogError) as info:
            load_flight(p)
        assert "\n" not in str(info.value)


def test_identify_refuses_broken_file(tmp_path) -> None:
    p = tmp_path / "x.bin"
    p.write_bytes(log_path(ARDU_BIN).read_bytes()[:100])
    with pytest.raises(FlightLogError):
        identify_log(str(p), out_path=tmp_path / "identify.json")


@pytest.mark.parametrize("fraction", [0.3, 0.7])
@pytest.mark.slow
def test_truncated_mid_data_imports_what_is_there(tmp_path, fraction) -> None:
    """A log cut by a power loss keeps its first part (documented choice, not a refusal)."""
    for name in (PX4_SITL, ARDU_BIN):
        data = log_path(name).read_bytes()
        p = tmp_path / f"cut-{name}"
        p.write_bytes(data[: int(len(data) * fraction)])
        full = load_flight(log_path(name))
        part = load_flight(p)
        assert 0 < part.duration_s <= full.duration_s
