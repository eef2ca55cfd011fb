"""What the controller sees of the vehicle: the autopilot's view of a state, one implementation.

A view is ``(roll, pitch, yaw rad, p, q, r rad/s, vd m/s, alt m)``. Of the ideal vehicle it is
the true state after the MAVLink round trip (:func:`~sitl_bridge.transport.codec.
controller_view`). With the scenario's IMU on, the body rates are the IMU's gyro as HIL_SENSOR
carries it (float32); with the attitude estimator on, the attitude and the rates are the
estimator's (:class:`~sitl_bridge.core.estimator.AttitudeEstimator`, updated on every new IMU
sample, started at the initial attitude as a boot alignment would). Velocity and height stay
the state's (GPS and barometer errors are not modelled).
"""

from __future__ import annotations

import struct
from collections.abc import Callable

from sitl_bridge.core.estimator import AttitudeEstimator
from sitl_bridge.core.frames import euler_to_quat
from sitl_bridge.core.types import VehicleState
from sitl_bridge.sim.realism import RealismConfig
from sitl_bridge.transport.codec import controller_view, quantize_state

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
    est: list = [None, -1, None, 0, None, (0.0, 0.0, 0.0)]  # estimator, samples seen, last output, calls, v, a

    def observe_estimated(state: VehicleState) -> View:
        roll, pitch, yaw, _p, _q, _r, vd, alt = controller_view(state)
        if est[3] % gps_every == 0:  # a new velocity fix: the acceleration over the last interval
            q = quantize_state(state)
            v = (q.vn_m_s, q.ve_m_s, q.vd_m_s)
            if est[4] is not None:
                v0 = est[4]
                est[5] = ((v[0] - v0[0]) / gps_dt_s, (v[1] - v0[1]) / gps_dt_s, (v[2] - v0[2]) / gps_dt_s)
            est[4] = v
        est[3] += 1
        n, sample = sensor()
        e = est[0]
        if e is None:  # boot alignment: the initial attitude as the codec delivers it
            e = est[0] = AttitudeEstimator(cfg, initial_q=euler_to_quat(roll, pitch, yaw))
        if n != est[1]:
            g = unpack(pack(*sample))
            out = e.update(g[:3], g[3:], dt_s, None, est[5])
            est[1] = n
            if out is not None:
                est[2] = (out.roll_rad, out.pitch_rad, out.yaw_rad, out.p_rad_s, out.q_rad_s, out.r_rad_s)
        if est[2] is None:
            return roll, pitch, yaw, _p, _q, _r, vd, alt
        a = est[2]
        return a[0], a[1], a[2], a[3], a[4], a[5], vd, alt

    return observe_estimated
