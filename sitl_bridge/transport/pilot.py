"""The pilot: a ground-station-like component that flies a scenario's command profile.

It sends SET_ATTITUDE_TARGET for the scenario's setpoint at the time of every ATTITUDE the
autopilot streams (so it follows simulation time, at any speed), arms the vehicle with
COMMAND_LONG, and identifies itself as a GCS (sysid 255). Used by ``up --pilot``.
"""

from __future__ import annotations

import time

from pymavlink.dialects.v20 import common as mavlink

from sitl_bridge.config import Scenario
from sitl_bridge.stages import ScenarioTables
from sitl_bridge.transport import wire
from sitl_bridge.transport.link import Link
from sitl_bridge.transport.signing import SigningKey
from sitl_bridge.transport.stop import StopRequest

PILOT_SYSID = 255
PILOT_COMPID = mavlink.MAV_COMP_ID_MISSIONPLANNER


def serve_pilot(
    scenario: Scenario, url: str, arm: bool = True, signing_key: SigningKey | None = None, stop: StopRequest | None = None
) -> int:
    """Fly the scenario's commands until ``stop`` is set (signed with ``signing_key``); returns the setpoints sent."""
    stop = StopRequest() if stop is None else stop
    tables = ScenarioTables.from_scenario(scenario)
    dt_s = scenario.sim.control_dt_s
    link = Link(url, PILOT_SYSID, PILOT_COMPID, accept_targets=False, signing_key=signing_key)
    hb = wire.heartbeat(mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, mavlink.MAV_STATE_ACTIVE)
    next_hb = 0.0
    target: int | None = None
    armed_ack = not arm
    next_arm = 0.0
    sent = 0
    try:
        while not stop.requested:
            now = time.monotonic()
            if now >= next_hb:
                link.send(hb)
                next_hb = now + (1.0 if target is not None else 0.05)
            if target is not None and not armed_ack and now >= next_arm:
                link.send(wire.command_long(target, 1, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1))
                next_arm = now + 0.5
            for m in link.poll(0.05):
                mtype = m.get_type()
                if target is None and m.get_srcComponent() == 1:
                    target = m.get_srcSystem()  # the autopilot (any of its messages)
                elif mtype == "COMMAND_ACK" and m.command == mavlink.MAV_CMD_COMPONENT_ARM_DISARM:
                    armed_ack = m.result == mavlink.MAV_RESULT_ACCEPTED
                elif mtype == "ATTITUDE" and target is not None:
                    k = min(max(round(m.time_boot_ms * 1e-3 / dt_s), 0), tables.t_s.size - 1)
                    link.send(wire.encode_attitude_target_set(tables.setpoint(k), m.time_boot_ms, target, 1))
                    sent += 1
    finally:
        link.close()
    return sent
