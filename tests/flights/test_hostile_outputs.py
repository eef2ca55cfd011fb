"""Outputs of the log commands under attack (issue 21, items 10-12): links planted in the
output folder, --out naming a folder, control characters in a log's name, a fixed-wing log,
a folder given as a log. Each through the real command line on crafted or shipped files."""

from __future__ import annotations

import shutil
import struct

import pytest
from conftest import PX4_SITL, log_path
from pymavlink.dialects.v20 import common as mavlink

from sitl_bridge.cli import main
from sitl_bridge.config import load_scenario


def _victims(tmp_path, names):
    """Files outside the output folder, and links to them planted under ``names``."""
    outside = tmp_path / "outside"
    outside.mkdir()
    victims = {}
    for name in names:
        v = outside / name.replace("/", "_")
        v.write_text("precious\n")
        victims[name] = v
    return victims


def _plant(folder, victims):
    for name, target in victims.items():
        link = folder / name
        link.parent.mkdir(parents=True, exist_ok=True)
        link.symlink_to(target)


def _untouched(victims):
    return all(v.read_text() == "precious\n" for v in victims.values())


def test_to_scenario_replaces_planted_links_instead_of_writing_through(tmp_path, capsys) -> None:
    src = log_path(PX4_SITL)
    out = tmp_path / "out"
    out.mkdir()
    victims = _victims(tmp_path, ["s.csv", "s.toml"])
    _plant(out, victims)
    assert main(["log", "to-scenario", str(src), "--out", str(out / "s.toml")]) == 0
    assert _untouched(victims)
    for name in ("s.csv", "s.toml"):
        assert (out / name).is_file() and not (out / name).is_symlink()
    assert load_scenario(out / "s.toml").duration_s > 1.0
    assert not list(out.glob(".*.tmp"))


def test_replay_replaces_planted_links(tmp_path, capsys) -> None:
    src = log_path(PX4_SITL)
    out = tmp_path / "rep"
    out.mkdir()
    victims = _victims(tmp_path, ["report.md", "results.json", "replay-pitch.png", "scenario/replay.csv", "scenario/replay.toml"])
    _plant(out, victims)
    assert main(["replay", str(src), "--controller", "adrc", "--out", str(out)]) == 0
    assert _untouched(victims)
    for name in victims:
        assert (out / name).is_file() and not (out / name).is_symlink(), name
    assert (out / "replay-pitch.png").read_bytes()[:4] == b"\x89PNG"


def test_replay_refuses_a_planted_scenario_folder_link(tmp_path, capsys) -> None:
    src = log_path(PX4_SITL)
    out = tmp_path / "rep"
    out.mkdir()
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    (out / "scenario").symlink_to(elsewhere)
    assert main(["replay", str(src), "--controller", "adrc", "--out", str(out)]) == 2
    assert list(elsewhere.iterdir()) == []
    assert "symbolic link" in capsys.readouterr().err


@pytest.mark.parametrize("which", ["toml", "csv"])
def test_to_scenario_out_naming_a_folder_is_refused_before_writing(tmp_path, capsys, which) -> None:
    src = log_path(PX4_SITL)
    out = tmp_path / "s.toml"
    (tmp_path / f"s.{which}").mkdir()
    assert main(["log", "to-scenario", str(src), "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "is a folder, not a file name" in err[0]
    assert sorted(p.name for p in tmp_path.iterdir()) == [f"s.{which}"]  # nothing written


def test_identify_out_naming_a_folder_is_refused_before_work(tmp_path, capsys) -> None:
    src = log_path(PX4_SITL)
    (tmp_path / "identify.json").mkdir()
    assert main(["identify", str(src), "--out", str(tmp_path / "identify.json")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "is a folder, not a file name" in err[0]
    assert not (tmp_path / "identify.toml").exists()


def test_control_characters_in_the_log_name_give_valid_toml(tmp_path, capsys) -> None:
    src = tmp_path / 'a\x1bb\n"c\x7f.ulg'
    shutil.copy(log_path(PX4_SITL), src)
    out = tmp_path / "s.toml"
    assert main(["log", "to-scenario", str(src), "--out", str(out)]) == 0
    sc = load_scenario(out)  # parses: every control character escaped, in strings and comments
    assert dict(sc.provenance)["source"] == str(src)


def _tlog(vehicle_type: int) -> bytes:
    mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    out, t = b"", 1_700_000_000_000_000
    for k in range(300):
        if k % 50 == 0:
            out += struct.pack(">Q", t) + mavlink.MAVLink_heartbeat_message(vehicle_type, 3, 0x81, 0, 4, 3).pack(mav)
        out += struct.pack(">Q", t) + mavlink.MAVLink_attitude_message(k * 20, 0.01, 0.02, 0.03, 0, 0, 0).pack(mav)
        out += struct.pack(">Q", t) + mavlink.MAVLink_attitude_target_message(k * 20, 0, [1, 0, 0, 0], 0, 0, 0, 0.6).pack(mav)
        t += 20_000
    return out


def test_to_scenario_of_a_fixed_wing_log_is_one_line(tmp_path, capsys) -> None:
    p = tmp_path / "plane.tlog"
    p.write_bytes(_tlog(1))  # MAV_TYPE_FIXED_WING
    assert main(["log", "to-scenario", str(p), "--out", str(tmp_path / "s.toml")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "not a multicopter" in err[0]


def test_a_folder_given_as_a_log_says_so(tmp_path, capsys) -> None:
    for args in (["log", "info"], ["replay"], ["identify"]):
        assert main([*args, str(tmp_path)]) == 2
        assert capsys.readouterr().err.strip() == f"sitl-bridge: error: {tmp_path}: is a folder, not a log file"
