"""MAVLink 2 signing keys: read from a file or a passphrase, never shown; the streams' last
timestamps kept across flights; signatures on hand-packed frames.

The signing itself (signatures on every frame sent, checks on every frame received) is
:func:`~sitl_bridge.transport.wire.install_signing`'s; a :class:`~sitl_bridge.transport.link.Link`
given a key uses it. A key read from a file names a state file beside it
(``KEYFILE.streams.json``, :class:`StreamState`): the last signing timestamp of every
(link id, system, component) stream its links accepted, loaded when a link opens and saved
at most every :data:`STATE_SAVE_S` and when it closes, so a frame captured in one flight is
a replay in the next. Not protected: frames accepted in the last :data:`STATE_SAVE_S` before
a ``kill -9`` of the process, and keys given without a file.

:class:`FrameSigner` puts MAVLink 2 signatures on frames packed by hand and checks them in
place (the simulator link's fast path, :mod:`~sitl_bridge.transport.hil_frames`), sharing
the timestamps of the link's pymavlink signing, so both kinds of frame are one stream.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import logging
import os
import time
from pathlib import Path
from typing import Any

from pymavlink.dialects.v20 import common as mavlink

from sitl_bridge.core.compiled import load_kernels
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
            streams = {(int(a), int(b), int(c)): int(ts) for a, b, c, ts in doc["streams"]}
            for (a, b, c), ts in streams.items():  # ids are bytes, timestamps 48 bits (MAVLink's)
                if not (0 <= a <= 255 and 0 <= b <= 255 and 0 <= c <= 255 and 0 <= ts < 1 << 48):
                    raise ValueError(f"stream {[a, b, c, ts]} out of range")
            return streams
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

#: MAVLink 2 incompatibility flag of a signed frame (header byte 2).
IFLAG_SIGNED = mavlink.MAVLINK_IFLAG_SIGNED
_kernels = load_kernels("sitl_bridge.transport._kernels")
#: Bytes of the signature block after the CRC: link id, 48-bit timestamp, 48-bit signature.
SIGNATURE_LEN: int = _kernels.SIGNATURE_LEN
#: A :class:`FrameSigner` raises its timestamps to the wall clock every this many datagrams
#: signed (and on every :meth:`FrameSigner.restamp`): between, one more per frame.
CLOCK_EVERY: int = _kernels.CLOCK_EVERY
assert IFLAG_SIGNED == _kernels.SIGNED_FLAG  # the kernel's compile-time flag is pymavlink's


class FrameSigner(_kernels.SignerCore):
    """MAVLink 2 signatures on frames packed by hand (the simulator link's fast path), and their check.

    The packers of :mod:`~sitl_bridge.transport.hil_frames` write a keyed link's frames with the
    signed flag set and hand them with it to :func:`~sitl_bridge.transport._kernels.finish`,
    which puts the CRC over each and appends its 13-byte signature block (link id, timestamp,
    the first 6 bytes of SHA-256 over key, frame and the block's first 7 bytes): byte for byte what pymavlink sends (tested). The
    timestamp is the link's, one more per frame, raised to the wall clock every
    :data:`CLOCK_EVERY` datagrams (a lockstep step takes longer than the 10 us a frame adds, so it
    stays behind the clock by at most those steps' time). :meth:`restamp`
    signs frames already signed again with new timestamps (a re-sent state: the same bytes
    again would be a replay). :meth:`verify` checks a received datagram of signed frames in
    place -- every signature (constant-time compare) and a timestamp newer than the last of
    its (link id, system, component) stream (a new stream: at most
    :data:`~sitl_bridge.transport.wire.SIGNING_NEW_STREAM_WINDOW_S` old) -- and keeps what
    passed (:attr:`pending`) for :meth:`commit`, called once the datagram is used; the decoders
    then read the signed frames as they are (``signed=True``). A datagram the caller hands to
    pymavlink instead is checked there again, not refused as a replay of itself.

    The outgoing timestamp and the streams are the link's pymavlink signing state
    (``mav.signing``, set up by :func:`~sitl_bridge.transport.wire.install_signing`), so the
    frames pymavlink packs on the same link (HEARTBEAT, STATUSTEXT) and these are one stream:
    :attr:`streams` is pymavlink's own ``stream_timestamps`` dict, held (``install_signing``
    makes it once a codec and empties it in place when it installs a key again; the state
    file loads into it in place: never replaced), and the key tuple of the paired stream is
    made once, so a step's check and commit are one dict lookup and one store in C.

    The work is compiled (:mod:`sitl_bridge.transport._kernels`): the hash is OpenSSL's
    SHA-256 called from C (the CPU's SHA extensions where it has them), the block parsing and
    the constant-time compare C too. Measured in the lockstep exchange, the Python it replaced
    (CPython's own SHA-256 through :mod:`hashlib`'s objects) cost most of the authenticated
    step's extra time in interpreter work, not in hashing: between two processes alternating
    on one core every step starts with cold caches.

    Parameters
    ----------
    mav : pymavlink ``MAVLink``
        The link's codec, with signing installed.
    """

    __slots__ = ()

    def __new__(cls, mav: Any) -> FrameSigner:
        return super().__new__(cls, mav, wire.SIGNING_EPOCH_S, wire.SIGNING_NEW_STREAM_WINDOW_S)
