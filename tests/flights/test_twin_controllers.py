"""The vehicle's own firmware controller and our ADRC on a twin's axis model (``replay --twin``).

A synthetic PX4 flight whose truth is known: PX4's cascaded angle-P / rate-PID (``MC_PITCH*``
gains in the log's parameters) flew an axis d(omega)/dt = b k_out u_lag + d with a motor lag,
logged at 50 Hz. Flown again on the twin with the true model the firmware controller must give
the logged flight back (the twin's validation); on a twin with the wrong b it must not; our ADRC
on the same twin tracks the same setpoints.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from sitl_bridge.core.firmware import px4_controller
from sitl_bridge.flights import closed_loop as cl
from sitl_bridge.flights.model import S_ATTITUDE_EULER, S_ATTITUDE_SP_EULER, S_RATES, FlightLog, Series
from sitl_bridge.flights.twin import compare_on_twin, fly_axis_on_twin

PARAMS = {"MC_PITCH_P": 6.5, "MC_PITCHRATE_P": 0.15, "MC_PITCHRATE_I": 0.2, "MC_PITCHRATE_D": 0.003,
          "MC_PITCHRATE_K": 1.0, "MC_PITCHRATE_MAX": 220.0, "MC_PR_INT_LIM": 0.3}  # fmt: skip
B, K_OUT, TAU_S = 30.0, 0.5, 0.02  # rad/s^2 per unit differential, differential per unit output, s
LOG_HZ = 50


def _steps(t: np.ndarray) -> np.ndarray:
    """Pitch setpoint, rad: +8 deg at 0.5 s, -5 deg at 3 s, 0 at 6 s."""
    return np.radians(np.where(t < 0.5, 0.0, np.where(t < 3.0, 8.0, np.where(t < 6.0, -5.0, 0.0))))


def _synthetic_px4_flight(duration_s: float = 8.0) -> FlightLog:
    ctrl = px4_controller(PARAMS, "pitch")
    hz = cl.PID_CONTROL_HZ
    grid = np.arange(int(duration_s * hz)) / hz
    ang, rate, _ = cl.simulate_axis(ctrl, grid, _steps(grid), None, 0.0, 0.0, B * K_OUT, TAU_S, dt_s=1.0 / hz)
    every = int(hz) // LOG_HZ
    t = grid[::every]
    z = np.zeros_like(t)

    def series(name: str, values: np.ndarray, unit: str) -> Series:
        return Series(name, t, np.stack([z, values, z], axis=1), unit, "synthetic", float(LOG_HZ), ("roll", "pitch", "yaw"))

    sp = _steps(t)
    return FlightLog(
        path="synthetic-px4.ulg", format="ulog", firmware="PX4", firmware_version="v1.14", vehicle_type="multicopter",
        vehicle_evidence="synthetic", frame=None, parameters=dict(PARAMS),
        series={S_ATTITUDE_EULER: series(S_ATTITUDE_EULER, ang[::every], "rad"),
                S_RATES: series(S_RATES, rate[::every], "rad/s"),
                S_ATTITUDE_SP_EULER: series(S_ATTITUDE_SP_EULER, sp, "rad")},
        missing=(), duration_s=float(t[-1]),
    )  # fmt: skip


def _model(b: float = B, k_out: float | None = K_OUT) -> dict:
    return {"identifiable": True, "b": b, "b_unit": "unit arm x output", "tau_s": TAU_S, "delay_s": 0.0,
            "disturbance": 0.0, "k_out": k_out, "method": "closed-loop"}  # fmt: skip


@pytest.fixture(scope="module")
def px4_flight() -> FlightLog:
    return _synthetic_px4_flight()


def test_the_firmware_controller_on_the_true_twin_gives_the_logged_flight_back(px4_flight) -> None:
    ctrl = cl.vehicle_controller(px4_flight, "pitch")
    assert ctrl is not None and ctrl.firmware == "PX4" and ctrl.gains.rate_p == pytest.approx(0.15)
    row = fly_axis_on_twin(px4_flight, "pitch", _model(), ctrl, (0.0, px4_flight.duration_s), "PX4 on the twin")
    assert not isinstance(row, str), row
    logged_std = float(np.degrees(np.std(px4_flight.attitude_euler().values[:, 1])))
    assert logged_std > 3.0  # the steps moved it
    assert row.vs_log_angle_rms_deg < 0.02 * logged_std
    assert row.rate_corr > 0.999 and not row.noise_level


def test_a_twin_with_the_wrong_b_does_not_reproduce_the_log(px4_flight) -> None:
    ctrl = cl.vehicle_controller(px4_flight, "pitch")
    right = fly_axis_on_twin(px4_flight, "pitch", _model(), ctrl, (0.0, px4_flight.duration_s), "true")
    wrong = fly_axis_on_twin(px4_flight, "pitch", _model(b=3.0 * B), ctrl, (0.0, px4_flight.duration_s), "wrong")
    assert wrong.vs_log_rate_rms_rad_s > 10.0 * right.vs_log_rate_rms_rad_s
    assert wrong.rate_corr < right.rate_corr


def test_without_the_output_scale_a_firmware_pid_is_not_flown(px4_flight) -> None:
    ctrl = cl.vehicle_controller(px4_flight, "pitch")
    why = fly_axis_on_twin(px4_flight, "pitch", _model(k_out=None), ctrl, (0.0, px4_flight.duration_s), "x")
    assert isinstance(why, str) and "output scale" in why


def test_compare_on_twin_rows_the_log_its_controller_and_ours(px4_flight) -> None:
    twin = {"axes": {"pitch": _model(), "roll": {"identifiable": False, "reason": "not identifiable: no excitation"}}}
    rows, notes = compare_on_twin(px4_flight, twin, (0.0, px4_flight.duration_s))
    assert [r.flown for r in rows] == ["logged vehicle", "PX4 controller on the twin", "our ADRC on the twin"]
    log_row, fw_row, ours = rows
    assert fw_row.tracking_rms == pytest.approx(log_row.tracking_rms, rel=0.05)  # like with like
    # our ADRC (b = the twin's, w_c 22.2, within the firmware's authority) tracks the same steps
    assert math.isfinite(ours.tracking_rms) and ours.tracking_rms < 3.0 * log_row.tracking_rms
    assert "b 30" in ours.controller and not notes
