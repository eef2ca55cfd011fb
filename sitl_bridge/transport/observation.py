"""What the controller sees of the vehicle: the autopilot's view of a state, one implementation.

A view is ``(roll, pitch, yaw rad, p, q, r rad/s, vd m/s, alt m)``. Of the ideal vehicle it is
the true state after the MAVLink round trip (:func:`~sitl_bridge.transport.codec.
controller_view`). With the scenario's IMU on, the body rates are the IMU's gyro as HIL_SENSOR
carries it (float32); with the attitude estimator on, the attitude and the rates are the
estimator's (:class:`~sitl_bridge.core.estimator.AttitudeEstimator`, updated on every new IMU
sample, started at the initial attitude as a boot alignment would). Velocity and height stay
the state's (GPS and barometer errors are not modelled).

One view for both places that fly a controller: the in-process loop
(:class:`~sitl_bridge.loop.ScenarioLoop`, ``sensor`` reading the simulated IMU) and the
autopilot process (:class:`~sitl_bridge.transport.autopilot.Autopilot`, ``sensor`` reading the
decoded HIL_SENSOR); it lives in ``transport`` because the autopilot uses it and its first step
is the codec's rounding.
"""

from __future__ import annotations

import struct
from collections.abc import Callable

from sitl_bridge.core.estimator import AttitudeEstimator
from sitl_bridge.core.frames import euler_to_quat
from sitl_bridge.core.types import VehicleState
from sitl_bridge.sim.realism import RealismConfig
from sitl_bridge.transport.codec import HOME, controller_view, quantize_state, wire_vd_alt

View = tuple[float, float, float, float, float, float, float, float]
_F32X6 = struct.Struct("<6f")


#: Rate of the velocity the estimator's acceleration compensation differentiates, Hz (a GPS).
GPS_RATE_HZ = 10


def make_observe(
    realism: RealismConfig, sensor: Callable[[], tuple[int, tuple[float, ...] | None]] | None, control_rate_hz: int
) -> Callable[[VehicleState], View]:
    """``observe(state) -> View`` for a scenario's realism, called once per control step.

    ``sensor()`` returns ``(samples, sample)``: how many IMU samples have been taken and the
    latest (gyro p, q, r rad/s, specific force x, y, z m/s^2), as the simulator sent it. The
    estimator's acceleration compensation (PX4 ATT_ACC_COMP) differentiates the velocity as
    the codec delivers it at :data:`GPS_RATE_HZ`.
    """
    if realism.imu is None:
        return controller_view
    pack, unpack = _F32X6.pack, _F32X6.unpack
    if realism.estimator is None:

        def observe_imu(state: VehicleState) -> View:
            roll, pitch, yaw, _p, _q, _r, vd, alt = controller_view(state)
            g = unpack(pack(*sensor()[1]))
            return roll, pitch, yaw, g[0], g[1], g[2], vd, alt

        return observe_imu
    dt_s = 1.0 / realism.imu.sample_rate_hz
    cfg = realism.estimator
    gps_every = max(1, control_rate_hz // GPS_RATE_HZ)
    gps_dt_s = gps_every / control_rate_hz
    estimator: AttitudeEstimator | None = None  # made at the first call (boot alignment)
    seen = -1  # IMU samples fused so far
    last: tuple[float, ...] | None = None  # the estimate's attitude and rates
    calls = 0
    v_fix: tuple[float, float, float] | None = None  # the last velocity fix, m/s (NED)
    accel_ned = (0.0, 0.0, 0.0)  # its derivative over the last fix interval, m/s^2
    vd_i, alt_i = VehicleState._fields.index("vd_m_s"), VehicleState._fields.index("alt_m")
    home_alt_m = HOME.alt_m  # the codec's home, as controller_view's

    def observe_estimated(state: VehicleState) -> View:
        nonlocal estimator, seen, last, calls, v_fix, accel_ned
        if calls % gps_every == 0:  # a new velocity fix: the acceleration over the last interval
            s = quantize_state(state)
            v = (s.vn_m_s, s.ve_m_s, s.vd_m_s)
            if v_fix is not None:
                accel_ned = ((v[0] - v_fix[0]) / gps_dt_s, (v[1] - v_fix[1]) / gps_dt_s, (v[2] - v_fix[2]) / gps_dt_s)
            v_fix = v
        calls += 1
        n, sample = sensor()
        if estimator is None:  # boot alignment: the initial attitude as the codec delivers it
            roll, pitch, yaw = controller_view(state)[:3]
            estimator = AttitudeEstimator(cfg, initial_q=euler_to_quat(roll, pitch, yaw))
        if n != seen:
            out = estimator.update_sample(unpack(pack(*sample)), dt_s, accel_ned)
            seen = n
            if out is not None:
                last = out[4:]  # roll, pitch, yaw, p, q, r
        if last is None:
            return controller_view(state)
        # the down velocity and the height as the codec delivers them (controller_view's, without
        # the attitude the estimate replaces)
        return last + wire_vd_alt(state[vd_i], state[alt_i], home_alt_m)

    return observe_estimated
