"""Fast MAVLink 2 framing for the three lockstep messages.

HIL_STATE_QUATERNION, HIL_SENSOR and HIL_ACTUATOR_CONTROLS cross the simulator link every
control step. Building pymavlink message objects and running its byte-wise parser for them
costs about 100 us per step between two alternating processes, several times the rest of
the step. This module packs them straight from field values with pymavlink's own struct
layouts, CRC extras and CRC code, and unpacks a datagram holding only those messages
(unsigned MAVLink 2 frames, CRC checked) in one pass. Anything else -- another message, a
signed frame, MAVLink 1, a bad CRC, garbage -- makes :func:`parse_datagram` return None and
the caller hands the datagram to pymavlink, which counts and drops what is bad.

Both directions are tested byte for byte (packing) and field for field (parsing) against
pymavlink in ``tests/transport/test_wire.py``.
"""

from __future__ import annotations

import struct
from typing import Any

from pymavlink.dialects.v20 import common as mavlink

_MAGIC_V2 = 0xFD
_HEADER = struct.Struct("<BBBBBBBHB")  # magic, len, incompat, compat, seq, sysid, compid, msgid lo16, msgid hi8
_CRC = struct.Struct("<H")
_x25crc = mavlink.x25crc


class WireMessage:
    """A decoded lockstep message: the attributes pymavlink's message would have.

    Only what the lockstep loops use is provided: the fields as attributes, ``get_type()``,
    ``get_msgId()``, ``get_srcSystem()``, ``get_srcComponent()``, ``get_seq()`` and
    ``get_msgbuf()`` (the frame's bytes).
    """

    __slots__ = ("__dict__", "_name", "_msgid", "_src", "_buf")

    def __init__(self, name: str, msgid: int, src: tuple[int, int, int], buf: bytes, fields: dict[str, Any]) -> None:
        self._name = name
        self._msgid = msgid
        self._src = src
        self._buf = buf
        self.__dict__.update(fields)

    def get_type(self) -> str:
        """Message name, e.g. ``HIL_SENSOR``."""
        return self._name

    def get_msgId(self) -> int:  # noqa: N802 - pymavlink's spelling
        """Numeric message id."""
        return self._msgid

    def get_seq(self) -> int:
        """Sequence number of the frame."""
        return self._src[0]

    def get_srcSystem(self) -> int:  # noqa: N802
        """Sender's system id."""
        return self._src[1]

    def get_srcComponent(self) -> int:  # noqa: N802
        """Sender's component id."""
        return self._src[2]

    def get_msgbuf(self) -> bytes:
        """The whole frame, header to CRC."""
        return self._buf

    def __repr__(self) -> str:
        return f"WireMessage({self._name}, {self.__dict__})"


class _Spec:
    """Layout of one message, taken from pymavlink's generated class."""

    def __init__(self, cls: Any) -> None:
        self.cls = cls
        self.name: str = cls.msgname
        self.msgid: int = cls.id
        self.crc_extra = bytes((cls.crc_extra,))
        self.unpacker: struct.Struct = cls.unpacker
        self.size: int = cls.unpacker.size
        self.ordered: list[str] = list(cls.ordered_fieldnames)
        self.arrays: list[int] = list(cls.array_lengths)
        self.simple = not any(self.arrays)

    def fields(self, values: tuple) -> dict[str, Any]:
        """Flat unpacked values (wire order) -> field name -> value (arrays as lists)."""
        if self.simple:
            return dict(zip(self.ordered, values))
        out: dict[str, Any] = {}
        i = 0
        for name, n in zip(self.ordered, self.arrays):
            if n:
                out[name] = list(values[i : i + n])
                i += n
            else:
                out[name] = values[i]
                i += 1
        return out


SPECS: dict[int, _Spec] = {
    s.msgid: s
    for s in (
        _Spec(mavlink.MAVLink_hil_state_quaternion_message),
        _Spec(mavlink.MAVLink_hil_sensor_message),
        _Spec(mavlink.MAVLink_hil_actuator_controls_message),
    )
}
HIL_STATE_QUATERNION = SPECS[mavlink.MAVLINK_MSG_ID_HIL_STATE_QUATERNION]
HIL_SENSOR = SPECS[mavlink.MAVLINK_MSG_ID_HIL_SENSOR]
HIL_ACTUATOR_CONTROLS = SPECS[mavlink.MAVLINK_MSG_ID_HIL_ACTUATOR_CONTROLS]


def frame(spec: _Spec, flat_values: tuple | list, seq: int, src_system: int, src_component: int) -> bytes:
    """One unsigned MAVLink 2 frame from the flat field values in wire order.

    Trailing zero bytes of the payload are cut (at least one byte stays), as MAVLink 2 and
    pymavlink do.
    """
    payload = spec.unpacker.pack(*flat_values)
    plen = len(payload)
    while plen > 1 and payload[plen - 1] == 0:
        plen -= 1
    msgid = spec.msgid
    head = _HEADER.pack(_MAGIC_V2, plen, 0, 0, seq & 0xFF, src_system, src_component, msgid & 0xFFFF, msgid >> 16)
    body = head + payload[:plen]
    crc = _x25crc(body[1:])
    crc.accumulate(spec.crc_extra)
    return body + _CRC.pack(crc.crc)


def parse_datagram(data: bytes) -> list[WireMessage] | None:
    """All frames of ``data`` if it holds only valid unsigned lockstep frames, else None."""
    out: list[WireMessage] = []
    i = 0
    n = len(data)
    while i < n:
        if n - i < 12 or data[i] != _MAGIC_V2 or data[i + 2] != 0:
            return None
        plen = data[i + 1]
        end = i + 12 + plen
        if end > n:
            return None
        spec = SPECS.get(data[i + 7] | (data[i + 8] << 8) | (data[i + 9] << 16))
        if spec is None or plen > spec.size:
            return None
        crc = _x25crc(data[i + 1 : i + 10 + plen])
        crc.accumulate(spec.crc_extra)
        if crc.crc != data[end - 2] | (data[end - 1] << 8):
            return None
        payload = data[i + 10 : i + 10 + plen]
        if plen < spec.size:
            payload += bytes(spec.size - plen)
        values = spec.unpacker.unpack(payload)
        src = (data[i + 4], data[i + 5], data[i + 6])
        out.append(WireMessage(spec.name, spec.msgid, src, bytes(data[i:end]), spec.fields(values)))
        i = end
    return out
