"""MAVLink 2 signing keys: read from a file or a passphrase, never shown; and the streams'
last timestamps kept across flights.

The signing itself (signatures on every frame sent, checks on every frame received) is
:func:`~sitl_bridge.transport.wire.install_signing`'s; a :class:`~sitl_bridge.transport.link.Link`
given a key uses it. A key read from a file names a state file beside it
(``KEYFILE.streams.json``, :class:`StreamState`): the last signing timestamp of every
(link id, system, component) stream its links accepted, loaded when a link opens and saved
at most every :data:`STATE_SAVE_S` and when it closes, so a frame captured in one flight is
a replay in the next. Not protected: frames accepted in the last :data:`STATE_SAVE_S` before
a ``kill -9`` of the process, and keys given without a file.

:class:`FrameSigner` puts MAVLink 2 signatures on frames packed by hand and checks them (the
simulator link's fast path, :mod:`~sitl_bridge.transport.hil_frames`), sharing the
timestamps of the link's pymavlink signing, so both kinds of frame are one stream.
"""

from __future__ import annotations

import contextlib
import hashlib
import hmac
import json
import logging
import os
import struct
import time
from pathlib import Path
from typing import Any

from pymavlink.dialects.v20 import common as mavlink

from sitl_bridge.fileio import FileRefusedError, atomic_writer, read_regular
from sitl_bridge.transport import wire
from sitl_bridge.transport.addresses import LinkError

log = logging.getLogger(__name__)

#: A link saves its streams' timestamps at most this often, s (and when it closes).
STATE_SAVE_S = 0.25
#: Largest state file read, bytes (a few hundred streams).
MAX_STATE_BYTES = 1 << 20
#: The suffix of the state file beside a key file.
STATE_SUFFIX = ".streams.json"


class SigningKey:
    """A MAVLink 2 signing key (32 bytes) that never shows itself.

    Parameters
    ----------
    secret : bytes
        Exactly 32 bytes.
    """

    __slots__ = ("_secret", "state_path")

    def __init__(self, secret: bytes, state_path: str | os.PathLike[str] | None = None) -> None:
        if not isinstance(secret, (bytes, bytearray)) or len(secret) != 32:
            raise LinkError("a MAVLink signing key has 32 bytes")
        self._secret = bytes(secret)
        #: Where the streams' last timestamps are kept across flights (None: not kept).
        self.state_path: str | None = None if state_path is None else str(state_path)

    @classmethod
    def from_passphrase(cls, passphrase: str) -> SigningKey:
        """SHA-256 of a passphrase, as MAVProxy's ``signing setup`` and QGroundControl do."""
        return cls(hashlib.sha256(passphrase.encode("utf-8")).digest())

    @classmethod
    def from_file(cls, path: str | os.PathLike[str], flag: str = "--signing-key") -> SigningKey:
        """Read a key file: 64 hexadecimal digits (the key itself) or a passphrase (one line).

        ``flag`` names the option in the error messages.

        Raises
        ------
        LinkError
            Missing, unreadable, empty or binary file (the message names the file, never its
            content).
        """
        p = Path(path)
        try:
            raw = p.read_bytes()
        except OSError as exc:
            raise LinkError(f"{flag} {p}: cannot read: {exc.strerror or exc}") from None
        if len(raw) > 4096:
            raise LinkError(f"{flag} {p}: too long for a key file (at most 4096 bytes)")
        try:
            text = raw.decode("utf-8").strip()
        except UnicodeDecodeError:
            raise LinkError(f"{flag} {p}: not a text file (64 hex digits or a passphrase)") from None
        if not text or "\n" in text:
            raise LinkError(f"{flag} {p}: expected one line (64 hex digits or a passphrase)")
        state = str(p) + STATE_SUFFIX
        if len(text) == 64 and all(c in "0123456789abcdefABCDEF" for c in text):
            return cls(bytes.fromhex(text), state)
        return cls(cls.from_passphrase(text).secret, state)

    @property
    def secret(self) -> bytes:
        """The 32 key bytes (for the signing code only)."""
        return self._secret

    def __repr__(self) -> str:
        return "SigningKey(<secret>)"

    __str__ = __repr__

    def __eq__(self, other: object) -> bool:
        return isinstance(other, SigningKey) and other._secret == self._secret

    def __hash__(self) -> int:
        return hash(self._secret)

    def __getstate__(self) -> tuple[bytes, str | None]:
        return self._secret, self.state_path

    def __setstate__(self, state: bytes | tuple[bytes, str | None]) -> None:
        if isinstance(state, tuple):
            self._secret, self.state_path = state
        else:
            self._secret, self.state_path = state, None


class StreamState:
    """The last signing timestamp per (link id, system, component) stream, in a JSON file.

    Several links and processes may share one file (the autopilot's ground-station links,
    the pilot): a save merges with what the file holds (the larger timestamp wins) and
    replaces it atomically. A state file that cannot be read or written is logged once and
    the link goes on with its own memory (the replay window across flights then reopens).

    Parameters
    ----------
    path : str or path-like
        The state file.
    """

    def __init__(self, path: str | os.PathLike[str]) -> None:
        self.path = Path(path)
        self._saved: dict[tuple[int, int, int], int] = {}
        self._next_save = 0.0
        self._warned = False

    def read(self) -> dict[tuple[int, int, int], int]:
        """The streams in the file (empty when there is none or it is unreadable)."""
        try:
            doc = json.loads(read_regular(self.path, MAX_STATE_BYTES).decode("utf-8"))
            return {(int(a), int(b), int(c)): int(ts) for a, b, c, ts in doc["streams"]}
        except FileNotFoundError:
            return {}
        except (OSError, FileRefusedError, ValueError, KeyError, TypeError) as exc:
            self._warn(f"cannot read {self.path}: {exc}")
            return {}

    def load_into(self, streams: dict) -> None:
        """Raise ``streams``' timestamps to the file's (a link opening)."""
        for key, ts in self.read().items():
            if ts > streams.get(key, -1):
                streams[key] = ts
        self._saved = dict(streams)

    def save_soon(self, streams: dict) -> None:
        """:meth:`save` when ``streams`` changed and the last save is :data:`STATE_SAVE_S` old."""
        now = time.monotonic()
        if now >= self._next_save and streams != self._saved:
            self._next_save = now + STATE_SAVE_S
            self.save(streams)

    def save(self, streams: dict) -> None:
        """Merge ``streams`` with the file (larger timestamps win) and write it atomically."""
        if streams == self._saved:
            return
        merged = self.read()
        for key, ts in streams.items():
            if ts > merged.get(key, -1):
                merged[key] = ts
        doc = {"streams": [[*key, ts] for key, ts in sorted(merged.items())]}
        try:
            with atomic_writer(self.path) as fh:
                json.dump(doc, fh)
        except OSError as exc:
            self._warn(f"cannot write {self.path}: {exc.strerror or exc}")
            return
        with contextlib.suppress(OSError):
            os.chmod(self.path, 0o600)
        self._saved = dict(streams)

    def _warn(self, text: str) -> None:
        if not self._warned:
            self._warned = True
            log.warning("signing streams: %s (replays across flights are not refused)", text)


# ---------------------------------------------------------------- signatures on hand-packed frames

_MAGIC_V2 = 0xFD
#: MAVLink 2 incompatibility flag of a signed frame.
_IFLAG_SIGNED = mavlink.MAVLINK_IFLAG_SIGNED
#: Bytes of the signature block after the CRC: link id, 48-bit timestamp, 48-bit signature.
SIGNATURE_LEN = 13


def _flag_crc_deltas() -> tuple[int, ...]:
    """Per payload length: what setting the signed flag (header byte 2) does to a frame's CRC.

    The CRC (X.25, CRC-16/MCRF4XX) is affine in the bits it covers, so two frames of the same
    length that differ in one bit differ in their CRC by a constant: the CRC of that bit
    alone against zeros. A frame's CRC covers bytes 1..9 of its header, the payload and the
    message's CRC extra: ``10 + plen`` bytes, the flag byte the second of them.
    """

    def crc(data: bytes) -> int:
        return int(mavlink.x25crc(data).crc)

    return tuple(crc(b"\0" + bytes((_IFLAG_SIGNED,)) + bytes(8 + plen)) ^ crc(bytes(10 + plen)) for plen in range(256))


_CRC_DELTA = _flag_crc_deltas()
#: The first three bytes of a frame of each payload length: magic, length, incompat flags (signed; unsigned).
_HEAD_SIGNED = tuple(bytes((_MAGIC_V2, plen, _IFLAG_SIGNED)) for plen in range(256))
_HEAD_UNSIGNED = tuple(bytes((_MAGIC_V2, plen, 0)) for plen in range(256))
#: CRC, link id and the 48-bit timestamp (low 32 bits, high 16): what follows a signed frame's payload.
_TAIL_PACK = struct.Struct("<HBIH").pack
_CRC_PACK = struct.Struct("<H").pack
_U16_UNPACK = struct.Struct("<H").unpack_from
_U64_UNPACK = struct.Struct("<Q").unpack_from
_TS_MASK = (1 << 48) - 1
_sha256 = hashlib.sha256
_compare = hmac.compare_digest
_time = time.time
_EPOCH_S = wire.SIGNING_EPOCH_S
_NEW_STREAM_UNITS = int(wire.SIGNING_NEW_STREAM_WINDOW_S * 1e5)


class FrameSigner:
    """MAVLink 2 signing of frames packed elsewhere, and the check of received ones.

    :meth:`sign` turns unsigned MAVLink 2 frames (one datagram of them, as
    :func:`~sitl_bridge.transport.hil_frames.pack_state` and
    :func:`~sitl_bridge.transport.hil_frames.pack_actuators` give) into signed ones: the
    signed flag set, the CRC corrected for it (:func:`_flag_crc_deltas`: no second pass over
    the frame), and the 13-byte signature block (link id, timestamp, the first 6 bytes of
    SHA-256 over key, frame and block) appended: byte for byte what pymavlink sends (tested).
    The timestamp is the link's, raised to the wall clock, one more per frame.
    :meth:`check` does the reverse for a received datagram of signed frames: every signature
    (constant-time compare) and a timestamp newer than the last of its (link id, system,
    component) stream (a new stream: at most
    :data:`~sitl_bridge.transport.wire.SIGNING_NEW_STREAM_WINDOW_S` old), and gives the
    unsigned frames for the one-call decoders with the timestamps to :meth:`commit` once the
    datagram is used (a datagram the caller hands to pymavlink instead is checked there
    again, not refused as a replay of itself).

    The outgoing timestamp and the streams are the link's pymavlink signing state
    (``mav.signing``, set up by :func:`~sitl_bridge.transport.wire.install_signing`), so the
    frames pymavlink packs on the same link (HEARTBEAT, STATUSTEXT) and these are one stream.

    Parameters
    ----------
    mav : pymavlink ``MAVLink``
        The link's codec, with signing installed.
    """

    __slots__ = ("_signing", "_secret", "_link_id")

    def __init__(self, mav: Any) -> None:
        self._signing = mav.signing
        self._secret: bytes = bytes(mav.signing.secret_key)
        self._link_id: int = int(mav.signing.link_id)

    def sign(self, buf: bytes) -> bytes:
        """The signed form of ``buf`` (whole unsigned MAVLink 2 frames), one timestamp per frame."""
        signing = self._signing
        secret, link_id = self._secret, self._link_id
        ts = signing.timestamp
        now = int((_time() - _EPOCH_S) * 1e5)
        if now > ts:
            ts = now
        n = len(buf)
        plen = buf[1]
        end = 12 + plen
        signed = _HEAD_SIGNED[plen] + buf[3 : end - 2] + _TAIL_PACK(_U16_UNPACK(buf, end - 2)[0] ^ _CRC_DELTA[plen],
                                                                     link_id, ts & 0xFFFFFFFF, ts >> 32)  # fmt: skip
        out = signed + _sha256(secret + signed).digest()[:6]
        while end < n:  # more frames (a state: HIL_STATE_QUATERNION + HIL_SENSOR)
            ts += 1
            i = end
            plen = buf[i + 1]
            end = i + 12 + plen
            signed = _HEAD_SIGNED[plen] + buf[i + 3 : end - 2] + _TAIL_PACK(
                _U16_UNPACK(buf, end - 2)[0] ^ _CRC_DELTA[plen], link_id, ts & 0xFFFFFFFF, ts >> 32)  # fmt: skip
            out += signed + _sha256(secret + signed).digest()[:6]
        signing.timestamp = ts + 1
        return out

    def check(self, data: bytes) -> tuple[bytes, tuple[int, int, int], int] | None:
        """``(unsigned frames, stream, timestamp)`` of a datagram of validly signed fresh frames of one stream, else None.

        ``stream`` is (link id, system, component), ``timestamp`` the last frame's: what
        :meth:`commit` records. A datagram mixing streams is left to pymavlink (None).
        """
        n = len(data)
        if n < 12 + SIGNATURE_LEN or data[0] != _MAGIC_V2 or data[2] != _IFLAG_SIGNED:
            return None
        plen = data[1]
        end = 12 + plen
        stop = end + SIGNATURE_LEN
        secret = self._secret
        if stop > n or not _compare(_sha256(secret + data[: end + 7]).digest()[:6], data[end + 7 : stop]):
            return None
        ts = _U64_UNPACK(data, end + 1)[0] & _TS_MASK
        stream = (data[end], data[5], data[6])
        last = self._signing.stream_timestamps.get(stream)
        if last is None:
            if ts + _NEW_STREAM_UNITS < max(self._signing.timestamp, int((_time() - _EPOCH_S) * 1e5)):
                return None
        elif ts <= last:
            return None
        plain = _HEAD_UNSIGNED[plen] + data[3 : end - 2] + _CRC_PACK(_U16_UNPACK(data, end - 2)[0] ^ _CRC_DELTA[plen])
        while stop < n:  # more frames (a state: HIL_STATE_QUATERNION + HIL_SENSOR), the same stream, later
            i = stop
            if n - i < 12 + SIGNATURE_LEN or data[i] != _MAGIC_V2 or data[i + 2] != _IFLAG_SIGNED:
                return None
            plen = data[i + 1]
            end = i + 12 + plen
            stop = end + SIGNATURE_LEN
            if stop > n or not _compare(_sha256(secret + data[i : end + 7]).digest()[:6], data[end + 7 : stop]):
                return None
            last = ts
            ts = _U64_UNPACK(data, end + 1)[0] & _TS_MASK
            if ts <= last or data[end] != stream[0] or data[i + 5] != stream[1] or data[i + 6] != stream[2]:
                return None
            plain += _HEAD_UNSIGNED[plen] + data[i + 3 : end - 2] + _CRC_PACK(_U16_UNPACK(data, end - 2)[0] ^ _CRC_DELTA[plen])
        return plain, stream, ts

    def commit(self, stream: tuple[int, int, int], ts: int) -> None:
        """Record the timestamp :meth:`check` gave: the frames were used (a later copy is a replay)."""
        self._signing.stream_timestamps[stream] = ts
