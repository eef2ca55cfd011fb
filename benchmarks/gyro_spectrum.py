"""Gyro spectrum of a simulated hover (``sim/imu.py`` on JSBSim) against a real PX4 flight's gyro.

Real: ``sensor_gyro`` of ``../shared/flights/px4-s250-manual-rates.ulg`` (PX4 2016, FMU-v4,
250-class quad; logged every 4.8 ms, 208 Hz, each sample the driver's value over its
``integral_dt`` of 4.8 ms), interpolated onto a uniform 208.3 Hz grid over two segments: on
the ground with the motors armed at idle (0.5-3.5 s) and the calmest 8 s of flight (36-44 s,
collective 0.36).

Simulated: the shipped ``hover`` scenario flown through the CLI (fixed ADRC, 1 kHz), its true
body rates passed through :class:`sitl_bridge.sim.imu.ImuModel` (ADIS16448 defaults at 1 kHz,
with and without rotor vibration), then averaged over blocks of 5 samples (200 Hz, as the
real log's integrated samples). Averaging keeps a white floor's density, so the floors
compare across the two rates.

Printed per segment and axis: the gyro noise density ``sqrt(PSD / 2)`` (the IMU plugin's
"two-sided" convention, rad/s/sqrt(Hz); ADIS16448: 3.39e-4) as the median over bands, the
RMS over 20 Hz to Nyquist, and the narrow peaks more than 8 dB above the local floor
(median-filtered PSD), with their frequencies. Welch: Hann segments of 256 samples (1.2 s,
0.8 Hz bins), linear detrend.

    .venv/bin/python benchmarks/gyro_spectrum.py [--log PATH] [--seed S]
"""

from __future__ import annotations

import argparse
import contextlib
import csv
import io
import math
import sys
import tempfile
from pathlib import Path

import numpy as np
from scipy.signal import find_peaks, medfilt, welch

from sitl_bridge.sim.imu import ImuConfig, ImuModel

LOG = Path(__file__).resolve().parents[2] / "shared" / "flights" / "px4-s250-manual-rates.ulg"
BANDS_HZ = ((1, 5), (5, 10), (10, 20), (20, 40), (40, 60), (60, 80), (80, 100))
REAL_SEGMENTS_S = {"ground, idle": (0.5, 3.5), "flight, calmest 8 s": (36.0, 44.0)}
NPERSEG = 256
PEAK_DB = 8.0
#: Vibration used for the "with vibration" case: 0.02 rad/s once per revolution in x and y,
#: 0.01 rad/s twice per revolution in z, per rotor at the hover speed (an assumption to show
#: where the lines fall, not a fit to the S250).
HOVER_RAD_S = 528.9
VIBRATION = dict(
    gyro_vibration_1x_per_rad2_s2=ImuConfig.vibration_per_rad2_s2((0.02, 0.02, 0.0), HOVER_RAD_S),
    gyro_vibration_2x_per_rad2_s2=ImuConfig.vibration_per_rad2_s2((0.0, 0.0, 0.01), HOVER_RAD_S),
)


def spectrum_summary(x: np.ndarray, fs_hz: float) -> dict:
    """Noise density per band, RMS above 20 Hz and narrow peaks of one gyro axis.

    Parameters
    ----------
    x : numpy.ndarray, shape (n,)
        Uniformly sampled gyro axis, rad/s.
    fs_hz : float
        Sample rate, Hz.

    Returns
    -------
    dict
        ``bands``: {(lo, hi): density rad/s/sqrt(Hz)}, ``rms_above_20`` rad/s,
        ``peaks``: [(frequency Hz, dB over the local floor)], strongest first (at most 4).
    """
    f, p = welch(x, fs=fs_hz, nperseg=min(NPERSEG, len(x)), detrend="linear")
    bands = {}
    for lo, hi in BANDS_HZ:
        m = (f >= lo) & (f < hi)
        bands[(lo, hi)] = float(np.sqrt(np.median(p[m]) / 2)) if m.any() else float("nan")
    hf = f >= 20.0
    rms = float(np.sqrt(p[hf].sum() * (f[1] - f[0])))
    floor = medfilt(p, 31)
    db = 10 * np.log10(p / np.maximum(floor, 1e-300))
    pk, _ = find_peaks(db, height=PEAK_DB, distance=3)
    pk = sorted((k for k in pk if f[k] > 5.0), key=lambda k: -db[k])[:4]
    return {"bands": bands, "rms_above_20": rms, "peaks": [(float(f[k]), float(db[k])) for k in pk]}


def real_gyro(path: Path) -> dict[str, tuple[np.ndarray, float]]:
    """The real log's gyro per segment, interpolated onto a uniform grid: {name: (xyz (n, 3), fs)}."""
    from pyulog import ULog

    g = ULog(str(path), message_name_filter_list=["sensor_gyro"]).get_dataset("sensor_gyro").data
    t = (g["timestamp"].astype(np.int64) - np.int64(g["timestamp"][0])) * 1e-6
    period = float(np.median(np.diff(t)))
    out = {}
    for name, (a, b) in REAL_SEGMENTS_S.items():
        m = (t >= a) & (t < b)
        tu = np.arange(t[m][0], t[m][-1], period)
        out[name] = (np.column_stack([np.interp(tu, t[m], g[k][m]) for k in ("x", "y", "z")]), 1.0 / period)
    return out


def simulated_gyro(seed: int) -> dict[str, tuple[np.ndarray, float]]:
    """The hover scenario's true rates through the IMU model, averaged to 200 Hz: {name: (xyz, fs)}."""
    from sitl_bridge.cli import main

    with tempfile.TemporaryDirectory() as tmp, contextlib.redirect_stdout(io.StringIO()):
        if main(["run", "hover", "--controller", "adrc", "--out", tmp]) != 0:
            raise SystemExit("the hover run failed")
        with open(Path(tmp) / "trace.csv", newline="") as f:
            rows = list(csv.DictReader(f))
    rates = np.array([[float(r[k]) for k in ("p_rad_s", "q_rad_s", "r_rad_s")] for r in rows])
    rotors = np.array([[float(r[f"motor{i}_rad_s"]) for i in range(1, 5)] for r in rows])
    out = {"true rates (no IMU)": (_average(rates, 5), 200.0)}
    for name, extra in (("IMU model, ADIS16448", {}), ("IMU model + vibration", VIBRATION)):
        imu = ImuModel(ImuConfig(sample_rate_hz=1000, **extra), 1000, np.random.default_rng(seed))
        meas = np.array([imu.step(rates[k], (0.0, 0.0, -9.81), rotors[k])[0] for k in range(len(rates))])
        out[name] = (_average(meas[500:], 5), 200.0)  # after the first 0.5 s
    return out


def _average(x: np.ndarray, n: int) -> np.ndarray:
    m = len(x) // n * n
    return x[:m].reshape(-1, n, x.shape[1]).mean(axis=1)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--log", type=Path, default=LOG)
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args(argv)
    if not args.log.is_file():
        print(f"error: {args.log} not found", file=sys.stderr)
        return 2
    cases = {f"real: {k}": v for k, v in real_gyro(args.log).items()}
    cases.update({f"sim: {k}": v for k, v in simulated_gyro(args.seed).items()})
    adis = ImuConfig().gyro_noise_density_rad_s_sqrt_hz
    print(f"gyro noise density sqrt(PSD/2), rad/s/sqrt(Hz), median per band (ADIS16448: {adis:.2e})")
    head = " ".join(f"{lo:>3d}-{hi:<3d}Hz" for lo, hi in BANDS_HZ)
    print(f"{'case':38s} ax {head}  rms>20Hz   peaks (Hz, dB over floor)")
    for name, (xyz, fs) in cases.items():
        for j, ax in enumerate("xyz"):
            s = spectrum_summary(xyz[:, j], fs)
            bands = " ".join(f"{s['bands'][b]:9.2e}" for b in BANDS_HZ)
            peaks = ", ".join(f"{f:.1f} ({d:.0f})" for f, d in s["peaks"]) or "-"
            print(f"{name:38s} {ax}  {bands}  {s['rms_above_20']:.2e}  {peaks}")
    print(f"(sim: rotor {HOVER_RAD_S / (2 * math.pi):.1f} Hz at hover, 2x {HOVER_RAD_S / math.pi:.1f} Hz -> aliased at "
          f"{200 - HOVER_RAD_S / math.pi:.1f} Hz in 200 Hz samples)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
