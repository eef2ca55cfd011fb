"""Shared fixtures of the recorded-flight tests: the shipped real logs (../shared/flights,
skipped when absent), imported once per session, and generators of broken inputs."""

from __future__ import annotations

import random
import struct
import zlib
from pathlib import Path

import pytest

FLIGHTS = Path(__file__).resolve().parents[3] / "shared" / "flights"

ARDU_BIN = "arducopter-3.3-loiter-acro.bin"
ARDU_TLOG = "arducopter-3.4-ground.tlog"
PX4_HANDHELD = "px4-auav-x21-handheld.ulg"
PX4_S250 = "px4-s250-manual-rates.ulg"
PX4_SITL = "px4-sitl-takeoff-hover-rtl.ulg"
BF_GECKO = "betaflight-4.2-gecko-500hz.bbl"
BF_AR8 = "betaflight-4.2-ar8-1khz.bfl"
ALL_LOGS = (ARDU_BIN, ARDU_TLOG, PX4_HANDHELD, PX4_S250, PX4_SITL, BF_GECKO, BF_AR8)


def log_path(name: str) -> Path:
    """Path of a shipped log; skips the test when the folder or file is absent."""
    p = FLIGHTS / name
    if not p.is_file():
        pytest.skip(f"recorded flight {p} not available")
    return p


_CACHE: dict[str, object] = {}


@pytest.fixture(scope="session")
def flight():
    """``flight(name)`` -> FlightLog of a shipped log, imported once per session."""
    from sitl_bridge.flights import load_flight

    def get(name: str):
        if name not in _CACHE:
            _CACHE[name] = load_flight(log_path(name))
        return _CACHE[name]

    return get


def _png() -> bytes:
    def chunk(kind: bytes, data: bytes) -> bytes:
        return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data))

    ihdr = struct.pack(">IIBBBBB", 1, 4, 8, 2, 0, 0, 0)
    return (
        b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", ihdr) + chunk(b"IDAT", zlib.compress(b"\x00\xff\x00\x00" * 4)) + chunk(b"IEND", b"")
    )


def _flip(data: bytes, every: int, start: int, seed: int) -> bytes:
    rng = random.Random(seed)
    b = bytearray(data)
    for i in range(start, len(b), every):
        b[i] ^= 1 << rng.randrange(8)
    return bytes(b)


def broken_files() -> dict[str, bytes]:
    """Name -> content of files that must each be refused with one line (needs the real logs)."""
    u = log_path(PX4_SITL).read_bytes()
    uo = log_path(PX4_S250).read_bytes()
    d = log_path(ARDU_BIN).read_bytes()
    t = log_path(ARDU_TLOG).read_bytes()
    rng = random.Random(8)
    noise = bytes(rng.randrange(256) for _ in range(4096))
    return {
        "empty.ulg": b"",
        "image.ulg": _png(),
        "notes.bin": b"time,roll,pitch\n0.0,1.0,2.0\nthis is a csv, not a log\n",
        "noise.tlog": noise,
        "gzip.ulg": b"\x1f\x8b\x08\x00" + noise[:100],
        "ulog-3-bytes.ulg": u[:3],
        "ulog-magic-only.ulg": u[:7],
        "ulog-header-only.ulg": u[:16],
        "ulog-200-bytes.ulg": u[:200],
        "ulog-old-header-only.ulg": uo[:16],
        "ulog-magic-then-noise.ulg": u[:16] + noise,
        "ulog-definitions-bitflipped.ulg": _flip(u[:20000], 7, 16, 1),
        "bin-2-bytes.bin": d[:2],
        "bin-100-bytes.bin": d[:100],
        "bin-magic-then-noise.bin": d[:2] + noise,
        "bin-formats-only.bin": d[:3000],
        "tlog-8-bytes.tlog": t[:8],
        "tlog-9-bytes.tlog": t[:9],
        "tlog-gcs-heartbeat-only.tlog": t[:25],
        "tlog-header-then-noise.tlog": t[:9] + noise,
        "tlog-bitflipped.tlog": _flip(t[:4000], 3, 9, 2),
    }
