"""MAVLink links: a thin, never-crashing wrapper around ``mavutil.mavlink_connection``.

* Connection strings ``udpin:HOST:PORT``, ``udpout:HOST:PORT``, ``tcp:HOST:PORT`` (and the rest
  of what pymavlink accepts); a missing host means 127.0.0.1 (``udpin::4560`` or
  ``udpin:4560``).
* :meth:`Link.poll` is non-blocking (or waits up to a timeout with ``select``), reads every
  pending datagram and returns the good messages. Garbage, bad CRC, unknown message ids and
  messages addressed to another system/component are counted in :attr:`Link.stats` and
  dropped. Socket errors are logged and counted, never raised.
* Optional telemetry log (``.tlog``): each packet, sent or received, preceded by an 8-byte
  big-endian wall-clock timestamp in microseconds, which ``mavutil.mavlink_connection(path)``
  reads back.
"""

from __future__ import annotations

import logging
import os
import random
import select
import struct
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from pymavlink import mavutil
from pymavlink.dialects.v20 import common as mavlink2

from sitl_bridge.transport import wire

log = logging.getLogger(__name__)

DEFAULT_HOST = "127.0.0.1"
_TLOG_TS = struct.Struct(">Q")


def normalize_url(url: str) -> str:
    """Fill in 127.0.0.1 where a connection string has no host (``udpin::4560``, ``udpin:4560``)."""
    for scheme in ("udpin", "udpout", "udp", "tcp", "tcpin", "udpbcast"):
        prefix = scheme + ":"
        if url.startswith(prefix):
            rest = url[len(prefix) :]
            parts = rest.split(":")
            if len(parts) == 1 and parts[0].isdigit():
                return f"{prefix}{DEFAULT_HOST}:{parts[0]}"
            if len(parts) == 2 and parts[0] == "":
                return f"{prefix}{DEFAULT_HOST}:{parts[1]}"
            return url
    return url


@dataclass
class LinkStats:
    """Counters of one link.

    Attributes
    ----------
    rx_messages, tx_messages : int
        Good messages received and messages sent.
    bad_data : int
        Garbage / bad CRC / truncated frames (pymavlink ``BAD_DATA``).
    unknown_id : int
        Frames with a message id this dialect does not know.
    wrong_target : int
        Messages addressed to another system or component.
    errors : int
        Socket or parser exceptions.
    """

    rx_messages: int = 0
    tx_messages: int = 0
    bad_data: int = 0
    unknown_id: int = 0
    wrong_target: int = 0
    errors: int = 0

    @property
    def dropped(self) -> int:
        """All received data thrown away."""
        return self.bad_data + self.unknown_id + self.wrong_target + self.errors


class TlogWriter:
    """A ``.tlog`` file: each packet preceded by its wall-clock time, 8-byte big-endian us."""

    def __init__(self, path: str | os.PathLike[str]) -> None:
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._f = open(self.path, "wb")  # noqa: SIM115 - closed by close()
        self.packets = 0

    def write(self, packet: bytes | bytearray) -> None:
        """Append one packet (never raises)."""
        if self._f.closed:
            return
        try:
            self._f.write(_TLOG_TS.pack(int(time.time() * 1e6)) + bytes(packet))
            self.packets += 1
        except (OSError, ValueError) as exc:
            log.warning("tlog write failed: %s", exc)

    def flush(self) -> None:
        """Flush to disk."""
        if not self._f.closed:
            self._f.flush()

    def close(self) -> None:
        """Close (idempotent)."""
        if not self._f.closed:
            self._f.close()


class Link:
    """One MAVLink endpoint.

    Parameters
    ----------
    url : str
        pymavlink connection string, e.g. ``udpin:127.0.0.1:4560``.
    source_system, source_component : int
        Our ids, written into every packet sent.
    tlog_path : path, optional
        Write a telemetry log of this link (both directions) there.
    accept_targets : bool
        Drop messages whose ``target_system``/``target_component`` is neither 0 nor ours.
    tlog : TlogWriter, optional
        Shared telemetry log (instead of ``tlog_path``), e.g. for several GCS links.
    tx_loss : float
        Probability of silently dropping each outgoing datagram (loss injection for tests).
    loss_seed : int
        Seed of the loss injection.
    fast_hil : bool
        Parse datagrams that hold only lockstep HIL frames with :mod:`~sitl_bridge.transport.wire`
        (the simulator link); anything else still goes through pymavlink.
    spin_s : float
        Before blocking in :meth:`poll`, busy-poll this long, s (keeps a lockstep partner's
        wake-up latency low: a blocked process on an idle vCPU can take ~100 us to wake).
    """

    def __init__(
        self,
        url: str,
        source_system: int = 1,
        source_component: int = 1,
        tlog_path: str | os.PathLike[str] | None = None,
        accept_targets: bool = True,
        tlog: TlogWriter | None = None,
        spin_s: float = 0.0,
        tx_loss: float = 0.0,
        loss_seed: int = 0,
        fast_hil: bool = False,
    ) -> None:
        self.url = normalize_url(url)
        self.conn = mavutil.mavlink_connection(
            self.url, source_system=source_system, source_component=source_component, autoreconnect=True
        )
        # Our own MAVLink 2 codec object (common dialect), whatever dialect mavutil defaulted to.
        self.mav = mavlink2.MAVLink(None, srcSystem=source_system, srcComponent=source_component)
        self.mav.robust_parsing = True
        self.conn.mav = self.mav
        self.source_system = source_system
        self.source_component = source_component
        self.filter_targets = accept_targets
        self.stats = LinkStats()
        self._own_tlog = tlog_path is not None
        self._tlog = TlogWriter(tlog_path) if tlog_path is not None else tlog
        self.tx_loss = tx_loss
        self._loss_rng = random.Random(loss_seed)
        self.tx_injected_losses = 0
        self.spin_s = spin_s
        self.fast_hil = fast_hil
        self._datagrams = hasattr(self.conn, "udp_server")
        self._closed = False

    # ------------------------------------------------------------ I/O

    def fileno(self) -> int:
        """File descriptor for ``select``."""
        return self.conn.port.fileno()

    def send(self, msg: Any) -> None:
        """Pack and send one message (errors are logged and counted, not raised)."""
        self.send_many((msg,))

    def send_many(self, msgs: Any) -> None:
        """Pack several messages into one datagram (MAVLink allows several packets per datagram)."""
        mav = self.mav
        try:
            bufs = []
            for m in msgs:
                bufs.append(m.pack(mav))
                mav.seq = (mav.seq + 1) % 256  # as MAVLink.send: GCSs count gaps as loss
        except Exception as exc:  # noqa: BLE001 - a link must never take the process down
            self.stats.errors += 1
            log.warning("cannot pack a message on %s: %s", self.url, exc)
            return
        if self._tlog is not None:
            for b in bufs:
                self._tlog.write(b)
        self.send_packed(bufs[0] if len(bufs) == 1 else b"".join(bufs), len(bufs))

    def next_seq(self, n: int = 1) -> int:
        """Reserve ``n`` sequence numbers for frames packed elsewhere; returns the first."""
        seq = self.mav.seq
        self.mav.seq = (seq + n) % 256
        return seq

    def send_packed(self, buf: bytes, n_messages: int = 1) -> None:
        """Send already packed frames as one datagram (loss injection applies; not logged)."""
        self.stats.tx_messages += n_messages
        if self.tx_loss > 0.0 and self._loss_rng.random() < self.tx_loss:
            self.tx_injected_losses += 1
            return
        try:
            self.conn.write(buf)
        except Exception as exc:  # noqa: BLE001
            self.stats.errors += 1
            log.debug("send failed on %s: %s", self.url, exc)

    def send_bytes(self, buf: bytes) -> None:
        """Send raw bytes (tests and loss injection); not logged."""
        try:
            self.conn.write(buf)
        except Exception as exc:  # noqa: BLE001
            self.stats.errors += 1
            log.debug("send failed on %s: %s", self.url, exc)

    def wait(self, timeout_s: float) -> bool:
        """Wait until data is readable or ``timeout_s`` passes; True if readable."""
        try:
            r, _, _ = select.select([self.conn.port], [], [], max(0.0, timeout_s))
        except (OSError, ValueError):
            return False
        return bool(r)

    def poll(self, timeout_s: float = 0.0) -> list[Any]:
        """Return all good messages pending now (waiting up to ``timeout_s`` for the first)."""
        out: list[Any] = []
        if timeout_s > 0.0:
            if self.spin_s > 0.0:
                t_end = time.perf_counter() + min(self.spin_s, timeout_s)
                while True:
                    self._read_all(out)
                    if out:
                        return out
                    now = time.perf_counter()
                    if now >= t_end:
                        break
                timeout_s -= self.spin_s
                if timeout_s <= 0.0:
                    return out
            if not self.wait(timeout_s):
                return out
        self._read_all(out)
        return out

    def _read_all(self, out: list[Any]) -> None:
        for _ in range(1000):
            try:
                data = self.conn.recv()
            except Exception as exc:  # noqa: BLE001
                self.stats.errors += 1
                log.debug("recv failed on %s: %s", self.url, exc)
                break
            if not data:
                break
            if isinstance(data, str):
                data = data.encode("latin-1")
            self._parse(data, out)

    def _parse(self, data: bytes, out: list[Any]) -> None:
        mav = self.mav
        if self._datagrams and mav.buf_len() > 0:
            # A datagram holds whole frames: a partial frame left over from the last one is garbage.
            self.stats.bad_data += 1
            mav.buf = bytearray()
            mav.buf_index = 0
            mav.expected_length = mavlink2.HEADER_LEN_V1 + 2
            mav.have_prefix_error = False
        if self.fast_hil:
            fast = wire.parse_datagram(data)
            if fast is not None:  # only valid lockstep frames: no pymavlink needed
                self.stats.rx_messages += len(fast)
                if self._tlog is not None:
                    for m in fast:
                        self._tlog.write(m.get_msgbuf())
                out.extend(fast)
                return
        try:
            msgs = self.mav.parse_buffer(data)
        except Exception as exc:  # noqa: BLE001
            self.stats.errors += 1
            log.debug("parse error on %s: %s", self.url, exc)
            self.mav.buf = bytearray()
            self.mav.buf_index = 0
            return
        if not msgs:
            return
        for m in msgs:
            mtype = m.get_type()
            if mtype == "BAD_DATA":
                if "unknown MAVLink message ID" in str(getattr(m, "reason", "")):
                    self.stats.unknown_id += 1
                else:
                    self.stats.bad_data += 1
                continue
            if mtype == "UNKNOWN" or mtype.startswith("UNKNOWN"):
                self.stats.unknown_id += 1
                continue
            if self.filter_targets:
                ts = getattr(m, "target_system", 0)
                tc = getattr(m, "target_component", 0)
                if (ts not in (0, self.source_system)) or (tc not in (0, self.source_component)):
                    self.stats.wrong_target += 1
                    continue
            self.stats.rx_messages += 1
            if self._tlog is not None:
                self._tlog.write(m.get_msgbuf())
            out.append(m)

    def close(self) -> None:
        """Close the socket and the tlog (idempotent)."""
        if self._closed:
            return
        self._closed = True
        try:
            self.conn.close()
        except Exception:  # noqa: BLE001
            pass
        if self._tlog is not None and self._own_tlog:
            self._tlog.close()

    def __enter__(self) -> Link:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def free_udp_port(host: str = DEFAULT_HOST) -> int:
    """An ephemeral UDP port that is free right now (for tests and ``up``)."""
    import socket

    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        s.bind((host, 0))
        return int(s.getsockname()[1])
    finally:
        s.close()
