"""Command and disturbance profiles evaluated on a time grid (pure numpy).

A command is per axis: piecewise-constant steps ``[(t_s, angle_rad), ...]`` (zero before the
first step; a recorded setpoint series is the same thing with one step per sample) or a
linear chirp sweep ``A sin(2 pi (f0 t' + (f1 - f0) t'^2 / (2 T)))`` for
``t' = t - start`` in [0, T] (zero outside). A disturbance window adds a body torque (N m,
FRD) over [start, end): ``step`` (constant) or ``one-minus-cosine`` (0.5 (1 - cos(2 pi
(t - start) / (end - start))) times the peak, the JSBSim/FAA discrete-gust shape).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


def hold(steps: tuple[tuple[float, float], ...], t_s: np.ndarray) -> np.ndarray:
    """Previous-value hold of ``(t, value)`` pairs (times non-decreasing) at ``t_s``; zero before.

    At a time shared by several pairs the last one counts. O(n log m): a recorded series of
    thousands of samples costs no more than a few steps.
    """
    if not steps:
        return np.zeros_like(t_s, dtype=float)
    times = np.fromiter((t for t, _ in steps), dtype=float, count=len(steps)) - 1e-12
    values = np.fromiter((v for _, v in steps), dtype=float, count=len(steps))
    idx = np.searchsorted(times, t_s, side="right") - 1
    return np.where(idx >= 0, values[np.maximum(idx, 0)], 0.0)


@dataclass(frozen=True)
class StepsCommand:
    """Piecewise-constant command on one axis: (t_s, angle_rad) pairs, sorted by time."""

    axis: int
    steps: tuple[tuple[float, float], ...]

    def evaluate(self, t_s: np.ndarray) -> np.ndarray:
        """Command in rad at the times ``t_s`` (shape (n,))."""
        return hold(self.steps, t_s)


@dataclass(frozen=True)
class SweepCommand:
    """Linear chirp on one axis."""

    axis: int
    start_s: float
    duration_s: float
    f0_hz: float
    f1_hz: float
    amplitude_rad: float

    def evaluate(self, t_s: np.ndarray) -> np.ndarray:
        """Command in rad at the times ``t_s``."""
        tp = t_s - self.start_s
        k = (self.f1_hz - self.f0_hz) / self.duration_s
        phase = 2.0 * math.pi * (self.f0_hz * tp + 0.5 * k * tp * tp)
        inside = (tp >= 0.0) & (tp <= self.duration_s)
        return np.where(inside, self.amplitude_rad * np.sin(phase), 0.0)


@dataclass(frozen=True)
class TorqueWindow:
    """Body torque disturbance (N m, FRD) over [start_s, end_s)."""

    start_s: float
    end_s: float
    shape: str
    torque_nm: tuple[float, float, float]

    def evaluate(self, t_s: np.ndarray) -> np.ndarray:
        """Torque at the times ``t_s``, shape (n, 3)."""
        inside = (t_s >= self.start_s - 1e-12) & (t_s < self.end_s - 1e-12)
        if self.shape == "step":
            w = inside.astype(float)
        elif self.shape == "one-minus-cosine":
            w = np.where(inside, 0.5 * (1.0 - np.cos(2.0 * math.pi * (t_s - self.start_s) / (self.end_s - self.start_s))), 0.0)
        else:
            raise ValueError(f"unknown disturbance shape {self.shape!r}")
        return w[:, None] * np.asarray(self.torque_nm, dtype=float)[None, :]


def command_table(commands: tuple, t_s: np.ndarray) -> np.ndarray:
    """Sum of all commands per axis at ``t_s``: shape (n, 3), rad."""
    out = np.zeros((t_s.shape[0], 3))
    for c in commands:
        out[:, c.axis] += c.evaluate(t_s)
    return out


def torque_table(windows: tuple, t_s: np.ndarray) -> np.ndarray:
    """Sum of all disturbance windows at ``t_s``: shape (n, 3), N m."""
    out = np.zeros((t_s.shape[0], 3))
    for w in windows:
        out += w.evaluate(t_s)
    return out
