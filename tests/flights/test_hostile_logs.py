"""Hostile log files (issue 21, items 2 and 3): crafted by the test, refused in one line,
fast and without printing, before the parsing libraries expand or index them."""

from __future__ import annotations

import resource
import struct
import time

import numpy as np
import pytest

from sitl_bridge.flights import FlightLogError, load_flight
from sitl_bridge.flights import ulog as ulog_mod
from sitl_bridge.flights.dataflash import MAX_GARBAGE_BYTES, garbage_bytes


def _ulog_msg(kind: str, body: bytes) -> bytes:
    return struct.pack("<HB", len(body), ord(kind)) + body


def _ulog(formats: list[bytes], subscriptions: list[tuple[int, bytes]], data: list[tuple[int, bytes]] = ()) -> bytes:
    out = b"ULog\x01\x12\x35\x01" + struct.pack("<Q", 0)
    out += b"".join(_ulog_msg("F", f) for f in formats)
    out += b"".join(_ulog_msg("A", b"\x00" + struct.pack("<H", mid) + name) for mid, name in subscriptions)
    out += b"".join(_ulog_msg("D", struct.pack("<H", mid) + body) for mid, body in data)
    return out


def _rss_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def test_nested_ulog_formats_are_refused_before_parsing(tmp_path, capfd) -> None:
    """The issue's file: t1 = t0[65535], a topic of t1[65535] (4.3e9 fields once flattened)."""
    data = _ulog(
        [b"t0:uint64_t timestamp;", b"t1:t0[65535] a;", b"t2:uint64_t timestamp;t1[65535] b;"],
        [(0, b"t2")],
        [(0, struct.pack("<Q", 1))],
    )
    assert len(data) < 200
    p = tmp_path / "nested.ulg"
    p.write_bytes(data)
    rss0 = _rss_mb()
    t0 = time.perf_counter()
    with pytest.raises(FlightLogError) as info:
        load_flight(p)
    took = time.perf_counter() - t0
    msg = str(info.value)
    assert "\n" not in msg and str(p) in msg and "format 't1'" in msg and "65535 fields" in msg
    assert _rss_mb() - rss0 < 50.0
    assert took < 30.0, f"refusal took {took:.1f} s"  # a bound against the hang, not a speed figure
    out = capfd.readouterr()
    assert out.out == "" and out.err == ""


def test_self_referencing_and_deep_formats_are_refused(tmp_path) -> None:
    cycle = _ulog([b"loop:uint64_t timestamp;loop a;"], [(0, b"loop")])
    deep = _ulog([b"d0:uint64_t timestamp;"] + [f"d{i}:d{i - 1} a;".encode() for i in range(1, 12)], [(0, b"d11")])
    big = _ulog([b"vehicle_attitude:uint64_t timestamp;double[9000] x;"], [(0, b"vehicle_attitude")])
    for name, data, words in (
        ("cycle.ulg", cycle, "refers to itself"),
        ("deep.ulg", deep, "nests deeper than"),
        ("big.ulg", big, "larger than a ULog message"),
    ):
        p = tmp_path / name
        p.write_bytes(data)
        with pytest.raises(FlightLogError) as info:
            load_flight(p)
        assert words in str(info.value) and "\n" not in str(info.value), (name, str(info.value))


def test_repeated_subscriptions_of_a_topic_read_exhaust_the_budget(tmp_path) -> None:
    """Each format within its bounds, but 2000 subscriptions of 30000 fields each."""
    fmt = b"vehicle_attitude:uint64_t timestamp;uint8_t[30000] x;"
    p = tmp_path / "many.ulg"
    p.write_bytes(_ulog([fmt], [(i, b"vehicle_attitude") for i in range(2000)]))
    with pytest.raises(FlightLogError) as info:
        load_flight(p)
    assert f"more than {ulog_mod.MAX_TOTAL_FIELDS} fields" in str(info.value)


def test_subscriptions_of_topics_not_read_are_not_flattened(tmp_path) -> None:
    """The same 2000 subscriptions of a topic the importer does not read cost nothing: the log
    is judged on what it holds (here no data)."""
    fmt = b"other_topic:uint64_t timestamp;uint8_t[30000] x;"
    p = tmp_path / "filtered.ulg"
    p.write_bytes(_ulog([fmt], [(i, b"other_topic") for i in range(2000)]))
    rss0 = _rss_mb()
    with pytest.raises(FlightLogError) as info:
        load_flight(p)
    assert "holds no data messages" in str(info.value)
    assert _rss_mb() - rss0 < 50.0


def test_format_costs_match_pyulog_flattening() -> None:
    """The bound counts what pyulog builds: fields plus one per nested expansion."""
    from pyulog import ULog

    formats = {
        "inner": ULog.MessageFormat(b"inner:float[3] v;uint8_t k;", None),
        "outer": ULog.MessageFormat(b"outer:uint64_t timestamp;inner[4] w;", None),
    }
    costs = ulog_mod.format_costs(formats)
    assert costs == {"inner": 1 + 3 + 1, "outer": 1 + 1 + 4 * 5}


# --- DataFlash -------------------------------------------------------------------------------


def _df_fmt(mtype: int, length: int, name: bytes, fmt: bytes, cols: bytes) -> bytes:
    return b"\xa3\x95\x80" + struct.pack("<BB4s16s64s", mtype, length, name, fmt, cols)


_FMT_FMT = _df_fmt(0x80, 89, b"FMT", b"BBnNZ", b"Type,Length,Name,Format,Columns")
_ATT_FMT = _df_fmt(1, 3 + 8 + 24, b"ATT", b"Qffffff", b"TimeUS,DesRoll,Roll,DesPitch,Pitch,DesYaw,Yaw")


def _df_att(t_us: int, roll_deg: float) -> bytes:
    return b"\xa3\x95\x01" + struct.pack("<Qffffff", t_us, roll_deg, roll_deg, 0.0, 0.0, 10.0, 10.0)


def test_dataflash_of_one_fmt_and_zeros_is_refused_at_once_and_silently(tmp_path, capfd) -> None:
    """The issue's file: one valid FMT, then 5 MB of zeros (5.2 million "bad header" lines)."""
    p = tmp_path / "zeros.bin"
    zeros = 5_000_000
    p.write_bytes(_FMT_FMT + bytes(zeros))
    t0 = time.perf_counter()
    with pytest.raises(FlightLogError) as info:
        load_flight(p)
    took = time.perf_counter() - t0
    msg = str(info.value)
    assert "\n" not in msg and f"{zeros} of {zeros + 89} bytes" in msg, msg
    assert took < 10.0, f"refusal took {took:.1f} s"  # against the 23 s walk, not a speed figure
    out = capfd.readouterr()
    assert out.out == "" and out.err == ""


def test_some_garbage_is_skipped_silently_and_counted(tmp_path, capfd) -> None:
    """200 kB of zeros inside a valid log: imported, nothing printed (not even by the C-level
    indexer, which prints a line per bad byte), the count in the log's integrity note."""
    good1 = b"".join(_df_att(1000 * k, 1.0) for k in range(50))
    good2 = b"".join(_df_att(1000 * k, 2.0) for k in range(50, 100))
    p = tmp_path / "holes.bin"
    p.write_bytes(_FMT_FMT + _ATT_FMT + good1 + bytes(200_000) + good2)
    assert garbage_bytes(p) == (200_000, p.stat().st_size)
    flight = load_flight(p)
    att = flight.series["attitude_euler"]
    assert len(att.t_s) == 100
    np.testing.assert_allclose(np.degrees(att.values[[0, -1], 0]), [1.0, 2.0], atol=1e-5)
    notes = dict(flight.missing)
    assert notes["integrity"].startswith("200000 of ")
    out = capfd.readouterr()
    assert out.out == "" and out.err == "", (out.out[:200], out.err[:200])


def test_garbage_limit_is_the_refusal_edge(tmp_path) -> None:
    good = b"".join(_df_att(1000 * k, 1.0) for k in range(20))
    over = tmp_path / "over.bin"
    over.write_bytes(_FMT_FMT + _ATT_FMT + good + bytes(MAX_GARBAGE_BYTES + 1) + good)
    with pytest.raises(FlightLogError) as info:
        load_flight(over)
    assert f"{MAX_GARBAGE_BYTES + 1} of" in str(info.value)


def test_garbage_count_of_a_clean_log_is_zero(tmp_path) -> None:
    p = tmp_path / "clean.bin"
    p.write_bytes(_FMT_FMT + _ATT_FMT + b"".join(_df_att(1000 * k, 1.0) for k in range(30)))
    assert garbage_bytes(p) == (0, p.stat().st_size)
