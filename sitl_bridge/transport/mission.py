"""The MAVLink mission protocol (upload, download, clear, set current) and the mission's items.

Upload: MISSION_COUNT -> we request each item with MISSION_REQUEST_INT (re-requested after
:data:`REQUEST_TIMEOUT_S` of wall time, up to :data:`MAX_RETRIES` times) -> MISSION_ITEM_INT
or MISSION_ITEM -> MISSION_ACK. The new mission replaces the old one only when every item
was received and is valid; an invalid item ends the transfer with the MAV_MISSION_RESULT
that names the fault (unsupported command or frame, a parameter out of range) and the old
mission stays. Download: MISSION_REQUEST_LIST -> MISSION_COUNT -> MISSION_REQUEST_INT or
MISSION_REQUEST -> MISSION_ITEM_INT or MISSION_ITEM. MISSION_CLEAR_ALL -> MISSION_ACK.
MISSION_SET_CURRENT -> MISSION_CURRENT. Geofence and rally lists are empty (count 0); an
upload of one is refused with MAV_MISSION_UNSUPPORTED.

Items are stored in SI in the local NED frame (north, east in m from home; ``alt_m`` above
the ground plane), converted once here from degE7 / degrees and the item's frame.
"""

from __future__ import annotations

import logging
import math
import time
from collections.abc import Callable
from typing import Any, NamedTuple

from pymavlink.dialects.v20 import common as mavlink

from sitl_bridge.sim.sensors import HOME, Home, lat_lon_deg_to_ned, ned_to_lat_lon_deg
from sitl_bridge.transport import codec

log = logging.getLogger(__name__)

#: Commands a mission may hold.
NAV_WAYPOINT = mavlink.MAV_CMD_NAV_WAYPOINT
NAV_TAKEOFF = mavlink.MAV_CMD_NAV_TAKEOFF
NAV_LAND = mavlink.MAV_CMD_NAV_LAND
NAV_RTL = mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH
DO_CHANGE_SPEED = mavlink.MAV_CMD_DO_CHANGE_SPEED
SUPPORTED_COMMANDS = (NAV_WAYPOINT, NAV_TAKEOFF, NAV_LAND, NAV_RTL, DO_CHANGE_SPEED)
#: Frames with a position: altitude relative to home, or AMSL.
_RELATIVE_FRAMES = (mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT, mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT)
_AMSL_FRAMES = (mavlink.MAV_FRAME_GLOBAL, mavlink.MAV_FRAME_GLOBAL_INT)
_NO_POSITION_FRAME = mavlink.MAV_FRAME_MISSION
MAX_ITEMS = 500
REQUEST_TIMEOUT_S = 0.25
MAX_RETRIES = 8
MISSION = mavlink.MAV_MISSION_TYPE_MISSION


class MissionItem(NamedTuple):
    """One mission item in SI.

    Attributes
    ----------
    command : int
        MAV_CMD.
    north_m, east_m : float
        Position in the local NED frame, m (NaN: "here", e.g. a takeoff at lat = lon = 0).
    alt_m : float
        Height above the ground plane, m (NaN: keep the current height).
    params : tuple of 4 float
        param1..4 as sent (hold time s, acceptance radius m, ... by command).
    frame : int
        The MAV_FRAME the item came in (kept for the download).
    autocontinue : int
    """

    command: int
    north_m: float
    east_m: float
    alt_m: float
    params: tuple[float, float, float, float]
    frame: int
    autocontinue: int = 1


def decode_item(msg: Any, home: Home = HOME) -> tuple[MissionItem | None, int]:
    """A MISSION_ITEM_INT or MISSION_ITEM as a :class:`MissionItem`, or (None, MAV_MISSION_RESULT)."""
    cmd = msg.command
    if cmd not in SUPPORTED_COMMANDS:
        return None, mavlink.MAV_MISSION_UNSUPPORTED
    params = (float(msg.param1), float(msg.param2), float(msg.param3), float(msg.param4))
    for i, p in enumerate(params):
        if not (math.isnan(p) or abs(p) < 1e7):  # NaN: default; inf/huge: refused
            return None, mavlink.MAV_MISSION_INVALID_PARAM1 + i
    if cmd in (NAV_RTL, DO_CHANGE_SPEED):
        return MissionItem(cmd, math.nan, math.nan, math.nan, params, msg.frame, msg.autocontinue), mavlink.MAV_MISSION_ACCEPTED
    frame = msg.frame
    if frame not in _RELATIVE_FRAMES + _AMSL_FRAMES:
        return None, mavlink.MAV_MISSION_UNSUPPORTED_FRAME
    if msg.get_type() == "MISSION_ITEM_INT":
        lat_deg, lon_deg = msg.x * 1e-7, msg.y * 1e-7
    else:
        lat_deg, lon_deg = float(msg.x), float(msg.y)
    z = float(msg.z)
    if not (math.isfinite(lat_deg) and -90.0 <= lat_deg <= 90.0):
        return None, mavlink.MAV_MISSION_INVALID_PARAM5_X
    if not (math.isfinite(lon_deg) and -180.0 <= lon_deg <= 180.0):
        return None, mavlink.MAV_MISSION_INVALID_PARAM6_Y
    if not (math.isnan(z) or abs(z) < 1e5):
        return None, mavlink.MAV_MISSION_INVALID_PARAM7
    alt_m = z if frame in _RELATIVE_FRAMES else z - home.alt_m
    if alt_m < 0.0 and cmd != NAV_LAND:
        return None, mavlink.MAV_MISSION_INVALID_PARAM7  # below the ground (e.g. a home line at 0 m AMSL)
    if lat_deg == 0.0 and lon_deg == 0.0:
        north_m = east_m = math.nan  # "here" (takeoff, land)
    else:
        north_m, east_m = lat_lon_deg_to_ned(lat_deg, lon_deg, home)
        if max(abs(north_m), abs(east_m)) > 1e6:
            return None, mavlink.MAV_MISSION_INVALID_PARAM5_X
    return MissionItem(cmd, north_m, east_m, alt_m, params, frame, msg.autocontinue), mavlink.MAV_MISSION_ACCEPTED


def encode_item(item: MissionItem, seq: int, current: bool, as_int: bool, target: tuple[int, int], home: Home = HOME) -> Any:
    """MISSION_ITEM_INT (``as_int``) or MISSION_ITEM of a stored item, in its own frame."""
    if math.isnan(item.north_m):
        lat_deg = lon_deg = 0.0
    else:
        lat_deg, lon_deg = ned_to_lat_lon_deg(item.north_m, item.east_m, home)
    if math.isnan(item.alt_m):
        z = 0.0
    else:
        z = item.alt_m if item.frame in _RELATIVE_FRAMES else item.alt_m + home.alt_m
    frame = item.frame
    p = item.params
    if as_int:
        if frame == mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT:
            frame = mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT
        elif frame == mavlink.MAV_FRAME_GLOBAL:
            frame = mavlink.MAV_FRAME_GLOBAL_INT
        return mavlink.MAVLink_mission_item_int_message(
            target[0], target[1], seq, frame, item.command, int(current), item.autocontinue, p[0], p[1], p[2], p[3],
            round(lat_deg * 1e7), round(lon_deg * 1e7), z, MISSION,
        )  # fmt: skip
    return mavlink.MAVLink_mission_item_message(
        target[0], target[1], seq, frame, item.command, int(current), item.autocontinue, p[0], p[1], p[2], p[3],
        lat_deg, lon_deg, z, MISSION,
    )  # fmt: skip


class MissionProtocol:
    """The autopilot's side of the mission protocol, and the stored mission.

    Parameters
    ----------
    send : callable
        ``send(link, msg)``: answer on the link the request came from.
    on_new_mission : callable, optional
        Called with the new item list after a completed upload or a clear.
    on_set_current : callable, optional
        ``on_set_current(seq) -> bool`` for MISSION_SET_CURRENT (False: out of range).
    home : Home
    """

    def __init__(
        self,
        send: Callable[[Any, Any], None],
        on_new_mission: Callable[[list[MissionItem]], None] | None = None,
        on_set_current: Callable[[int], bool] | None = None,
        home: Home = HOME,
    ) -> None:
        self._send = send
        self._on_new = on_new_mission
        self._on_set_current = on_set_current
        self.home = home
        self.items: list[MissionItem] = []
        self.current = 0
        self.rejected = 0
        # Upload in progress.
        self._up_link: Any = None
        self._up_target: tuple[int, int] = (0, 0)
        self._up_count = 0
        self._up_items: list[MissionItem] = []
        self._up_next_wall = 0.0
        self._up_retries = 0

    @property
    def uploading(self) -> bool:
        """A transfer from a ground station is in progress."""
        return self._up_link is not None

    def handle(self, link: Any, msg: Any) -> bool:
        """Handle one MISSION_* message; True if it was one."""
        mtype = msg.get_type()
        handler = getattr(self, "_on_" + mtype.lower(), None)
        if handler is None:
            return False
        handler(link, msg)
        return True

    def service(self, now: float | None = None) -> None:
        """Re-request a missing item after the timeout; give up after :data:`MAX_RETRIES`."""
        if self._up_link is None:
            return
        now = time.monotonic() if now is None else now
        if now < self._up_next_wall:
            return
        self._up_retries += 1
        if self._up_retries > MAX_RETRIES:
            log.info("mission upload abandoned: item %d not received", len(self._up_items))
            self._send(self._up_link, self._ack(self._up_target, mavlink.MAV_MISSION_OPERATION_CANCELLED))
            self._up_link = None
            return
        self._request_next(now)

    # ------------------------------------------------------------ messages

    def _target(self, msg: Any) -> tuple[int, int]:
        return msg.get_srcSystem(), msg.get_srcComponent()

    def _ack(self, target: tuple[int, int], result: int, mission_type: int = MISSION) -> Any:
        return mavlink.MAVLink_mission_ack_message(target[0], target[1], result, mission_type)

    def _on_mission_count(self, link: Any, msg: Any) -> None:
        target = self._target(msg)
        mtype = getattr(msg, "mission_type", MISSION)
        if mtype != MISSION:
            self.rejected += 1
            self._send(link, self._ack(target, mavlink.MAV_MISSION_UNSUPPORTED, mtype))
            return
        if not 0 <= msg.count <= MAX_ITEMS:
            self.rejected += 1
            self._send(link, self._ack(target, mavlink.MAV_MISSION_NO_SPACE))
            return
        if msg.count == 0:
            self._replace([])
            self._send(link, self._ack(target, mavlink.MAV_MISSION_ACCEPTED))
            return
        self._up_link, self._up_target, self._up_count = link, target, msg.count
        self._up_items = []
        self._up_retries = 0
        self._request_next(time.monotonic())

    def _request_next(self, now: float) -> None:
        seq = len(self._up_items)
        self._send(self._up_link, mavlink.MAVLink_mission_request_int_message(*self._up_target, seq, MISSION))
        self._up_next_wall = now + REQUEST_TIMEOUT_S

    def _on_mission_item_int(self, link: Any, msg: Any) -> None:
        self._on_item(link, msg)

    def _on_mission_item(self, link: Any, msg: Any) -> None:
        self._on_item(link, msg)

    def _on_item(self, link: Any, msg: Any) -> None:
        if self._up_link is None or getattr(msg, "mission_type", MISSION) != MISSION:
            return  # not uploading: a late duplicate
        seq = len(self._up_items)
        if msg.seq != seq:
            if msg.seq < seq:
                return  # a duplicate of one we have
            self._request_next(time.monotonic())
            return
        item, result = decode_item(msg, self.home)
        if item is None:
            self.rejected += 1
            log.info("mission item %d refused (MAV_MISSION_RESULT %d): command %d frame %d", seq, result, msg.command, msg.frame)
            self._send(link, self._ack(self._up_target, result))
            self._up_link = None
            return
        self._up_items.append(item)
        self._up_retries = 0
        if len(self._up_items) == self._up_count:
            self._send(link, self._ack(self._up_target, mavlink.MAV_MISSION_ACCEPTED))
            self._up_link = None
            self._replace(self._up_items)
        else:
            self._request_next(time.monotonic())

    def _replace(self, items: list[MissionItem]) -> None:
        self.items = list(items)
        self.current = 0
        if self._on_new is not None:
            self._on_new(self.items)

    def _on_mission_request_list(self, link: Any, msg: Any) -> None:
        mtype = getattr(msg, "mission_type", MISSION)
        count = len(self.items) if mtype == MISSION else 0
        self._send(link, mavlink.MAVLink_mission_count_message(*self._target(msg), count, mtype))

    def _on_mission_request_int(self, link: Any, msg: Any) -> None:
        self._send_item(link, msg, True)

    def _on_mission_request(self, link: Any, msg: Any) -> None:
        self._send_item(link, msg, False)

    def _send_item(self, link: Any, msg: Any, as_int: bool) -> None:
        if getattr(msg, "mission_type", MISSION) != MISSION or not 0 <= msg.seq < len(self.items):
            self.rejected += 1
            self._send(link, self._ack(self._target(msg), mavlink.MAV_MISSION_INVALID_SEQUENCE, msg.mission_type))
            return
        item = self.items[msg.seq]
        self._send(link, encode_item(item, msg.seq, msg.seq == self.current, as_int, self._target(msg), self.home))

    def _on_mission_ack(self, link: Any, msg: Any) -> None:
        pass  # the end of a download: nothing to do

    def _on_mission_clear_all(self, link: Any, msg: Any) -> None:
        mtype = getattr(msg, "mission_type", MISSION)
        if mtype in (MISSION, mavlink.MAV_MISSION_TYPE_ALL):
            self._replace([])
        self._send(link, self._ack(self._target(msg), mavlink.MAV_MISSION_ACCEPTED, mtype))

    def _on_mission_set_current(self, link: Any, msg: Any) -> None:
        self.set_current(msg.seq)

    def set_current(self, seq: int) -> bool:
        """Make item ``seq`` the current one (the caller sends MISSION_CURRENT); False if out of range."""
        if not 0 <= seq < max(1, len(self.items)) or (seq > 0 and seq >= len(self.items)):
            self.rejected += 1
            return False
        self.current = seq
        if self._on_set_current is not None:
            self._on_set_current(seq)
        return True

    def current_message(self) -> Any:
        """MISSION_CURRENT (seq, total, state: no mission / not started / active / complete)."""
        n = len(self.items)
        return mavlink.MAVLink_mission_current_message(self.current, n, 0, 0)


def lat_lon_e7(north_m: float, east_m: float, home: Home = HOME) -> tuple[int, int]:
    """degE7 of a local position (for HOME_POSITION and the like)."""
    return codec.ned_to_lat_lon_e7(north_m, east_m, home)
