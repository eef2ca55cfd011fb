"""Tracking metrics and the paper's reward (eqs. 9-12).

Two conventions, both computed from the error against the *raw* command, in radians:

* SI integrals (primary): ITAE = sum t_k |e_k| dt, ITSE = sum t_k e_k^2 dt, IAE = sum |e_k| dt
  (rectangle rule over control steps), i.e. eq. 12 in rad and s.
* Paper convention (for comparing with Tables 2-4): the same sums without dt, over 1 kHz
  samples. This is inferred from the size of the paper's numbers (../shared/NOTES.md), not
  stated by the paper: at other control rates the paper figures are resampled to 1 kHz by
  multiplying the sums by (1 kHz * dt).

Reward per step (eqs. 9-11): R1 = -||e||_2 over the three axes in radians; +5 if every axis
is within 0.5 deg, else +3 if every axis is within 1 deg; -1000 on early termination.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

BONUS_TIGHT_RAD = math.radians(0.5)
BONUS_LOOSE_RAD = math.radians(1.0)
BONUS_TIGHT = 5.0
BONUS_LOOSE = 3.0
TERMINATION_PENALTY = -1000.0
PAPER_RATE_HZ = 1000.0


class TrackingMetrics(NamedTuple):
    """ITAE (rad s^2 or paper units), ITSE (rad^2 s^2 ...), IAE of one axis."""

    itae: float
    itse: float
    iae: float

    def as_dict(self) -> dict[str, float]:
        """Plain dict for JSON."""
        return {"itae": self.itae, "itse": self.itse, "iae": self.iae}


def step_reward(e_roll_rad: float, e_pitch_rad: float, e_yaw_rad: float, terminated: bool = False) -> float:
    """Reward of one step, eqs. 9-11 (errors in rad)."""
    r = -math.sqrt(e_roll_rad * e_roll_rad + e_pitch_rad * e_pitch_rad + e_yaw_rad * e_yaw_rad)
    m = max(abs(e_roll_rad), abs(e_pitch_rad), abs(e_yaw_rad))
    if m <= BONUS_TIGHT_RAD:
        r += BONUS_TIGHT
    elif m <= BONUS_LOOSE_RAD:
        r += BONUS_LOOSE
    if terminated:
        r += TERMINATION_PENALTY
    return r


def rewards(errors_rad: np.ndarray) -> np.ndarray:
    """Vectorised :func:`step_reward` (without termination) for errors of shape (n, 3)."""
    e = np.asarray(errors_rad, dtype=float)
    r = -np.sqrt((e * e).sum(axis=1))
    m = np.abs(e).max(axis=1)
    r += np.where(m <= BONUS_TIGHT_RAD, BONUS_TIGHT, np.where(m <= BONUS_LOOSE_RAD, BONUS_LOOSE, 0.0))
    return r


def tracking_metrics(t_s: np.ndarray, e_rad: np.ndarray, dt_s: float) -> TrackingMetrics:
    """SI integrals of one axis's error: t_s and e_rad shape (n,), dt_s the step, s."""
    t = np.asarray(t_s, dtype=float)
    e = np.abs(np.asarray(e_rad, dtype=float))
    return TrackingMetrics(float((t * e).sum() * dt_s), float((t * e * e).sum() * dt_s), float(e.sum() * dt_s))


def paper_metrics(t_s: np.ndarray, e_rad: np.ndarray, dt_s: float) -> TrackingMetrics:
    """The paper's convention: sums over 1 kHz samples without dt (see module docstring)."""
    si = tracking_metrics(t_s, e_rad, dt_s)
    scale = PAPER_RATE_HZ
    return TrackingMetrics(si.itae * scale, si.itse * scale, si.iae * scale)
