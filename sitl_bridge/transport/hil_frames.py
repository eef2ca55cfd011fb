"""Fast framing of the three lockstep messages: what crosses the simulator link every control step.

HIL_STATE_QUATERNION, HIL_SENSOR and HIL_ACTUATOR_CONTROLS cross the simulator link every
control step. Building pymavlink message objects and running its byte-wise parser for them
costs about 100 us per step between two alternating processes, several times the rest of
the step. This module packs them straight from field values with pymavlink's own struct
layouts, CRC extras and CRC code (:func:`pack_state`, :func:`pack_actuators`), and unpacks a
datagram holding only those messages (unsigned MAVLink 2 frames, CRC checked) in one pass
(:func:`parse_datagram`, and the processes' one-call decoders :func:`decode_state_datagram`
and :func:`decode_actuators_datagram`). Anything else -- another message, MAVLink 1, a bad
CRC, garbage -- makes them return None and the caller hands the datagram to pymavlink, which
counts and drops what is bad.

The packers write each frame's header and payload and hand them to the compiled
:func:`~sitl_bridge.transport._kernels.finish`, which appends the CRCs (and the signature
blocks) in one call; the decoders check CRCs with its :func:`~sitl_bridge.transport._kernels.frame_crc`
(MAVLink's X.25 CRC with the message's CRC extra, tested against pymavlink's).

On an authenticated link the frames are MAVLink 2 signed: the packers take the link's
``signer`` (:class:`~sitl_bridge.transport.signing.FrameSigner`), write the signed flag, and
``finish`` puts the CRC over it and the signature blocks after it; the decoders take ``signed=True`` and
read the frames with their blocks in place, after the link has checked the signatures
(:meth:`~sitl_bridge.transport.signing.FrameSigner.verify`). A decoder accepts only the kind
it is asked for: a signed frame is never read as unsigned, nor the reverse.

The field values and their units are :mod:`sitl_bridge.transport.codec`'s; the pymavlink
messages of the same fields are :mod:`sitl_bridge.transport.wire`'s. Packing is tested byte
for byte against pymavlink (``tests/transport/test_wire.py``), the decoders against
pymavlink's own parsing and hostile datagrams (``tests/transport/test_wire_decoders.py``).
"""

from __future__ import annotations

import math
import struct
from operator import attrgetter
from typing import Any

from pymavlink.dialects.v20 import common as mavlink

from sitl_bridge.core.compiled import load_kernels
from sitl_bridge.core.params import G_M_S2
from sitl_bridge.core.types import VehicleState
from sitl_bridge.sim.sensors import (
    HOME,
    ISA_LAPSE_K_PER_M,
    ISA_P0_HPA,
    ISA_P_COEF_PER_M,
    ISA_P_EXP,
    ISA_T0_C,
    MAG_NED_GAUSS,
    Home,
)
from sitl_bridge.transport import codec
from sitl_bridge.transport.signing import IFLAG_SIGNED, SIGNATURE_LEN, FrameSigner

_MAGIC_V2 = 0xFD
_HEADER = struct.Struct("<BBBBBBBHB")  # magic, len, incompat, compat, seq, sysid, compid, msgid lo16, msgid hi8
_CRC = struct.Struct("<H")
_kernels = load_kernels("sitl_bridge.transport._kernels")
_finish, _frame_crc = _kernels.finish, _kernels.frame_crc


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
        self.crc_extra: int = int(cls.crc_extra)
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


# Lean lockstep paths: one precompiled struct per message, no message objects.
_ID_HSQ = HIL_STATE_QUATERNION.msgid
_ID_SENSOR = HIL_SENSOR.msgid
_ID_ACT = HIL_ACTUATOR_CONTROLS.msgid
assert max(_ID_HSQ, _ID_SENSOR, _ID_ACT) < 0x10000
_EXTRA_HSQ = HIL_STATE_QUATERNION.crc_extra
_EXTRA_SENSOR = HIL_SENSOR.crc_extra
_EXTRA_ACT = HIL_ACTUATOR_CONTROLS.crc_extra
_HSQ_PACK = HIL_STATE_QUATERNION.unpacker.pack
_HSQ_SIZE = HIL_STATE_QUATERNION.size
_SENSOR_SIZE = HIL_SENSOR.size
_ACT_SIZE = HIL_ACTUATOR_CONTROLS.size
#: What the simulator reads of HIL_ACTUATOR_CONTROLS (mode apart): time_usec, controls[0..3].
_ACT_CONTROLS_UNPACK = struct.Struct("<Q8x4f").unpack_from
#: What the autopilot reads of HIL_STATE_QUATERNION (time_usec .. vz) and HIL_SENSOR (time_usec .. zacc).
_HSQ_HEAD = struct.Struct("<Q4ffffiiihhh")
_SENSOR_HEAD = struct.Struct("<Qfff")
assert HIL_STATE_QUATERNION.unpacker.format.startswith(_HSQ_HEAD.format)
assert HIL_SENSOR.unpacker.format.startswith(_SENSOR_HEAD.format)
_HSQ_HEAD_UNPACK, _HSQ_HEAD_SIZE = _HSQ_HEAD.unpack_from, _HSQ_HEAD.size
_SENSOR_HEAD_UNPACK, _SENSOR_HEAD_SIZE = _SENSOR_HEAD.unpack_from, _SENSOR_HEAD.size
_ACT_MODE_AT = HIL_ACTUATOR_CONTROLS.size - 1
#: Bytes 7..9 of a frame header: the message id, 24 bits little-endian.
_MSGID_HSQ = bytes((_ID_HSQ & 0xFF, _ID_HSQ >> 8, 0))
_MSGID_SENSOR = bytes((_ID_SENSOR & 0xFF, _ID_SENSOR >> 8, 0))
_MSGID_ACT = bytes((_ID_ACT & 0xFF, _ID_ACT >> 8, 0))
_CRC_UNPACK = _CRC.unpack_from
_MAG_NED = MAG_NED_GAUSS
_G = G_M_S2
_SENSOR_FIELDS = codec.HIL_SENSOR_FIELDS_ALL
_SENSOR_FIELDS_IMU_HELD = codec.HIL_SENSOR_FIELDS_IMU_HELD
_hypot = math.hypot
_clamp = codec.clamp_int
_rotor_to_control = codec.rotor_to_control
_FLAG_LOCKSTEP = codec.FLAG_LOCKSTEP
_MODE_DISARMED = codec.MODE_FLAG_CUSTOM_MODE_ENABLED | codec.MODE_FLAG_HIL_ENABLED
_MODE_ARMED = _MODE_DISARMED | codec.MODE_FLAG_SAFETY_ARMED
# Whole frames (header + payload, CRC apart) in one struct where the payload length is known:
# HIL_ACTUATOR_CONTROLS ends in ``mode``, never 0 (MAVLink 2 cuts trailing zero bytes only);
# HIL_SENSOR ends in fields_updated (0x1FFF: its two high bytes and ``id`` are cut);
# HIL_STATE_QUATERNION when zacc's high byte is not 0.
assert _MODE_DISARMED & 0xFF and _MODE_ARMED & 0xFF
assert _SENSOR_FIELDS >> 8 and not _SENSOR_FIELDS >> 16
assert _SENSOR_FIELDS_IMU_HELD >> 8 and not _SENSOR_FIELDS_IMU_HELD >> 16
_HEADER_FMT = _HEADER.format
_ACT_FRAME_PACK = struct.Struct(_HEADER_FMT + HIL_ACTUATOR_CONTROLS.unpacker.format[1:]).pack
_HSQ_FRAME_PACK = struct.Struct(_HEADER_FMT + HIL_STATE_QUATERNION.unpacker.format[1:]).pack
_SENSOR_FRAME_FMT = _HEADER_FMT + HIL_SENSOR.unpacker.format[1:]
assert _SENSOR_FRAME_FMT.endswith("IB")
_SENSOR_FRAME_PACK = struct.Struct(_SENSOR_FRAME_FMT[:-2] + "H").pack  # fields_updated's low 16 bits
_SENSOR_PLEN = HIL_SENSOR.size - 3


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
    return _finish(None, head + payload[:plen], spec.crc_extra)


def parse_datagram(data: bytes, signed: bool = False) -> list[WireMessage] | None:
    """All frames of ``data`` if it holds only valid lockstep frames (unsigned; ``signed``: signed), else None.

    A message's :meth:`~WireMessage.get_msgbuf` is its whole frame (with its signature block).
    """
    out: list[WireMessage] = []
    i = 0
    n = len(data)
    flag, tail = (IFLAG_SIGNED, SIGNATURE_LEN) if signed else (0, 0)
    while i < n:
        if n - i < 12 + tail or data[i] != _MAGIC_V2 or data[i + 2] != flag:
            return None
        plen = data[i + 1]
        end = i + 12 + plen
        if end + tail > n:
            return None
        spec = SPECS.get(data[i + 7] | (data[i + 8] << 8) | (data[i + 9] << 16))
        if spec is None or plen > spec.size:
            return None
        if _frame_crc(data, i + 1, i + 10 + plen, spec.crc_extra) != data[end - 2] | (data[end - 1] << 8):
            return None
        payload = data[i + 10 : i + 10 + plen]
        if plen < spec.size:
            payload += bytes(spec.size - plen)
        values = spec.unpacker.unpack(payload)
        src = (data[i + 4], data[i + 5], data[i + 6])
        out.append(WireMessage(spec.name, spec.msgid, src, bytes(data[i : end + tail]), spec.fields(values)))
        i = end + tail
    return out


def decode_state_datagram(data: bytes, signed: bool = False, home: Home = HOME) -> tuple[int, VehicleState | None] | None:
    """``(time_usec, observed)`` of a datagram that is exactly HIL_STATE_QUATERNION + HIL_SENSOR, else None.

    The autopilot's lean path (it runs every control step): both frames MAVLink 2, unsigned
    (``signed``: signed, their signatures checked by the caller, which cover the CRCs), with
    good CRCs, in that order, with the same ``time_usec``, nothing else in the datagram;
    payloads cut of their trailing zeros are zero-filled, as MAVLink 2 says. Only the fields
    the decoding reads are unpacked (HIL_STATE_QUATERNION up to ``vz``, HIL_SENSOR up to
    ``zacc``); the check and the decoding are the codec's
    (:func:`~sitl_bridge.transport.codec.quaternion_rates_valid`,
    :func:`~sitl_bridge.transport.codec.state_from_values`), as for pymavlink's messages
    (tested against pymavlink's own parsing). ``observed`` is None when the state is not valid
    (no usable quaternion or rates): the caller counts it. Anything else (one half only,
    other messages, the other kind of frame, a bad CRC) returns None: the caller hands the
    datagram to the general parser, which counts and drops what is bad.
    """
    flag, tail = (IFLAG_SIGNED, SIGNATURE_LEN) if signed else (0, 0)
    n = len(data)
    if n < 24 + 2 * tail or data[0] != 0xFD or data[2] != flag or data[7:10] != _MSGID_HSQ:
        return None
    p1 = data[1]
    c1 = 10 + p1  # the first frame's CRC
    e1 = c1 + 2 + tail  # the second frame
    if p1 > _HSQ_SIZE or n < e1 + 12 or data[e1] != 0xFD or data[e1 + 2] != flag or data[e1 + 7 : e1 + 10] != _MSGID_SENSOR:
        return None
    p2 = data[e1 + 1]
    c2 = e1 + 10 + p2
    if p2 > _SENSOR_SIZE or n != c2 + 2 + tail:
        return None
    if not signed:  # a signature covers its frame's CRC: checked, the frame is as its sender made it
        if _frame_crc(data, 1, c1, _EXTRA_HSQ) != _CRC_UNPACK(data, c1)[0]:
            return None
        if _frame_crc(data, e1 + 1, c2, _EXTRA_SENSOR) != _CRC_UNPACK(data, c2)[0]:
            return None
    if p1 >= _HSQ_HEAD_SIZE:
        t_us, qw, qx, qy, qz, p, q, r, lat_e7, lon_e7, alt_mm, vx, vy, vz = _HSQ_HEAD_UNPACK(data, 10)
    else:
        t_us, qw, qx, qy, qz, p, q, r, lat_e7, lon_e7, alt_mm, vx, vy, vz = _HSQ_HEAD_UNPACK(
            data[10 : 10 + p1] + bytes(_HSQ_HEAD_SIZE - p1)
        )
    if p2 >= _SENSOR_HEAD_SIZE:
        t2, ax, ay, az = _SENSOR_HEAD_UNPACK(data, e1 + 10)
    else:
        t2, ax, ay, az = _SENSOR_HEAD_UNPACK(data[e1 + 10 : e1 + 10 + p2] + bytes(_SENSOR_HEAD_SIZE - p2))
    if t_us != t2:
        return None  # halves of two states: paired by time stamp on the general path
    if not _state_valid(qw, qx, qy, qz, p, q, r):
        return t_us, None
    return t_us, _state_from_values(t_us, qw, qx, qy, qz, p, q, r, lat_e7, lon_e7, alt_mm, vx, vy, vz, ax, ay, az, home)


def imu_of_state_datagram(data: bytes, signed: bool = False) -> tuple[int, tuple[float, float, float, float, float, float]]:
    """``(fields_updated, sample)`` of HIL_SENSOR in a datagram :func:`decode_state_datagram` accepted.

    ``sample`` is (gyro ``xgyro``, ``ygyro``, ``zgyro`` rad/s, ``xacc``, ``yacc``, ``zacc``
    m/s^2) as float32 values, the order of :attr:`~sitl_bridge.sim.vehicle.Vehicle.sensor`;
    ``fields_updated`` tells a new IMU sample (:data:`~sitl_bridge.transport.codec.HIL_SENSOR_UPDATED_IMU`
    bits set) from the last one sent again. Call it only on a datagram the state decoder
    accepted (the frames and CRCs are not checked again), with the same ``signed``; a payload
    cut of its trailing zeros is zero-filled.
    """
    e1 = 12 + data[1] + (SIGNATURE_LEN if signed else 0)
    p2 = data[e1 + 1]
    start = e1 + 10
    if p2 >= _SENSOR_IMU_SIZE:
        _t, ax, ay, az, gx, gy, gz, _mx, _my, _mz, _pa, _pd, _alt, _temp, fields = _SENSOR_IMU_UNPACK(data, start)
    else:
        _t, ax, ay, az, gx, gy, gz, _mx, _my, _mz, _pa, _pd, _alt, _temp, fields = _SENSOR_IMU_UNPACK(
            data[start : start + p2] + bytes(_SENSOR_IMU_SIZE - p2)
        )
    return fields, (gx, gy, gz, ax, ay, az)


def imu_of_sensor_message(hil_sensor: Any) -> tuple[int, tuple[float, float, float, float, float, float]]:
    """:func:`imu_of_state_datagram` of a HIL_SENSOR message (pymavlink's or a :class:`WireMessage`)."""
    m = hil_sensor
    return int(m.fields_updated), (m.xgyro, m.ygyro, m.zgyro, m.xacc, m.yacc, m.zacc)


#: HIL_SENSOR from time_usec to fields_updated (``id`` apart): what the IMU decoder reads.
_SENSOR_IMU = struct.Struct(HIL_SENSOR.unpacker.format[:-1])
assert HIL_SENSOR.unpacker.format.endswith("IB")
_SENSOR_IMU_UNPACK, _SENSOR_IMU_SIZE = _SENSOR_IMU.unpack_from, _SENSOR_IMU.size


def decode_actuators_datagram(data: bytes, signed: bool = False) -> tuple[int, tuple[float, float, float, float]] | None:
    """``(time_usec, motor_rad_s)`` of a datagram that is exactly one HIL_ACTUATOR_CONTROLS, else None.

    The simulator's lean path (it runs every control step): a MAVLink 2 frame, unsigned
    (``signed``: signed, its signature checked by the caller, which covers the CRC), with a
    good CRC, nothing else;
    a payload cut of its trailing zeros is zero-filled. The rotor
    commands are :func:`~sitl_bridge.transport.codec.actuator_rotors` of ``mode`` and
    ``controls[0..3]`` (disarmed: zeros), as :func:`~sitl_bridge.transport.codec.decode_actuators`
    gives for pymavlink's message (tested); ``flags`` is not read. Anything else returns None.
    """
    flag, tail = (IFLAG_SIGNED, SIGNATURE_LEN) if signed else (0, 0)
    n = len(data)
    if n < 13 + tail or data[0] != 0xFD or data[2] != flag or data[7:10] != _MSGID_ACT:
        return None
    plen = data[1]
    crc_at = 10 + plen
    if plen > _ACT_SIZE or n != crc_at + 2 + tail:
        return None
    if not signed and _frame_crc(data, 1, crc_at, _EXTRA_ACT) != _CRC_UNPACK(data, crc_at)[0]:
        return None  # (a signature covers the CRC)
    if plen == _ACT_SIZE:
        t_us, c1, c2, c3, c4 = _ACT_CONTROLS_UNPACK(data, 10)
        mode = data[10 + _ACT_MODE_AT]
    else:
        payload = data[10 : 10 + plen] + bytes(_ACT_SIZE - plen)
        t_us, c1, c2, c3, c4 = _ACT_CONTROLS_UNPACK(payload)
        mode = payload[_ACT_MODE_AT]
    return t_us, _actuator_rotors(mode, c1, c2, c3, c4)


_state_valid, _state_from_values, _actuator_rotors = codec.quaternion_rates_valid, codec.state_from_values, codec.actuator_rotors


# ---------------------------------------------------------------- packing


def pack_state(
    state: VehicleState,
    seq: int,
    src_system: int,
    src_component: int,
    home: Home = HOME,
    imu: tuple[float, ...] | None = None,
    imu_new: bool = True,
    signer: FrameSigner | None = None,
) -> bytes:
    """VehicleState -> the bytes of HIL_STATE_QUATERNION + HIL_SENSOR (two frames, seq, seq+1).

    Byte for byte what pymavlink packs from :func:`encode_state` (tested), without building
    message objects (the lockstep hot path): the wire values of
    :func:`~sitl_bridge.transport.codec.state_fields` computed with the same operations in
    the same order, written out (no field tuples), and the float32 rounding done by the
    payload's own ``struct`` (packing a double as ``f`` rounds it exactly as the codec's round
    trip does).

    ``imu``: the scenario's IMU sample (gyro p, q, r rad/s, specific force x, y, z m/s^2,
    FRD; :attr:`~sitl_bridge.sim.vehicle.Vehicle.sensor`) goes into HIL_SENSOR's gyro and
    accelerometer fields in place of the true rates and specific force (HIL_STATE_QUATERNION
    keeps the truth), with ``fields_updated`` :data:`~sitl_bridge.transport.codec.HIL_SENSOR_FIELDS_ALL`
    when ``imu_new`` and :data:`~sitl_bridge.transport.codec.HIL_SENSOR_FIELDS_IMU_HELD`
    when the sample is the last one again. None (the ideal vehicle): the truth, all fields new.

    ``signer``: an authenticated link's :class:`~sitl_bridge.transport.signing.FrameSigner`
    (:attr:`Link.frame_signer <sitl_bridge.transport.link.Link.frame_signer>`); the frames are
    then signed (the flag, the CRC over it, the signature blocks).
    """
    t_s, north_m, east_m, vn, ve, vd, w, x, y, z, p, q, r, ax, ay, az, alt_m = _PACK_FIELDS(state)
    alt_amsl_m = home.alt_m + alt_m
    # magnetometer_gauss: sensors.ned_to_frd(q, MAG_NED_GAUSS), written out; each product once, and
    # float 1.0, 2.0 for its int 1, 2 (the same values: an int operand is converted exactly)
    mn, me, md = _MAG_NED
    xx, yy, zz, xy, xz, yz, wx, wy, wz = x * x, y * y, z * z, x * y, x * z, y * z, w * x, w * y, w * z
    mx = (1.0 - 2.0 * (yy + zz)) * mn + 2.0 * (xy + wz) * me + 2.0 * (xz - wy) * md
    my = 2.0 * (xy - wz) * mn + (1.0 - 2.0 * (xx + zz)) * me + 2.0 * (yz + wx) * md
    mz = 2.0 * (xz + wy) * mn + 2.0 * (yz - wx) * me + (1.0 - 2.0 * (xx + yy)) * md
    gs = _hypot(vn, ve) * 100.0
    t_us = round(t_s * 1e6)
    # codec.clamp_int where it saturates or meets NaN; round() inside the range (as clamp_int does)
    x_ = vn * 100.0
    cvn = round(x_) if -32768.0 < x_ < 32767.0 else _clamp(x_, -32768, 32767)
    x_ = ve * 100.0
    cve = round(x_) if -32768.0 < x_ < 32767.0 else _clamp(x_, -32768, 32767)
    x_ = vd * 100.0
    cvd = round(x_) if -32768.0 < x_ < 32767.0 else _clamp(x_, -32768, 32767)
    x_ = ax / _G * 1000.0
    gx = round(x_) if -32768.0 < x_ < 32767.0 else _clamp(x_, -32768, 32767)
    x_ = ay / _G * 1000.0
    gy = round(x_) if -32768.0 < x_ < 32767.0 else _clamp(x_, -32768, 32767)
    x_ = az / _G * 1000.0
    gz = round(x_) if -32768.0 < x_ < 32767.0 else _clamp(x_, -32768, 32767)
    ias = round(gs) if 0.0 < gs < 65535.0 else _clamp(gs, 0, 65535)
    lat_e7 = round((home.lat_deg + north_m / home.north_m_per_deg) * 1e7)
    lon_e7 = round((home.lon_deg + east_m / home.east_m_per_deg) * 1e7)
    alt_mm = round(alt_amsl_m * 1000.0)
    # sensors.isa_pressure_hpa and isa_temperature_c, written out
    pres = ISA_P0_HPA * (1.0 - ISA_P_COEF_PER_M * alt_amsl_m) ** ISA_P_EXP
    temp = ISA_T0_C - ISA_LAPSE_K_PER_M * alt_amsl_m
    seq1 = seq & 0xFF
    flag = 0 if signer is None else IFLAG_SIGNED
    if not 0 <= gz <= 255:
        # The payload's last byte (zacc's high byte) is not zero: the whole payload goes out, and
        # both frames are one struct each (HIL_SENSOR always ends in fields_updated's 0x1F).
        f1 = _HSQ_FRAME_PACK(
            _MAGIC_V2, _HSQ_SIZE, flag, 0, seq1, src_system, src_component, _ID_HSQ, 0,
            t_us, w, x, y, z, p, q, r, lat_e7, lon_e7, alt_mm, cvn, cve, cvd, ias, ias, gx, gy, gz,
        )  # fmt: skip
    else:
        hsq = _HSQ_PACK(t_us, w, x, y, z, p, q, r, lat_e7, lon_e7, alt_mm, cvn, cve, cvd, ias, ias, gx, gy, gz)
        hsq = hsq.rstrip(b"\0") or b"\0"
        f1 = _HEADER.pack(_MAGIC_V2, len(hsq), flag, 0, seq1, src_system, src_component, _ID_HSQ, 0) + hsq
    if imu is None:
        f2 = _SENSOR_FRAME_PACK(
            _MAGIC_V2, _SENSOR_PLEN, flag, 0, (seq + 1) & 0xFF, src_system, src_component, _ID_SENSOR, 0,
            t_us, ax, ay, az, p, q, r, mx, my, mz, pres, 0.0, alt_amsl_m, temp, _SENSOR_FIELDS,
        )  # fmt: skip
    else:
        f2 = _SENSOR_FRAME_PACK(
            _MAGIC_V2, _SENSOR_PLEN, flag, 0, (seq + 1) & 0xFF, src_system, src_component, _ID_SENSOR, 0,
            t_us, imu[3], imu[4], imu[5], imu[0], imu[1], imu[2], mx, my, mz, pres, 0.0, alt_amsl_m, temp,
            _SENSOR_FIELDS if imu_new else _SENSOR_FIELDS_IMU_HELD,
        )  # fmt: skip
    return _finish(signer, f1, _EXTRA_HSQ, f2, _EXTRA_SENSOR)


#: The fields of a VehicleState that :func:`pack_state` sends, by name.
_PACK_FIELDS = attrgetter(
    "t_s", "north_m", "east_m", "vn_m_s", "ve_m_s", "vd_m_s", "qw", "qx", "qy", "qz",
    "p_rad_s", "q_rad_s", "r_rad_s", "ax_m_s2", "ay_m_s2", "az_m_s2", "alt_m",
)  # fmt: skip


def pack_actuators(
    time_usec: int,
    motor_rad_s: tuple[float, ...],
    armed: bool,
    seq: int,
    src_system: int,
    src_component: int,
    lockstep: bool = True,
    signer: FrameSigner | None = None,
) -> bytes:
    """The bytes of :func:`encode_actuators`'s message, packed directly (tested equal).

    The fields of :func:`~sitl_bridge.transport.codec.actuator_fields` packed straight into
    one frame (:func:`~sitl_bridge.transport.codec.rotor_to_control` per rotor, the float32
    rounding done by the payload's struct): this runs every step. ``signer`` as for
    :func:`pack_state`.
    """
    w1, w2, w3, w4 = motor_rad_s[:4]
    to_control = _rotor_to_control
    body = _ACT_FRAME_PACK(
        _MAGIC_V2, _ACT_SIZE, 0 if signer is None else IFLAG_SIGNED, 0, seq & 0xFF, src_system, src_component, _ID_ACT, 0,
        time_usec, _FLAG_LOCKSTEP if lockstep else 0, to_control(w1), to_control(w2), to_control(w3), to_control(w4),
        0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0,
        _MODE_ARMED if armed else _MODE_DISARMED,
    )  # fmt: skip
    return _finish(signer, body, _EXTRA_ACT)
