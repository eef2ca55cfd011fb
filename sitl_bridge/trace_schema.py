"""The one trace schema: every column of a run's trace, which side produces which.

The in-process loop records whole rows; the simulator process records the columns it knows
(:data:`SIM_COLUMNS`: the true state, the rotor commands the FDM received, the disturbance)
and the autopilot process the columns it knows (:data:`CONTROL_COLUMNS`: the setpoint and
what the controller did), both into the same row layout with NaN elsewhere. Column names
carry their units.
"""

from __future__ import annotations

import numpy as np

#: Every column of a trace, in ``trace.csv`` order.
TRACE_COLUMNS = (
    "t_s",
    "roll_rad", "pitch_rad", "yaw_rad",
    "roll_cmd_rad", "pitch_cmd_rad", "yaw_cmd_rad",
    "p_rad_s", "q_rad_s", "r_rad_s",
    "north_m", "east_m", "alt_m", "vd_m_s",
    "motor1_rad_s", "motor2_rad_s", "motor3_rad_s", "motor4_rad_s",
    "motor1_cmd_rad_s", "motor2_cmd_rad_s", "motor3_cmd_rad_s", "motor4_cmd_rad_s",
    "thrust_n",
    "b_roll", "wc_roll", "z3_roll", "u_roll",
    "b_pitch", "wc_pitch", "z3_pitch", "u_pitch",
    "b_yaw", "wc_yaw", "z3_yaw", "u_yaw",
    "dist_x_nm", "dist_y_nm", "dist_z_nm",
)  # fmt: skip
#: Columns the controller side produces (setpoint and controller output).
CONTROL_COLUMNS = (
    "roll_cmd_rad", "pitch_cmd_rad", "yaw_cmd_rad", "thrust_n",
    "b_roll", "wc_roll", "z3_roll", "u_roll",
    "b_pitch", "wc_pitch", "z3_pitch", "u_pitch",
    "b_yaw", "wc_yaw", "z3_yaw", "u_yaw",
)  # fmt: skip
#: Columns the simulator side produces (everything else, ``t_s`` included).
SIM_COLUMNS = tuple(c for c in TRACE_COLUMNS if c not in CONTROL_COLUMNS)
COLUMN_INDEX = {c: i for i, c in enumerate(TRACE_COLUMNS)}
#: Indices of :data:`CONTROL_COLUMNS` in a row.
CONTROL_INDEX = np.array([COLUMN_INDEX[c] for c in CONTROL_COLUMNS])
#: Columns of a controller row file that :func:`sitl_bridge.row_files.fill_control` needs: ``t_s``, then the control columns.
CONTROL_READ_COLUMNS = np.concatenate(([COLUMN_INDEX["t_s"]], CONTROL_INDEX))


def columns(rows: np.ndarray) -> dict[str, np.ndarray]:
    """Rows of layout :data:`TRACE_COLUMNS` -> column name -> array."""
    return {c: rows[:, i] for i, c in enumerate(TRACE_COLUMNS)}
