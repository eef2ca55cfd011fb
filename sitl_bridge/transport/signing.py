"""MAVLink 2 signing keys: read from a file or a passphrase, never shown.

The signing itself (signatures on every frame sent, checks on every frame received) is
:func:`~sitl_bridge.transport.wire.install_signing`'s; a :class:`~sitl_bridge.transport.link.Link`
given a key uses it.
"""

from __future__ import annotations

import hashlib
import os
from pathlib import Path

from sitl_bridge.transport.addresses import LinkError


class SigningKey:
    """A MAVLink 2 signing key (32 bytes) that never shows itself.

    Parameters
    ----------
    secret : bytes
        Exactly 32 bytes.
    """

    __slots__ = ("_secret",)

    def __init__(self, secret: bytes) -> None:
        if not isinstance(secret, (bytes, bytearray)) or len(secret) != 32:
            raise LinkError("a MAVLink signing key has 32 bytes")
        self._secret = bytes(secret)

    @classmethod
    def from_passphrase(cls, passphrase: str) -> SigningKey:
        """SHA-256 of a passphrase, as MAVProxy's ``signing setup`` and QGroundControl do."""
        return cls(hashlib.sha256(passphrase.encode("utf-8")).digest())

    @classmethod
    def from_file(cls, path: str | os.PathLike[str]) -> SigningKey:
        """Read a key file: 64 hexadecimal digits (the key itself) or a passphrase (one line).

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
            raise LinkError(f"--signing-key {p}: cannot read: {exc.strerror or exc}") from None
        if len(raw) > 4096:
            raise LinkError(f"--signing-key {p}: too long for a key file (at most 4096 bytes)")
        try:
            text = raw.decode("utf-8").strip()
        except UnicodeDecodeError:
            raise LinkError(f"--signing-key {p}: not a text file (64 hex digits or a passphrase)") from None
        if not text or "\n" in text:
            raise LinkError(f"--signing-key {p}: expected one line (64 hex digits or a passphrase)")
        if len(text) == 64 and all(c in "0123456789abcdefABCDEF" for c in text):
            return cls(bytes.fromhex(text))
        return cls.from_passphrase(text)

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

    def __getstate__(self) -> bytes:
        return self._secret

    def __setstate__(self, state: bytes) -> None:
        self._secret = state
