"""A campaign's aggregate files: ``stats.json``, ``summary.md`` and plots.

Per controller: runs, divergence count, percentiles of each metric over the runs that did
not diverge, also apart for the runs with a yaw gust (which can exceed the rotors' yaw
authority and then dominate every total); paired differences against the reference
controller (mean with a bootstrap confidence interval, and the median, each labelled) with
:mod:`.stats`. Plots: metric distributions per controller, yaw-gust runs apart
(``metrics.png``), divergence against payload (``divergence_payload.png``, one panel: the
payloads are the same for every controller) and ITAE against the gust
(``divergence_gust.png``, every controller on one panel).
"""

from __future__ import annotations

import json
import logging
import math
from pathlib import Path

import numpy as np

from sitl_bridge.evaluation.campaign import CampaignResult
from sitl_bridge.evaluation.campaign_spec import campaign_airframe
from sitl_bridge.evaluation.stats import paired, summarise
from sitl_bridge.fileio import save_figure, write_text
from sitl_bridge.output import json_safe

log = logging.getLogger(__name__)

STAT_METRICS = ("itae", "itse", "iae", "reward")
#: Axis labels of the paper-convention metrics as the campaign sums them (sums over 1 kHz samples, no dt).
METRIC_LABELS = {
    "itae": "ITAE, sum of t|e| over 1 kHz samples (rad s)",
    "itse": "ITSE, sum of t e^2 over 1 kHz samples (rad^2 s)",
    "iae": "IAE, sum of |e| over 1 kHz samples (rad)",
    "reward": "reward, eqs. 9-11 (per 1 kHz step)",
}


def campaign_stats(result: CampaignResult) -> dict:
    """The stats.json document: ``per_controller`` and ``paired`` (see :mod:`.stats`)."""
    spec = result.spec
    return {
        "campaign": spec.name,
        "source": spec.source,
        "runs": len(result.rows) // max(1, len(spec.controllers)),
        "controllers": list(spec.controllers),
        "reference": spec.reference,
        "airframe": campaign_airframe(spec),
        "confidence": spec.confidence,
        "bootstrap": spec.bootstrap,
        "convention": "paper convention (sums over 1 kHz samples, rad) summed over roll, pitch and yaw; reward eqs. 9-11",
        "per_controller": summarise(result.rows, spec.controllers, STAT_METRICS),
        "paired": paired(result.rows, spec.controllers, spec.reference, STAT_METRICS, spec.confidence, spec.bootstrap, spec.seed),
    }


def _g(v, f: str = "{:.4g}") -> str:
    return "-" if v is None or (isinstance(v, float) and not math.isfinite(v)) else f.format(v)


def write_campaign_report(result: CampaignResult, plots: bool = True) -> dict:
    """Write stats.json, summary.md (and the plots) into the campaign folder; returns the stats."""
    out = result.out_dir
    st = campaign_stats(result)
    write_text(out / "stats.json", json.dumps(json_safe(st), indent=2) + "\n")
    spec = result.spec
    pct = int(round(100 * spec.confidence))
    lines = [
        f"# Campaign {spec.name}",
        "",
        f"{spec.description}".strip(),
        "",
        f"{st['runs']} runs x {len(spec.controllers)} controllers from `{spec.source}` (seed {spec.seed}); metrics "
        f"{st['convention']}. Percentiles over the runs that did not diverge.",
        "",
        f"Airframe: {st['airframe']}.",
        "",
        "ITAE in rad s, ITSE in rad^2 s, IAE in rad (sums over 1 kHz samples of the error in rad, no dt: the "
        "convention of the paper's tables); p50 is the median.",
        "",
        "| controller | runs | diverged | ITAE p50 (median) | ITAE p95 | ITSE p50 | IAE p50 | IAE p95 | reward p50 | reward p5 |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for c, e in st["per_controller"].items():
        m = {k: (e[k] or {}) for k in STAT_METRICS}
        lines.append(
            f"| {c} | {e['runs']} | {e['diverged']} | {_g(m['itae'].get('p50'))} | {_g(m['itae'].get('p95'))} |"
            f" {_g(m['itse'].get('p50'))} | {_g(m['iae'].get('p50'))} | {_g(m['iae'].get('p95'))} |"
            f" {_g(m['reward'].get('p50'), '{:.0f}')} | {_g(m['reward'].get('p5'), '{:.0f}')} |"
        )
    lines += ["", *_effort_table(result), "", *_yaw_apart(result), ""]
    lines += [
        f"Paired differences against **{spec.reference}** (controller - reference over the runs where neither "
        f"diverged: the **mean** with its {pct} % percentile-bootstrap interval, {spec.bootstrap} resamples, and the "
        "**median** of the per-run differences, in their own columns; `better` = share of runs where the controller "
        "was better. A few runs with large errors (the yaw gusts above) weigh on the mean; the median does not):",
        "",
        "| controller | pairs | only it diverged | only ref diverged | ITAE mean diff [CI] | ITAE median diff | better |"
        " IAE mean diff [CI] | IAE median diff | better | reward mean diff [CI] | reward median diff |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for c, e in st["paired"].items():
        cells = [c, str(e["pairs"]), str(e["only_this_diverged"]), str(e["only_reference_diverged"])]
        for m in ("itae", "iae", "reward"):
            d = e[m]
            if d is None:
                cells += ["-", "-"] + (["-"] if m != "reward" else [])
                continue
            cells.append(f"{_g(d['mean_diff'])} [{_g(d['ci_low'])}, {_g(d['ci_high'])}]")
            cells.append(_g(d["median_diff"]))
            if m != "reward":
                cells.append(f"{100 * d['better_fraction']:.0f} %")
        lines.append("| " + " | ".join(cells) + " |")
    lines.append("")
    if plots:
        for p, cap in write_campaign_plots(result):
            lines.append(f"- [{p.name}]({p.name}): {cap}")
        lines.append("")
    text = "\n".join(lines)
    write_text(out / "summary.md", text)
    from sitl_bridge.report_html import write_html_report

    write_html_report(out / "report.html", f"Campaign {spec.name}", text)
    return st


def _effort_table(result: CampaignResult) -> list[str]:
    """Per controller: sustained oscillations, median RMS du/dt and time at a motor limit (runs not diverged)."""
    lines = [
        "Effort and oscillation (runs that did not diverge): runs with a sustained oscillation on any axis (in the "
        "quiet windows between command changes, disturbances and events), the median of the RMS du/dt of roll and "
        "pitch together (N/s) and of the time with a rotor command at a limit:",
        "",
        "| controller | oscillating runs | RMS du/dt p50 (N/s) | at a motor limit p50 |",
        "|---|---|---|---|",
    ]
    for c in result.spec.controllers:
        ok = [r for r in result.rows if r["controller"] == c and not r["diverged"]]
        rate = [float(r["du_dt_rms"]) for r in ok if r.get("du_dt_rms", "") != ""]
        lim = [float(r["time_at_motor_limit"]) for r in ok if r.get("time_at_motor_limit", "") != ""]
        osc = sum(1 for r in ok if r.get("oscillation") is True)
        med = _g(float(np.median(rate))) if rate else "-"
        lines.append(f"| {c} | {osc} of {len(ok)} | {med} | {_g(100 * float(np.median(lim)), '{:.1f} %') if lim else '-'} |")
    return lines


def _is_yaw_gust(row: dict) -> bool:
    return row.get("gust_axis") == "yaw" and float(row.get("gust_torque_nm") or 0.0) != 0.0


def _yaw_apart(result: CampaignResult) -> list[str]:
    """Median ITAE / ITSE / IAE per controller, the runs with a yaw gust apart from the others."""
    rows = result.rows
    ctrls = list(result.spec.controllers)
    yaw = [r for r in rows if _is_yaw_gust(r)]
    other = [r for r in rows if not _is_yaw_gust(r)]
    n = len(ctrls) or 1
    lines = [
        f"Apart: the {len(yaw) // n} runs with a yaw gust (a yaw torque can exceed the rotors' yaw authority, about "
        f"0.28 N m, and then dominates every sum) and the {len(other) // n} others; medians over the runs that did not "
        "diverge:",
        "",
        "| controller | ITAE p50, no yaw gust | ITSE p50, no yaw gust | IAE p50, no yaw gust |"
        " ITAE p50, yaw gust | ITSE p50, yaw gust | IAE p50, yaw gust |",
        "|---|---|---|---|---|---|---|",
    ]
    a = summarise(other, ctrls, ("itae", "itse", "iae")) if other else {}
    b = summarise(yaw, ctrls, ("itae", "itse", "iae")) if yaw else {}
    for c in ctrls:
        cells = [c]
        for part in (a, b):
            e = part.get(c, {})
            cells += [_g((e.get(m) or {}).get("p50")) for m in ("itae", "itse", "iae")]
        lines.append("| " + " | ".join(cells) + " |")
    return lines


def write_campaign_plots(result: CampaignResult) -> list[tuple[Path, str]]:
    """metrics.png, divergence_payload.png, divergence_gust.png; returns (path, caption)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = result.rows
    ctrls = list(result.spec.controllers)
    out = result.out_dir
    made = []

    groups = (("runs without a yaw gust", [r for r in rows if not _is_yaw_gust(r)]),
              ("runs with a yaw gust", [r for r in rows if _is_yaw_gust(r)]))  # fmt: skip
    fig, axs = plt.subplots(2, 3, figsize=(13, 7.2), squeeze=False)
    for row_axs, (what, part) in zip(axs, groups):
        for ax, m in zip(row_axs, ("itae", "iae", "reward")):
            data = [np.array([r[m] for r in part if r["controller"] == c and not r["diverged"]], dtype=float) for c in ctrls]
            ax.boxplot([d if d.size else np.array([np.nan]) for d in data], whis=(5, 95), showfliers=True)
            ax.set_xticks(range(1, len(ctrls) + 1), ctrls, rotation=30, fontsize=8)
            ax.set_title(f"{m.upper()}, {what} ({len(part) // max(1, len(ctrls))})", fontsize=9)
            ax.set_ylabel(METRIC_LABELS[m], fontsize=8)
            if m != "reward" and any(d.size for d in data):
                ax.set_yscale("log")
            ax.grid(True, alpha=0.3)
    fig.tight_layout()
    p = out / "metrics.png"
    try:
        save_figure(fig, p, dpi=110)
    finally:
        plt.close(fig)
    made.append((p, "metric distributions per controller (box 25-75 %, whiskers 5-95 %), runs with a yaw gust in the "
                    "lower row"))  # fmt: skip

    def save(fig, name: str, caption: str, dpi: int = 100) -> None:
        fig.tight_layout()
        path = out / name
        try:
            save_figure(fig, path, dpi=dpi)
        finally:
            plt.close(fig)
        made.append((path, caption))

    markers = ("x", "+", "^", "s", "D", "v", "P", "*")
    colours = plt.rcParams["axes.prop_cycle"].by_key()["color"]

    # payloads: the same points for every controller, so one panel; each controller's divergences marked
    fig, ax = plt.subplots(1, 1, figsize=(6.4, 4.6))
    first = [r for r in rows if r["controller"] == ctrls[0]]
    ax.scatter([r["k_m"] for r in first], [r["k_J"] for r in first], s=8, c="0.7", label=f"runs ({len(first)})")
    counts = []
    for i, c in enumerate(ctrls):
        dv = [r for r in rows if r["controller"] == c and r["diverged"]]
        counts.append(f"{c} {len(dv)}")
        if dv:
            ax.scatter([r["k_m"] for r in dv], [r["k_J"] for r in dv], s=30, marker=markers[i % len(markers)],
                       c=colours[i % len(colours)], label=f"{c} diverged ({len(dv)})")  # fmt: skip
    total = sum(r["diverged"] for r in rows)
    ax.set_title("diverged runs: " + (", ".join(counts) if total else "none, for every controller"), fontsize=9)
    ax.set_xlabel("k_m (mass scale)")
    ax.set_ylabel("k_J (inertia scale)")
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=7)
    save(fig, "divergence_payload.png", "divergence against payload (k_m, k_J): every run in grey, each controller's "
         "divergences marked")  # fmt: skip

    # ITAE against the gust: every controller on one panel (its own colour), yaw gusts hollow
    fig, ax = plt.subplots(1, 1, figsize=(7.4, 4.6))
    for i, c in enumerate(ctrls):
        mine = [r for r in rows if r["controller"] == c]
        x = np.array([abs(float(r["gust_torque_nm"] or 0.0)) for r in mine])
        y = np.array([r["itae"] for r in mine], dtype=float)
        dv = np.array([r["diverged"] for r in mine], dtype=bool)
        yw = np.array([_is_yaw_gust(r) for r in mine], dtype=bool)
        col = colours[i % len(colours)]
        ax.scatter(x[~dv & ~yw], y[~dv & ~yw], s=10, color=col, label=c)
        ax.scatter(x[~dv & yw], y[~dv & yw], s=14, facecolors="none", edgecolors=col)
        if dv.any():
            ax.scatter(x[dv], y[dv], s=30, marker="x", color=col, label=f"{c} diverged ({int(dv.sum())})")
    ax.set_xlabel("|gust| (N m); hollow: a yaw gust")
    ax.set_ylabel(METRIC_LABELS["itae"], fontsize=8)
    if any(r["itae"] > 0 for r in rows):
        ax.set_yscale("log")
    ax.set_title("ITAE (roll + pitch + yaw) against the gust", fontsize=9)
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=7)
    save(fig, "divergence_gust.png", "ITAE and divergence against the gust, every controller (hollow: yaw gusts; x: diverged)")
    return made
