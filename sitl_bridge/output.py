"""Writes a run's files, once, in one place: summary.json, trace.csv, response.png.

Also owns where a run's files go by default (``runs/<scenario>-<controller>/``) and the
plain-text metrics table the commands print.
"""

from __future__ import annotations

import csv
import json
import logging
import math
from pathlib import Path

import numpy as np

from sitl_bridge.config import Scenario
from sitl_bridge.core.types import AXES
from sitl_bridge.results import TRACE_COLUMNS, RunResult

log = logging.getLogger(__name__)


def _json_safe(x):
    if isinstance(x, float) and not math.isfinite(x):
        return None
    if isinstance(x, dict):
        return {k: _json_safe(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_json_safe(v) for v in x]
    return x


def write_trace_csv(result: RunResult, path: Path) -> None:
    """One row per control step, columns :data:`sitl_bridge.results.TRACE_COLUMNS`."""
    cols = [result.trace[c] for c in TRACE_COLUMNS]
    with path.open("w", newline="") as f:
        w = csv.writer(f)
        w.writerow(TRACE_COLUMNS)
        for row in zip(*cols):
            w.writerow([repr(float(v)) for v in row])


def read_trace_csv(path: Path) -> dict[str, np.ndarray]:
    """Read a ``trace.csv`` back into column arrays."""
    data = np.genfromtxt(path, delimiter=",", names=True)
    return {name: np.atleast_1d(data[name]) for name in data.dtype.names}


def plot_response(result: RunResult, path: Path) -> None:
    """Command and response per commanded axis (paper Fig. 6a) and the gains (Fig. 6b)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    tr = result.trace
    axes_idx = result.commanded_axes or (1,)
    n = len(axes_idx)
    fig, ax = plt.subplots(n + 1, 1, figsize=(8, 2.6 * (n + 1)), sharex=True, squeeze=False)
    t = tr["t_s"]
    for row, i in enumerate(axes_idx):
        a = AXES[i]
        ax[row, 0].plot(t, np.degrees(tr[f"{a}_cmd_rad"]), "k--", lw=1.0, label="command")
        ax[row, 0].plot(t, np.degrees(tr[f"{a}_rad"]), lw=1.4, label=result.controller)
        ax[row, 0].set_ylabel(f"{a} (deg)")
        ax[row, 0].grid(alpha=0.3)
        ax[row, 0].legend(loc="best", fontsize=8)
    g = ax[n, 0]
    gr = g.twinx()
    shown = False
    for i in axes_idx:
        a = AXES[i]
        if np.isfinite(tr[f"wc_{a}"]).any():
            g.plot(t, tr[f"wc_{a}"], lw=1.2, label=f"w_c {a} (rad/s)")
            gr.plot(t, tr[f"b_{a}"], lw=1.2, ls=":", label=f"b {a}")
            shown = True
    if shown:
        g.set_ylabel("w_c (rad/s)")
        gr.set_ylabel("b")
        g.legend(loc="upper left", fontsize=8)
        gr.legend(loc="upper right", fontsize=8)
    else:
        g.text(0.5, 0.5, f"{result.controller}: no ADRC gains", ha="center", va="center", transform=g.transAxes)
    g.set_xlabel("t (s)")
    g.grid(alpha=0.3)
    title = f"{result.scenario} / {result.controller}"
    if result.diverged:
        title += f" (DIVERGED: {result.reason})"
    fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def write_run(result: RunResult, out_dir: Path, plot: bool = True) -> dict:
    """Write summary.json, trace.csv and (optionally) response.png into ``out_dir``."""
    out_dir.mkdir(parents=True, exist_ok=True)
    summary = result.summary()
    (out_dir / "summary.json").write_text(json.dumps(_json_safe(summary), indent=2) + "\n")
    write_trace_csv(result, out_dir / "trace.csv")
    if plot:
        try:
            plot_response(result, out_dir / "response.png")
        except Exception as exc:  # a plotting failure must not lose the run's data
            log.error("could not plot %s: %s", out_dir / "response.png", exc)
    return summary


def metrics_table(summary: dict) -> str:
    """A plain-text table of the SI and paper-convention metrics."""
    lines = [
        f"scenario {summary['scenario']}  controller {summary['controller']}  "
        f"sim {summary['sim_time_s']:.3f} s  wall {summary['wall_time_s']:.3f} s  "
        f"realtime x{summary['realtime_factor']:.1f}" + ("  DIVERGED: " + summary["reason"] if summary["diverged"] else ""),
        f"{'axis':<6} {'ITAE':>10} {'ITSE':>11} {'IAE':>10} | {'paper ITAE':>10} {'ITSE':>9} {'IAE':>9}",
    ]
    pm = summary["paper_metrics"]
    for axis, m in summary["metrics"].items():
        p = pm[axis]
        lines.append(
            f"{axis:<6} {m['itae']:>10.5f} {m['itse']:>11.6f} {m['iae']:>10.5f} | "
            f"{p['itae']:>10.3f} {p['itse']:>9.4f} {p['iae']:>9.3f}"
        )
    lines.append(f"reward (eqs. 9-11) {pm['reward']:.0f}   SI integrals in rad, s; paper columns: sums over 1 kHz samples")
    return "\n".join(lines)


def default_out_dir(scenario: Scenario, controller_name: str) -> Path:
    """``runs/<scenario>-<controller>/``."""
    return Path("runs") / f"{scenario.name}-{controller_name}"
