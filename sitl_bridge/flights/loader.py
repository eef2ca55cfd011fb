"""``load_flight(path)``: pick the adapter by content (magic bytes), never by file name.

Owns format detection and the guarantee that importing any file either returns a
:class:`~sitl_bridge.flights.model.FlightLog` or raises a one-line
:class:`~sitl_bridge.flights.errors.FlightLogError` (no other exception escapes).

- ULog starts with ``b"ULog\\x01\\x12\\x35"``;
- DataFlash binary starts with ``0xA3 0x95`` (the message header);
- a .tlog is records of an 8-byte big-endian receive time (us) followed by a MAVLink frame,
  so byte 8 is ``0xFE`` (MAVLink 1) or ``0xFD`` (MAVLink 2);
- a Betaflight / Cleanflight / INAV blackbox starts with ``H Product:Blackbox flight data
  recorder`` and may hold several flights (``index`` picks one, 1-based).
"""

from __future__ import annotations

import logging
import os
from pathlib import Path

from sitl_bridge.flights.errors import FlightLogError, one_line
from sitl_bridge.flights.model import FlightLog

log = logging.getLogger(__name__)

ULOG_MAGIC = b"ULog\x01\x12\x35"
DATAFLASH_MAGIC = b"\xa3\x95"
MAVLINK_STX = (0xFE, 0xFD)

_KNOWN = (
    (b"\x89PNG", "a PNG image"),
    (b"\xff\xd8\xff", "a JPEG image"),
    (b"PK\x03\x04", "a ZIP archive"),
    (b"\x1f\x8b", "a gzip file (decompress it first)"),
    (b"%PDF", "a PDF document"),
)


def detect_format(path: str | Path) -> str:
    """Format of ``path`` from its first bytes: ``"ulog"``, ``"dataflash"`` or ``"tlog"``.

    Raises
    ------
    FlightLogError
        Missing, unreadable, empty or unrecognised file.
    """
    p = str(path)
    try:
        size = os.path.getsize(p)
        with open(p, "rb") as fh:
            head = fh.read(64)
    except OSError as exc:
        raise FlightLogError(f"{p}: cannot read ({exc.strerror or one_line(exc)})") from None
    if size == 0:
        raise FlightLogError(f"{p}: empty file (0 bytes)")
    if head.startswith(ULOG_MAGIC):
        return "ulog"
    if head.startswith(DATAFLASH_MAGIC):
        return "dataflash"
    if len(head) >= 9 and head[8] in MAVLINK_STX:
        return "tlog"
    from sitl_bridge.flights.blackbox import is_blackbox

    if is_blackbox(head):
        return "blackbox"
    for magic, what in _KNOWN:
        if head.startswith(magic):
            raise FlightLogError(f"{p}: not a flight log, this is {what}")
    if len(head) < len(ULOG_MAGIC) and ULOG_MAGIC.startswith(head):
        raise FlightLogError(f"{p}: truncated ULog header ({size} bytes)")
    text = all(32 <= b < 127 or b in (9, 10, 13) for b in head[:16])
    kind = "a text file" if text else f"unknown content (first bytes {head[:8].hex(' ')})"
    raise FlightLogError(f"{p}: not a ULog, DataFlash .bin, MAVLink .tlog or blackbox: {kind}")


def flight_count(path: str | Path) -> int:
    """Number of flights in a file (several only in a blackbox; 1 for the other formats)."""
    if detect_format(path) != "blackbox":
        return 1
    from sitl_bridge.flights.blackbox import blackbox_log_count

    return blackbox_log_count(path)


def load_flight(path: str | Path, index: int = 1) -> FlightLog:
    """Import a recorded flight of any supported format.

    Parameters
    ----------
    path : str or Path
        PX4 ULog (.ulg), ArduPilot DataFlash (.bin), MAVLink telemetry log (.tlog) or
        Betaflight blackbox (.bbl, .bfl); the format is found from the content.
    index : int
        Flight in the file, 1-based (a blackbox holds several; the other formats one).

    Returns
    -------
    FlightLog

    Raises
    ------
    FlightLogError
        One line naming the file and the problem, for unknown, truncated or corrupt files and
        for logs that hold no flight data.
    """
    fmt = detect_format(path)
    if index != 1 and fmt != "blackbox":
        raise FlightLogError(f"{path}: a {fmt} file holds one flight (asked for flight {index})")
    try:
        if fmt == "blackbox":
            from sitl_bridge.flights.blackbox import read_blackbox

            flight = read_blackbox(path, index)
        elif fmt == "ulog":
            from sitl_bridge.flights.ulog import read_ulog

            flight = read_ulog(path)
        elif fmt == "dataflash":
            from sitl_bridge.flights.dataflash import read_dataflash

            flight = read_dataflash(path)
        else:
            from sitl_bridge.flights.tlog import read_tlog

            flight = read_tlog(path)
    except FlightLogError:
        raise
    except Exception as exc:  # last line of defence: no traceback leaves the import
        raise FlightLogError(f"{path}: {fmt} import failed ({one_line(exc)})") from None
    if not flight.series:
        raise FlightLogError(f"{path}: {fmt} log holds none of the channels a flight needs (truncated or not a flight log)")
    log.info("imported %s (%s, %.1f s, %d series)", path, fmt, flight.duration_s, len(flight.series))
    return flight
