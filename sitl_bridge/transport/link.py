"""MAVLink links: never-crashing endpoints on plain UDP sockets (TCP through ``mavutil``).

* Connection strings ``udpin:HOST:PORT``, ``udpout:HOST:PORT``, ``tcp:HOST:PORT``
  (:mod:`~sitl_bridge.transport.addresses` checks them; a missing host means 127.0.0.1). UDP
  links own their socket (no ``mavutil`` connection object); TCP links go through
  ``mavutil.mavlink_connection``.
* :meth:`Link.poll` is non-blocking (or waits up to a timeout with ``select``), reads every
  pending datagram and returns the good messages. Garbage, bad CRC, unknown message ids and
  messages addressed to another system/component are counted in :attr:`Link.stats` and
  dropped. Socket errors are logged and counted, never raised.
* :meth:`Link.recv_hil` is the lockstep's receive: one blocking read with a receive timeout,
  and the lean decoding of :mod:`~sitl_bridge.transport.wire` for the one datagram shape the
  loop expects; anything else goes through the same checks as :meth:`Link.poll`.
* Optional telemetry log (``.tlog``, :class:`~sitl_bridge.transport.tlog_writer.TlogWriter`):
  each packet, sent or received, with its wall-clock time, flushed at least every 0.25 s.

Exposure
--------
Every socket binds 127.0.0.1 unless told otherwise: a ``udpout`` link binds its local end to
127.0.0.1 (pymavlink leaves it on 0.0.0.0) and *connects* to its peer, so the kernel drops
datagrams from anyone else; a non-loopback address (``udpin:0.0.0.0:14550``,
``udpout:192.168.1.5:14550``) raises :class:`LinkError` unless ``allow_remote`` is given, and
then logs a warning when the link is not signed. Host names other than ``localhost`` are
refused (no DNS lookups that can hang). ``require_v2`` drops MAVLink 1 frames (the
ground-station links); ``pair`` makes a ``udpin`` link talk only to the first peer that sent
it a good message (the simulator and its autopilot), counting datagrams from anyone else in
:attr:`LinkStats.foreign`, until :meth:`Link.release_peer`.

A ``udpin`` link that does not pair (a ground-station port) sends to the addresses it heard
from, but an address becomes such a client only once it sent a frame that passed every
check (CRC, known id, MAVLink 2 where required, a valid signature where signing is on):
garbage from 20,000 source addresses makes no client. At most :data:`MAX_UDP_CLIENTS`
clients are kept (later ones are refused and counted in :attr:`LinkStats.clients_refused`
until one expires); a client not heard from (good frames) for :data:`CLIENT_EXPIRY_S` is
dropped.

Signing
-------
With a :class:`~sitl_bridge.transport.signing.SigningKey` every frame sent is MAVLink 2 signed and every frame received
must carry a valid signature with a fresh timestamp
(:func:`~sitl_bridge.transport.wire.install_signing`); unsigned, wrongly signed and replayed
frames are dropped and counted. The key never appears in a ``repr``, a log or a report.
A key read from a file keeps the last timestamp of every stream across flights in a state
file beside it (:class:`~sitl_bridge.transport.signing.StreamState`): a frame captured in an
earlier flight with the same key is refused as a replay in the next one (the new-stream
rule alone accepts frames up to a minute old), and a ground station whose signing clock is
behind ours is not locked out.

On a ``fast_hil`` link (the simulator link) a key signs the hand-packed lockstep frames too
(the packers take :attr:`Link.frame_signer`, a :class:`~sitl_bridge.transport.signing.FrameSigner`) and
the lean receive (:meth:`Link.recv_hil`) checks their signatures before it decodes them: with a
key, a paired ``udpin`` link pairs only with a validly signed HEARTBEAT, so a datagram from
a process without the key is dropped and counted, never paired, never flown.

A ``udpin`` socket is bound without SO_REUSEADDR or SO_REUSEPORT: no other socket can bind
its port while it is open (with SO_REUSEADDR on both, Linux lets a second one share it and
take the datagrams).
"""

from __future__ import annotations

import logging
import os
import random
import select
import socket
import struct
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from pymavlink import mavutil
from pymavlink.dialects.v20 import common as mavlink2

from sitl_bridge.transport import hil_frames, wire
from sitl_bridge.transport.addresses import DEFAULT_HOST, LinkError, check_udp_port_free, is_loopback, parse_url
from sitl_bridge.transport.signing import FrameSigner, SigningKey, StreamState
from sitl_bridge.transport.tlog_writer import TlogWriter

log = logging.getLogger(__name__)

_MAGIC_V1 = 0xFE
_UDP_MAX = 65535
_DONTWAIT = socket.MSG_DONTWAIT
_TIMEVAL = struct.Struct("@ll")
#: Ground-station clients a non-pairing ``udpin`` link keeps at most.
MAX_UDP_CLIENTS = 16
#: A client heard from (good frames) no longer than this ago is dropped, s (GCSs send a
#: HEARTBEAT every second).
CLIENT_EXPIRY_S = 10.0
#: Receive and send buffers a ground-station link asks for (``socket_buffer_bytes``), bytes.
#: The kernel's default (net.core.rmem_default, 208 KiB here) holds about 400 small datagrams:
#: a ground station's burst of 2000 PARAM_REQUEST_READ lost 500-1100 of them in our socket
#: while the autopilot flew 1 kHz lockstep (measured, /proc/net/udp drops). The kernel caps the
#: request at net.core.rmem_max / wmem_max (4 MiB here); what it gave is logged.
GCS_SOCKET_BUFFER_BYTES = 4 << 20
#: Frames of held replies (:meth:`Link.hold_sends`) packed into one datagram at most, and its
#: size at most, bytes (under a 1500-byte MTU: no IP fragments on a real network).
HELD_FRAMES_PER_DATAGRAM = 20
HELD_DATAGRAM_BYTES = 1400
#: ``getsockopt(SOL_SOCKET, SO_MEMINFO)`` (Linux): the socket's memory counters, index 8 its drops.
_SO_MEMINFO = 55
_SK_MEMINFO_DROPS = 8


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
    mavlink1 : int
        MAVLink 1 frames on a link that requires MAVLink 2.
    unsigned, bad_signature, replayed : int
        On a signed link: frames without a signature, with a wrong one, with a stale or
        replayed timestamp.
    foreign : int
        Datagrams from an address other than the paired peer.
    clients_refused : int
        Good frames from a new address when a ``udpin`` link already has
        :data:`MAX_UDP_CLIENTS` clients (parsed and used, but nothing is sent there).
    refused : int
        Sends or receives the peer refused (nobody listening): not received data, so not
        counted in :attr:`dropped`.
    kernel_dropped : int
        Datagrams that reached our socket and were thrown away by the kernel before we read
        them (its receive buffer was full: Linux's SO_MEMINFO drops; 0 where unknown),
        updated by :meth:`Link.count_kernel_drops`.
    tx_dropped : int
        Datagrams we could not send because our socket's send buffer was full (EAGAIN): a
        reply lost on our side, counted apart from :attr:`refused`.
    """

    rx_messages: int = 0
    tx_messages: int = 0
    bad_data: int = 0
    unknown_id: int = 0
    wrong_target: int = 0
    errors: int = 0
    mavlink1: int = 0
    unsigned: int = 0
    bad_signature: int = 0
    replayed: int = 0
    foreign: int = 0
    clients_refused: int = 0
    refused: int = 0
    kernel_dropped: int = 0
    tx_dropped: int = 0

    @property
    def dropped(self) -> int:
        """All received data thrown away (by us or, before we read it, by the kernel)."""
        return (
            self.bad_data + self.unknown_id + self.wrong_target + self.errors + self.mavlink1 + self.unsigned
            + self.bad_signature + self.replayed + self.foreign + self.kernel_dropped
        )  # fmt: skip


class Link:
    """One MAVLink endpoint.

    Parameters
    ----------
    url : str
        pymavlink connection string, e.g. ``udpin:127.0.0.1:4560`` (checked by :func:`parse_url`).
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
        Parse datagrams that hold only lockstep HIL frames with :mod:`~sitl_bridge.transport.hil_frames`
        (the simulator link; with ``signing_key`` their signatures checked first); anything
        else still goes through pymavlink.
    spin_s : float
        Before blocking in :meth:`poll`, busy-poll this long, s (keeps a lockstep partner's
        wake-up latency low: a blocked process on an idle vCPU can take ~100 us to wake).
    require_v2 : bool
        Drop MAVLink 1 frames (counted in ``mavlink1``).
    signing_key : SigningKey, optional
        Sign every frame sent; accept only validly signed frames with fresh timestamps
        (with ``fast_hil`` the frames packed with :attr:`frame_signer` and read by :meth:`recv_hil`
        too).
    pair : bool
        ``udpin`` only: talk to the first address that sends a good HEARTBEAT (the hello of
        an autopilot), drop (and count in ``foreign``) datagrams from any other until
        :meth:`release_peer`. Messages before pairing are dropped too.
    allow_remote : bool
        Accept a non-loopback address (else :class:`LinkError`).
    repair_after_s : float
        With ``pair``: when the peer has been silent this long (wall time, s), a good message
        from another address makes that address the peer (a restarted partner).
    socket_buffer_bytes : int
        UDP only: ask the kernel for receive and send buffers this large (0: its defaults);
        ground-station links ask for :data:`GCS_SOCKET_BUFFER_BYTES`.

    Raises
    ------
    LinkError
        A malformed or (without ``allow_remote``) non-loopback address; a port in use.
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
        require_v2: bool = False,
        signing_key: SigningKey | None = None,
        pair: bool = False,
        allow_remote: bool = False,
        repair_after_s: float = float("inf"),
        socket_buffer_bytes: int = 0,
    ) -> None:
        scheme, host, port = parse_url(url)
        if not is_loopback(host):
            if not allow_remote:
                raise LinkError(f"{url}: {host} is not a loopback address; pass --allow-remote to expose the link to other hosts")
            if signing_key is None:
                log.warning("link %s is reachable from other hosts and NOT signed: anyone there can command the vehicle", url)
        self.scheme = "udpin" if scheme == "udp" else scheme
        self.url = f"{self.scheme}:{host}:{port}"
        if self.scheme == "udpin" and port != 0:
            check_udp_port_free(host, port)
        try:
            if self.scheme in ("udpin", "udpout"):
                self.conn: Any = _UdpConn(self.scheme, host, port)
            else:
                self.conn = mavutil.mavlink_connection(
                    self.url, source_system=source_system, source_component=source_component, autoreconnect=True
                )
        except OSError as exc:
            raise LinkError(f"{url}: cannot open: {exc.strerror or exc}") from None
        self._datagrams = isinstance(self.conn, _UdpConn)
        self._sock: socket.socket | None = self.conn.port if self._datagrams else None
        if self._sock is not None and socket_buffer_bytes > 0:
            _grow_buffers(self._sock, socket_buffer_bytes, self.url)
        self._connected = self.scheme == "udpout"
        #: The receive timeout set on the socket (SO_RCVTIMEO) for :meth:`recv_hil`, s (0: none).
        self._rcvtimeo = 0.0
        #: Messages of datagrams :meth:`recv_hil` handed to the general parser, for the caller.
        self.backlog: list[Any] = []
        # Our own MAVLink 2 codec object (common dialect), whatever dialect mavutil defaulted to.
        self.mav = mavlink2.MAVLink(None, srcSystem=source_system, srcComponent=source_component)
        self.mav.robust_parsing = True
        self.conn.mav = self.mav
        self.signed = signing_key is not None
        #: Ground-station clients (non-pairing udpin): address -> last good frame, monotonic s.
        self._client_seen: dict[tuple[str, int], float] = {}
        self._next_expiry = 0.0
        self._streams: StreamState | None = None
        #: Signs the hand-packed frames and checks the lean path's on a keyed fast-HIL link, else
        #: None (unsigned frames): what the packers of :mod:`~sitl_bridge.transport.hil_frames`
        #: take as ``signer``.
        self.frame_signer: FrameSigner | None = None
        if signing_key is not None:
            wire.install_signing(self.mav, signing_key.secret)
            if fast_hil:
                self.frame_signer = FrameSigner(self.mav)
            if signing_key.state_path is not None:
                self._streams = StreamState(signing_key.state_path)
                self._streams.load_into(self.mav.signing.stream_timestamps)
        self.source_system = source_system
        self.source_component = source_component
        self.filter_targets = accept_targets
        self.require_v2 = require_v2 or self.signed
        self.pair = pair and self.scheme == "udpin"
        self.peer: tuple[str, int] | None = None
        self.repair_after_s = repair_after_s
        self.stats = LinkStats()
        self._own_tlog = tlog_path is not None
        self._tlog = TlogWriter(tlog_path) if tlog_path is not None else tlog
        self.tx_loss = tx_loss
        self._loss_rng = random.Random(loss_seed)
        self.tx_injected_losses = 0
        self.spin_s = spin_s
        self.fast_hil = fast_hil
        self.last_rx_wall = 0.0
        self._closed = False
        self._held: list[bytes] | None = None

    # ------------------------------------------------------------ I/O

    def fileno(self) -> int:
        """File descriptor for ``select``."""
        return self.conn.port.fileno()

    def local_address(self) -> tuple[str, int]:
        """Our end of a UDP link, ``(host, port)`` (``("", 0)`` for other links)."""
        if self._sock is None:
            return ("", 0)
        return self._sock.getsockname()

    def release_peer(self) -> None:
        """Forget the paired peer: the next address that sends a good message becomes it."""
        if self.peer is not None:
            log.info("link %s: peer %s:%d released", self.url, *self.peer)
        self.peer = None

    def send(self, msg: Any) -> None:
        """Pack and send one message (errors are logged and counted, not raised)."""
        self.send_many((msg,))

    def send_many(self, msgs: Any) -> None:
        """Pack several messages into one datagram (MAVLink allows several packets per datagram)."""
        mav = self.mav
        if self.signed:
            wire.advance_signing_clock(mav)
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
        if self._held is not None:
            self._held.extend(bufs)
            return
        self._send_datagram(bufs[0] if len(bufs) == 1 else b"".join(bufs), len(bufs))

    def hold_sends(self) -> None:
        """Keep what :meth:`send` and :meth:`send_many` send until :meth:`flush_sends`.

        The autopilot holds its replies to the requests of one read of a ground-station link
        and sends them together: a burst of 2000 PARAM_REQUEST_READ is answered in about 100
        datagrams instead of 2000, which a ground station's default receive buffer (about 400
        datagrams) holds while it is still sending.
        """
        if self._held is None:
            self._held = []

    def flush_sends(self) -> None:
        """Send what was held, in order, up to :data:`HELD_FRAMES_PER_DATAGRAM` frames (and
        :data:`HELD_DATAGRAM_BYTES`) a datagram; stop holding."""
        held, self._held = self._held, None
        if not held:
            return
        part: list[bytes] = []
        size = 0
        for b in held:
            if part and (len(part) >= HELD_FRAMES_PER_DATAGRAM or size + len(b) > HELD_DATAGRAM_BYTES):
                self._send_datagram(b"".join(part), len(part))
                part, size = [], 0
            part.append(b)
            size += len(b)
        self._send_datagram(b"".join(part), len(part))

    def next_seq(self, n: int = 1) -> int:
        """Reserve ``n`` sequence numbers for frames packed elsewhere; returns the first."""
        seq = self.mav.seq
        self.mav.seq = (seq + n) % 256
        return seq

    def send_packed(self, buf: bytes, n_messages: int = 1) -> None:
        """Send frames packed elsewhere (with :attr:`frame_signer`) as one datagram (loss injection applies; not logged)."""
        self._send_datagram(buf, n_messages)

    def resend_packed(self, buf: bytes, n_messages: int = 1) -> None:
        """:meth:`send_packed` again: on a keyed ``fast_hil`` link with new timestamps (the same bytes would be a replay)."""
        signer = self.frame_signer
        self._send_datagram(buf if signer is None else signer.restamp(buf), n_messages)

    def _send_datagram(self, buf: bytes, n_messages: int) -> None:
        self.stats.tx_messages += n_messages
        if self.tx_loss > 0.0 and self._loss_rng.random() < self.tx_loss:
            self.tx_injected_losses += 1
            return
        self._write(buf)

    def send_bytes(self, buf: bytes) -> None:
        """Send raw bytes (tests and loss injection); not logged."""
        self._write(buf)

    def _write(self, buf: bytes) -> None:
        sock = self._sock
        try:
            if sock is None:
                self.conn.write(buf)
            elif self._connected:
                sock.send(buf, _DONTWAIT)
            elif self.pair:
                if self.peer is not None:
                    sock.sendto(buf, _DONTWAIT, self.peer)
            else:
                if self._client_seen and time.monotonic() >= self._next_expiry:
                    self._expire_clients()
                for addr in tuple(self.conn.clients):
                    sock.sendto(buf, _DONTWAIT, addr)
        except BlockingIOError:  # our send buffer is full: this datagram is lost here
            self.stats.tx_dropped += 1
            if self.stats.tx_dropped == 1:
                log.warning("link %s: send buffer full, a datagram dropped (counted in tx_dropped)", self.url)
        except ConnectionRefusedError:
            self.stats.refused += 1
        except Exception as exc:  # noqa: BLE001
            self.stats.errors += 1
            log.debug("send failed on %s: %s", self.url, exc)

    def count_kernel_drops(self) -> int:
        """Update and return :attr:`LinkStats.kernel_dropped` (the kernel's drops at our UDP socket; Linux)."""
        sock = self._sock
        if sock is None or self._closed:
            return self.stats.kernel_dropped
        try:
            info = sock.getsockopt(socket.SOL_SOCKET, _SO_MEMINFO, 4 * (_SK_MEMINFO_DROPS + 1))
            drops = struct.unpack_from(f"{_SK_MEMINFO_DROPS + 1}I", info)[_SK_MEMINFO_DROPS]
        except (OSError, struct.error):
            return self.stats.kernel_dropped
        if drops > self.stats.kernel_dropped:
            if self.stats.kernel_dropped == 0:
                log.warning("link %s: receive buffer full, the kernel dropped datagrams (counted in kernel_dropped)",
                            self.url)  # fmt: skip
            self.stats.kernel_dropped = drops
        return self.stats.kernel_dropped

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
        sock = self._sock
        if sock is None:
            self._read_stream(out)
            return
        stats = self.stats
        for _ in range(1000):
            try:
                data, addr = sock.recvfrom(_UDP_MAX, _DONTWAIT)
            except BlockingIOError:
                break
            except ConnectionRefusedError:
                stats.refused += 1
                break
            except Exception as exc:  # noqa: BLE001
                stats.errors += 1
                log.debug("recv failed on %s: %s", self.url, exc)
                break
            self._handle_datagram(data, addr, out)

    def recv_hil(self, timeout_s: float, decode: Callable[[bytes], Any], n_messages: int) -> Any:
        """Wait up to ``timeout_s`` for one datagram; its lean decoding, or None.

        The lockstep's receive (UDP links only): one blocking ``recvfrom`` that ends on data
        or after the socket's receive timeout (SO_RCVTIMEO, set only when ``timeout_s``
        changes; the kernel rounds it up to its clock tick), no ``select``, no read ending in
        EAGAIN. A datagram from the paired peer (any, if the link does not pair) that
        ``decode(data, signed)`` accepts (``hil_frames.decode_state_datagram``,
        ``hil_frames.decode_actuators_datagram``: not None) counts ``n_messages`` good messages
        and its decoding is returned. Any
        other datagram goes through the same checks as in :meth:`poll` (pairing, CRC,
        targets, counting what is dropped); its good messages are appended to
        :attr:`backlog` for the caller, and None is returned, as on a timeout. With ``spin_s``
        the link busy-polls that long before it blocks, as :meth:`poll` does. On a keyed link
        ``decode`` sees only frames whose signatures and timestamps were checked (and
        ``signed=True``); the rest goes the general way, where pymavlink checks and counts them.
        """
        sock = self._sock
        if timeout_s <= 0.0:
            flags = _DONTWAIT
        else:
            flags = 0
            if self.spin_s > 0.0:  # busy-poll first (spin_s), then block for the rest
                t_end = time.perf_counter() + min(self.spin_s, timeout_s)
                while not self._readable_now() and time.perf_counter() < t_end:
                    pass
                timeout_s = max(timeout_s - self.spin_s, 1e-6)
            if timeout_s != self._rcvtimeo:
                sec = int(timeout_s)
                sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVTIMEO, _TIMEVAL.pack(sec, max(1, int((timeout_s - sec) * 1e6))))
                self._rcvtimeo = timeout_s
        try:
            if self._connected:
                data = sock.recv(_UDP_MAX, flags)
                addr = None
            else:
                data, addr = sock.recvfrom(_UDP_MAX, flags)
        except BlockingIOError:
            return None
        except ConnectionRefusedError:
            self.stats.refused += 1
            return None
        except Exception as exc:  # noqa: BLE001
            self.stats.errors += 1
            log.debug("recv failed on %s: %s", self.url, exc)
            return None
        if (addr is None or not self.pair or addr == self.peer) and self._tlog is None:
            signer = self.frame_signer
            if signer is None:
                value = decode(data, False)
            else:
                value = decode(data, True) if signer.verify(data) else None
                if value is not None:
                    signer.commit()
            if value is not None:
                self.stats.rx_messages += n_messages
                self.last_rx_wall = time.monotonic()
                return value
        self._handle_datagram(data, addr, self.backlog)
        return None

    def _readable_now(self) -> bool:
        try:
            return bool(select.select([self._sock], [], [], 0.0)[0])
        except (OSError, ValueError):
            return False

    def take_backlog(self) -> list[Any]:
        """The messages :meth:`recv_hil` left in :attr:`backlog` (emptied)."""
        out, self.backlog = self.backlog, []
        return out

    def _handle_datagram(self, data: bytes, addr: Any, out: list[Any]) -> None:
        """Pairing, foreign-datagram counting and parsing of one received datagram."""
        stats = self.stats
        if self.pair:
            peer = self.peer
            if peer is not None and addr != peer:
                if time.monotonic() - self.last_rx_wall < self.repair_after_s:
                    stats.foreign += 1
                    return
                trial: list[Any] = []
                self._parse(data, trial)
                if not any(m.get_type() == "HEARTBEAT" for m in trial):
                    stats.foreign += 1
                    return
                log.warning("link %s: peer %s:%d silent, re-paired with %s:%d", self.url, *peer, *addr)
                self.peer = None
                out.extend(trial)
                n_before = len(out) - len(trial)
            else:
                n_before = len(out)
                self._parse(data, out)
            if len(out) > n_before:
                if self.peer is None:
                    if not any(m.get_type() == "HEARTBEAT" for m in out[n_before:]):
                        del out[n_before:]  # not paired yet: only an autopilot's hello counts
                        stats.foreign += 1
                        return
                    self.peer = addr
                    self.conn.clients = {addr}
                    log.info("link %s: paired with %s:%d", self.url, *addr)
                self.last_rx_wall = time.monotonic()
            return
        self.last_rx_wall = time.monotonic()
        if self.scheme != "udpin":
            self._parse(data, out)
            return
        n_before = len(out)
        self._parse(data, out)
        if len(out) > n_before:  # a frame that passed every check: the sender may be a client
            self._note_client(addr)

    def _note_client(self, addr: tuple[str, int]) -> None:
        """Make ``addr`` a client (or refresh it), within :data:`MAX_UDP_CLIENTS`."""
        now = time.monotonic()
        seen = self._client_seen
        if addr not in seen and len(seen) >= MAX_UDP_CLIENTS:
            self._expire_clients()
            if len(seen) >= MAX_UDP_CLIENTS:
                self.stats.clients_refused += 1
                return
        if addr not in seen:
            log.info("link %s: client %s:%d", self.url, *addr)
        seen[addr] = now
        self.conn.clients.add(addr)

    def _expire_clients(self) -> None:
        """Drop the clients not heard from for :data:`CLIENT_EXPIRY_S`."""
        now = time.monotonic()
        self._next_expiry = now + 1.0
        for addr, t in list(self._client_seen.items()):
            if now - t > CLIENT_EXPIRY_S:
                del self._client_seen[addr]
                self.conn.clients.discard(addr)
                log.info("link %s: client %s:%d silent for %.0f s, dropped", self.url, *addr, CLIENT_EXPIRY_S)

    def _read_stream(self, out: list[Any]) -> None:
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
            self.last_rx_wall = time.monotonic()
            self._parse(data, out)

    def _parse(self, data: bytes, out: list[Any]) -> None:
        mav = self.mav
        stats = self.stats
        if self._datagrams and mav.buf_len() > 0:
            # A datagram holds whole frames: a partial frame left over from the last one is garbage.
            stats.bad_data += 1
            mav.buf = bytearray()
            mav.buf_index = 0
            mav.expected_length = mavlink2.HEADER_LEN_V1 + 2
            mav.have_prefix_error = False
        if self.fast_hil:
            signer = self.frame_signer
            if signer is None:
                fast = hil_frames.parse_datagram(data)
            else:  # signed: the signatures checked first, as on the lean path
                fast = hil_frames.parse_datagram(data, True) if signer.verify(data) else None
                if fast is not None:
                    signer.commit()
            if fast is not None:  # only valid lockstep frames: no pymavlink needed
                stats.rx_messages += len(fast)
                if self._tlog is not None:
                    for m in fast:
                        self._tlog.write(m.get_msgbuf())
                out.extend(fast)
                return
        if self.signed:
            wire.advance_signing_clock(mav)
        try:
            msgs = mav.parse_buffer(data)
        except Exception as exc:  # noqa: BLE001
            stats.errors += 1
            log.debug("parse error on %s: %s", self.url, exc)
            mav.buf = bytearray()
            mav.buf_index = 0
            return
        if not msgs:
            return
        for m in msgs:
            mtype = m.get_type()
            if mtype == "BAD_DATA":
                reason = str(getattr(m, "reason", ""))
                if "unknown MAVLink message ID" in reason:
                    stats.unknown_id += 1
                elif "Invalid signature" in reason:
                    verdict = wire.signature_verdict(mav, m.get_msgbuf())
                    if verdict == "mavlink1":
                        stats.mavlink1 += 1
                    elif verdict == "unsigned":
                        stats.unsigned += 1
                    elif verdict == "replayed":
                        stats.replayed += 1
                    else:
                        stats.bad_signature += 1
                else:
                    stats.bad_data += 1
                continue
            if mtype == "UNKNOWN" or mtype.startswith("UNKNOWN"):
                stats.unknown_id += 1
                continue
            if self.require_v2:
                buf = m.get_msgbuf()
                if not buf or buf[0] == _MAGIC_V1:
                    stats.mavlink1 += 1
                    continue
            if self.filter_targets:
                ts = getattr(m, "target_system", 0)
                tc = getattr(m, "target_component", 0)
                if (ts not in (0, self.source_system)) or (tc not in (0, self.source_component)):
                    stats.wrong_target += 1
                    continue
            stats.rx_messages += 1
            if self._tlog is not None:
                self._tlog.write(m.get_msgbuf())
            out.append(m)
        if self._streams is not None:
            self._streams.save_soon(self.mav.signing.stream_timestamps)

    def close(self) -> None:
        """Close the socket and the tlog (idempotent)."""
        if self._closed:
            return
        self._closed = True
        if self._streams is not None:
            self._streams.save(self.mav.signing.stream_timestamps)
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


def _grow_buffers(sock: socket.socket, size: int, url: str) -> None:
    """Ask for receive and send buffers of ``size`` bytes (capped by the kernel); log what was given."""
    for opt, name in ((socket.SO_RCVBUF, "receive"), (socket.SO_SNDBUF, "send")):
        try:
            sock.setsockopt(socket.SOL_SOCKET, opt, size)
            got = sock.getsockopt(socket.SOL_SOCKET, opt)  # Linux reports twice the usable size
        except OSError as exc:
            log.debug("link %s: %s buffer of %d bytes refused: %s", url, name, size, exc)
            continue
        log.debug("link %s: %s buffer %d bytes (asked %d)", url, name, got, size)


class _UdpConn:
    """A UDP socket owned by the link (what it used of pymavlink's ``mavutil`` UDP connection).

    ``udpin`` binds ``host:port`` without SO_REUSEADDR (pymavlink sets it, and Linux then lets
    another socket with it bind the same port mid-flight and take its datagrams; nothing
    else is needed for UDP: it has no TIME_WAIT) and learns its clients from what it receives; ``udpout``
    binds its local end to loopback (to 0.0.0.0 for a remote peer) and *connects* to the
    peer, so the kernel drops datagrams from anyone else. The socket is blocking: reads and
    writes that must not wait pass MSG_DONTWAIT; :meth:`Link.recv_hil` blocks with a
    receive timeout.
    """

    def __init__(self, scheme: str, host: str, port: int) -> None:
        self.port = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.clients: set[tuple[str, int]] = set()
        self.udp_server = scheme == "udpin"
        try:
            if scheme == "udpin":
                self.port.bind((host, port))
            else:
                self.port.bind((DEFAULT_HOST if is_loopback(host) else "0.0.0.0", 0))
                self.port.connect((host, port))
        except OSError:
            self.port.close()
            raise

    def close(self) -> None:
        self.port.close()
