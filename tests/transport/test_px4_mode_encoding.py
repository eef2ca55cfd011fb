"""Our PX4 modes against pymavlink's own PX4 table (what MAVProxy shows and sends), and why
MAVProxy 1.8.75's ``mode NAME`` cannot set them.

pymavlink 2.4.50's ``mavutil.set_mode`` for a MAV_AUTOPILOT_PX4 vehicle takes a mode *name*,
looks it up in ``px4_map`` and sends MAV_CMD_DO_SET_MODE(base flags, main, sub) -- exactly
what our autopilot decodes (checked here for every mode of the table). MAVProxy's ``mode``
command (MAVProxy/modules/mavproxy_mode.py:40-41, and the bare mode-name command at :74)
looks the name up itself and hands ``set_mode`` the (base, main, sub) *tuple*;
``set_mode_px4`` (pymavlink/mavutil.py:667-677) unpacks only a ``str``, so the tuple goes into
COMMAND_LONG's param1 and packing fails ("required argument is not a float") before anything
is sent: MAVProxy's bug, not a difference of our HEARTBEAT or command handling from PX4's
(upstream, MAVProxy PR #302 "Pass mode through to set_mode" was closed unmerged). The
workaround in MAVProxy is ``long DO_SET_MODE 1 MAIN SUB``; pymavlink scripts call
``set_mode("POSCTL")``.
"""

from __future__ import annotations

import socket
import struct

import pytest
from pymavlink import mavutil
from pymavlink.dialects.v20 import common as mavlink

from sitl_bridge.transport import modes


@pytest.fixture()
def px4_connection():
    """A pymavlink connection that has heard our HEARTBEAT, sending to a socket we read."""
    rx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    rx.bind(("127.0.0.1", 0))
    rx.settimeout(1.0)
    conn = mavutil.mavlink_connection(f"udpout:127.0.0.1:{rx.getsockname()[1]}", source_system=255, dialect="common")
    ours = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    hb = mavlink.MAVLink_heartbeat_message(mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_PX4,
                                           modes.base_mode(modes.LOITER, True), modes.LOITER.custom_mode,
                                           mavlink.MAV_STATE_ACTIVE, 3)  # fmt: skip
    conn.post_message(conn.mav.parse_char(hb.pack(ours)))
    conn.target_system, conn.target_component = 1, 1
    yield conn, rx
    conn.close()
    rx.close()


def _sent(rx: socket.socket):
    parser = mavlink.MAVLink(None)
    return parser.parse_char(rx.recv(65535))


def test_pymavlink_reads_our_heartbeat_as_px4_and_names_our_mode(px4_connection) -> None:
    conn, _ = px4_connection
    assert conn.mode_mapping() is mavutil.px4_map and conn.flightmode == "LOITER"
    for m in modes.MODES:
        assert mavutil.interpret_px4_mode(modes.base_mode(m, True), m.custom_mode) == m.name


@pytest.mark.parametrize("name", sorted(mavutil.px4_map))
def test_what_pymavlink_sends_for_a_mode_name_is_what_we_decode(px4_connection, name: str) -> None:
    conn, rx = px4_connection
    conn.set_mode(name)
    cmd = _sent(rx)
    assert cmd.get_type() == "COMMAND_LONG" and cmd.command == mavlink.MAV_CMD_DO_SET_MODE
    base, main, sub = mavutil.px4_map[name]
    assert (cmd.param1, cmd.param2, cmd.param3) == (base, main, sub)
    assert int(cmd.param1) & mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    mode = modes.from_ids(int(cmd.param2), int(cmd.param3))
    assert mode == modes.BY_NAME.get(name)  # None: MANUAL, ACRO, RATTITUDE, RTGS, FOLLOWME (refused UNSUPPORTED)
    if mode is not None:  # and our HEARTBEAT's base flags are the table's (plus HIL_ENABLED, we simulate)
        assert modes.base_mode(mode, False) & ~mavlink.MAV_MODE_FLAG_HIL_ENABLED == base


def test_mavproxys_mode_command_hands_set_mode_a_tuple_and_fails_before_sending(px4_connection) -> None:
    """MAVProxy/modules/mavproxy_mode.py:40-41: ``modenum = mode_mapping[mode]; self.master.set_mode(modenum)``.
    If this starts to pass through, pymavlink or MAVProxy changed: drop the workaround note."""
    conn, rx = px4_connection
    with pytest.raises(struct.error, match="not a float"):
        conn.set_mode(conn.mode_mapping()["POSCTL"])
    rx.settimeout(0.2)
    with pytest.raises(TimeoutError):
        rx.recv(65535)  # nothing was sent
