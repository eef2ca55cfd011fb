"""The telemetry log (``.tlog``) a link writes: every packet, sent or received, with its time.

Each packet is preceded by an 8-byte big-endian wall-clock timestamp in microseconds, which
``mavutil.mavlink_connection(path)`` reads back. The file is flushed at least every
:data:`TLOG_FLUSH_S` of wall time, so a killed process leaves it readable up to its last
fraction of a second.
"""

from __future__ import annotations

import logging
import os
import struct
import time
from pathlib import Path

from sitl_bridge.fileio import open_exclusive_replacing

log = logging.getLogger(__name__)

_TLOG_TS = struct.Struct(">Q")
#: A tlog is flushed to the OS at least this often (wall time), s.
TLOG_FLUSH_S = 0.25


class TlogWriter:
    """A ``.tlog`` file: each packet preceded by its wall-clock time, 8-byte big-endian us.

    ``append`` continues an existing file (a restarted autopilot) instead of replacing it.
    """

    def __init__(self, path: str | os.PathLike[str], append: bool = False) -> None:
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        if append:  # continue the file, but never through a link planted at its name (ELOOP)
            fd = os.open(self.path, os.O_WRONLY | os.O_APPEND | os.O_CREAT | getattr(os, "O_NOFOLLOW", 0), 0o644)
            self._f = os.fdopen(fd, "ab")
        else:  # a new file renamed into place: a planted link is replaced
            self._f = open_exclusive_replacing(self.path, "wb")
        self.packets = 0
        self._next_flush = time.monotonic() + TLOG_FLUSH_S
        self._failed = False

    def write(self, packet: bytes | bytearray) -> None:
        """Append one packet (never raises); flushes every :data:`TLOG_FLUSH_S` of wall time."""
        if self._f.closed:
            return
        try:
            now = time.time()
            self._f.write(_TLOG_TS.pack(int(now * 1e6)) + bytes(packet))
            self.packets += 1
            if self.packets & 63 == 0 and time.monotonic() >= self._next_flush:
                self._f.flush()
                self._next_flush = time.monotonic() + TLOG_FLUSH_S
        except (OSError, ValueError) as exc:
            if not self._failed:
                log.warning("tlog write failed: %s", exc)
            self._failed = True

    def tick(self) -> None:
        """Flush if the flush interval has passed (call it from an idle loop)."""
        if not self._f.closed and time.monotonic() >= self._next_flush:
            self.flush()
            self._next_flush = time.monotonic() + TLOG_FLUSH_S

    def flush(self) -> None:
        """Flush to the OS (never raises)."""
        if not self._f.closed:
            try:
                self._f.flush()
            except (OSError, ValueError) as exc:
                if not self._failed:  # once: a full disk fails every flush
                    log.warning("tlog flush failed: %s", exc)
                self._failed = True

    def close(self) -> None:
        """Close (idempotent)."""
        if not self._f.closed:
            try:
                self._f.close()
            except OSError as exc:
                if not self._failed:
                    log.warning("tlog close failed: %s", exc)
