"""A campaign's aggregate files: ``stats.json``, ``summary.md`` and plots.

Per controller: runs, divergence count, percentiles of each metric over the runs that did
not diverge; paired differences against the reference controller with a bootstrap
confidence interval (:mod:`.stats`). Plots: metric distributions per controller
(``metrics.png``), divergence against payload (``divergence_payload.png``) and against the
gust (``divergence_gust.png``).
"""

from __future__ import annotations

import json
import logging
import math
from pathlib import Path

import numpy as np

from sitl_bridge.evaluation.campaign import CampaignResult
from sitl_bridge.evaluation.stats import paired, summarise
from sitl_bridge.fileio import save_figure, write_text
from sitl_bridge.output import json_safe

log = logging.getLogger(__name__)

STAT_METRICS = ("itae", "itse", "iae", "reward")


def campaign_stats(result: CampaignResult) -> dict:
    """The stats.json document: ``per_controller`` and ``paired`` (see :mod:`.stats`)."""
    spec = result.spec
    return {
        "campaign": spec.name,
        "source": spec.source,
        "runs": len(result.rows) // max(1, len(spec.controllers)),
        "controllers": list(spec.controllers),
        "reference": spec.reference,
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
        "| controller | runs | diverged | ITAE p50 | ITAE p95 | ITSE p50 | IAE p50 | IAE p95 | reward p50 | reward p5 |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for c, e in st["per_controller"].items():
        m = {k: (e[k] or {}) for k in STAT_METRICS}
        lines.append(
            f"| {c} | {e['runs']} | {e['diverged']} | {_g(m['itae'].get('p50'))} | {_g(m['itae'].get('p95'))} |"
            f" {_g(m['itse'].get('p50'))} | {_g(m['iae'].get('p50'))} | {_g(m['iae'].get('p95'))} |"
            f" {_g(m['reward'].get('p50'), '{:.0f}')} | {_g(m['reward'].get('p5'), '{:.0f}')} |"
        )
    lines += [
        "",
        f"Paired differences against **{spec.reference}** (controller - reference, mean over the runs where neither "
        f"diverged, {pct} % percentile-bootstrap interval, {spec.bootstrap} resamples; `better` = share of runs where "
        "the controller was better; a few runs with large errors weigh on the mean, the median does not):",
        "",
        "| controller | pairs | only it diverged | only ref diverged | ITAE diff [CI] | better | IAE diff [CI] | better |"
        " reward diff [CI] |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for c, e in st["paired"].items():
        cells = [c, str(e["pairs"]), str(e["only_this_diverged"]), str(e["only_reference_diverged"])]
        for m in ("itae", "iae", "reward"):
            d = e[m]
            if d is None:
                cells += ["-"] + (["-"] if m != "reward" else [])
                continue
            cells.append(f"{_g(d['mean_diff'])} [{_g(d['ci_low'])}, {_g(d['ci_high'])}], median {_g(d['median_diff'])}")
            if m != "reward":
                cells.append(f"{100 * d['better_fraction']:.0f} %")
        lines.append("| " + " | ".join(cells) + " |")
    lines.append("")
    if plots:
        for p, cap in write_campaign_plots(result):
            lines.append(f"- [{p.name}]({p.name}): {cap}")
        lines.append("")
    write_text(out / "summary.md", "\n".join(lines))
    return st


def write_campaign_plots(result: CampaignResult) -> list[tuple[Path, str]]:
    """metrics.png, divergence_payload.png, divergence_gust.png; returns (path, caption)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = result.rows
    ctrls = list(result.spec.controllers)
    out = result.out_dir
    made = []

    fig, axs = plt.subplots(1, 3, figsize=(13, 3.8))
    for ax, m in zip(axs, ("itae", "iae", "reward")):
        data = [np.array([r[m] for r in rows if r["controller"] == c and not r["diverged"]], dtype=float) for c in ctrls]
        ax.boxplot([d if d.size else np.array([np.nan]) for d in data], whis=(5, 95), showfliers=True)
        ax.set_xticks(range(1, len(ctrls) + 1), ctrls, rotation=30, fontsize=8)
        ax.set_title(f"{m.upper()} (runs that did not diverge)")
        if m != "reward":
            ax.set_yscale("log")
        ax.grid(True, alpha=0.3)
    fig.tight_layout()
    p = out / "metrics.png"
    try:
        save_figure(fig, p, dpi=110)
    finally:
        plt.close(fig)
    made.append((p, "metric distributions per controller (box 25-75 %, whiskers 5-95 %)"))

    def scatter(fname: str, xkey: str, ykey: str, xlabel: str, ylabel: str, caption: str, absx: bool = False) -> None:
        n = len(ctrls)
        fig, axs = plt.subplots(1, n, figsize=(3.2 * n, 3.2), squeeze=False)
        for ax, c in zip(axs[0], ctrls):
            mine = [r for r in rows if r["controller"] == c]
            x = np.array([abs(r[xkey]) if absx else r[xkey] for r in mine], dtype=float)
            y = np.array([r[ykey] if ykey in ("k_J",) else r[ykey] for r in mine], dtype=float)
            dv = np.array([r["diverged"] for r in mine], dtype=bool)
            ax.scatter(x[~dv], y[~dv], s=8, c="tab:blue", label="ok")
            ax.scatter(x[dv], y[dv], s=18, c="tab:red", marker="x", label="diverged")
            ax.set_title(f"{c}: {int(dv.sum())} diverged", fontsize=9)
            ax.set_xlabel(xlabel)
            ax.set_ylabel(ylabel)
            if ykey == "itae":
                ax.set_yscale("log")
            ax.grid(True, alpha=0.3)
        axs[0][0].legend(fontsize=7)
        fig.tight_layout()
        p = out / fname
        try:
            save_figure(fig, p, dpi=100)
        finally:
            plt.close(fig)
        made.append((p, caption))

    scatter("divergence_payload.png", "k_m", "k_J", "k_m", "k_J", "divergence against payload (k_m, k_J)")
    scatter("divergence_gust.png", "gust_torque_nm", "itae", "|gust| (N m)", "ITAE", "ITAE and divergence against the gust", True)
    return made
