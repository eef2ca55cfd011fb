"""Malformed STATUSTEXT in a .tlog (issue 21 item 12): counted and ignored, never the end of the import.

The log is written with pymavlink's own tlog writer (``mavutil.mavlogfile``, 8-byte receive
time before every frame) and encoder; the STATUSTEXT frames are the attack: a firmware
banner of one word with spaces around it (it made the import fail with an IndexError:
"MAVLink content could not be interpreted"), our own frame text cut before its rotor limit
(a ValueError), and frames corrupted on the wire (length byte, CRC).
"""

from __future__ import annotations

import struct
from pathlib import Path

import pytest
from pymavlink import mavutil
from pymavlink.dialects.v20 import common as mavlink

from sitl_bridge.flights.tlog import FRAME_TEXT_PREFIX, read_tlog

N_ATTITUDE = 200


def _write(path: Path, texts: list[bytes], corrupt: bool) -> Path:
    out = mavutil.mavlogfile(str(path), write=True)
    mav = mavlink.MAVLink(None, 1, 1)
    t_us = 1_700_000_000_000_000
    for k in range(N_ATTITUDE):
        t_us += 20_000
        frames = [mavlink.MAVLink_attitude_message(k * 20, 0.001 * k, -0.002 * k, 0.1, 0.01, 0.02, 0.03).pack(mav)]
        if k % 50 == 0:
            frames.append(mavlink.MAVLink_heartbeat_message(2, 12, 129, 0, 4, 3).pack(mav))
        if k == 20 + len(texts):
            frames.append(mavlink.MAVLink_statustext_message(6, f"{FRAME_TEXT_PREFIX} 0.24 m RR RL FL FR w700".encode(),
                                                             0, 0).pack(mav))  # fmt: skip
        if 20 <= k < 20 + len(texts):
            frames.append(mavlink.MAVLink_statustext_message(6, texts[k - 20], 0, 0).pack(mav))
        if corrupt and k in (60, 61):
            bad = bytearray(mavlink.MAVLink_statustext_message(4, b"ArduCopter V3.3 garbled", 0, 0).pack(mav))
            if k == 60:
                bad[1] = 255  # the length byte: the parser reads into the next records
            else:
                bad[-1] ^= 0x5A  # the CRC
            frames.append(bytes(bad))
        for frame in frames:
            out.write(struct.pack(">Q", t_us) + frame)
    out.close()
    return path


@pytest.mark.parametrize("banner", [b"PX4 ", b" PX4", b"ArduCopter\t ", b"APM:Copter \x00x"])
def test_a_banner_without_a_version_is_read_as_version_unknown(tmp_path, banner) -> None:
    log = read_tlog(_write(tmp_path / "b.tlog", [banner], corrupt=False))
    assert log.firmware_version == "unknown"
    assert len(log.series["attitude_euler"].t_s) == N_ATTITUDE
    assert any(text.strip() == banner.split(b"\0")[0].decode().strip() for _, text in log.messages)


def test_garbled_frame_texts_and_corrupted_statustext_frames_are_counted_and_dropped(tmp_path) -> None:
    garbled = [f"{FRAME_TEXT_PREFIX} 0.24 m RR RL FL FR w".encode(), f"{FRAME_TEXT_PREFIX} 0.24 m wNaN".encode(),
               FRAME_TEXT_PREFIX.encode(), b"PX4 "]  # fmt: skip
    log = read_tlog(_write(tmp_path / "g.tlog", garbled, corrupt=True))
    notes = dict(log.missing)
    assert notes["STATUSTEXT"] == "3 frame STATUSTEXT not understood, ignored"
    assert log.frame is not None and "w700" in log.frame.source  # the first frame text that parses
    # the length-corrupted frame swallows the records it overlaps; everything after it is read
    n = len(log.series["attitude_euler"].t_s)
    assert N_ATTITUDE - 10 <= n < N_ATTITUDE
    assert log.series["attitude_euler"].t_s[-1] == pytest.approx((N_ATTITUDE - 1) * 0.02, abs=1e-6)
    assert not any("garbled" in text for _, text in log.messages)  # the corrupted frames are not messages
