"""The paper suite's report: ``report.md`` (Tables 2-4 with the paper's numbers beside ours,
SI tables, the paper's claims checked) and PNG figures like the paper's Figs. 6-12.

The paper's numbers are :data:`sitl_bridge.evaluation.paper.PAPER_TABLES`. Degrees appear
only in the figures.
"""

from __future__ import annotations

import logging
import math
from pathlib import Path

import numpy as np

from sitl_bridge.evaluation.controllers import BEST_KEY, RBEST_KEY, is_fixed_adrc
from sitl_bridge.evaluation.paper import PAPER_NOTES, PAPER_TABLES, TABLE_OF
from sitl_bridge.evaluation.suite import REALISTIC_CAMPAIGN, SuiteResult
from sitl_bridge.fileio import save_figure, write_text

log = logging.getLogger(__name__)


ROWS = (("itae", "ITAE", "{:.4g}"), ("itse", "ITSE", "{:.4g}"), ("iae", "IAE", "{:.4g}"), ("reward", "Reward", "{:.0f}"))


def _fmt(v, f: str) -> str:
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return "-"
    return f.format(v)


def _diff(ours: float, paper: float) -> str:
    """(ours - paper) / |paper| in percent; none across a change of sign (a reward of +8477 against -19203)."""
    if paper == 0 or not math.isfinite(ours):
        return "-"
    if ours * paper < 0:
        return "sign differs"
    return f"{100.0 * (ours - paper) / abs(paper):+.0f} %"


def _label(key: str, result: SuiteResult) -> str:
    if key == BEST_KEY:
        return f"adrc-best (b={result.best['b']:g}, w_c={result.best['wc_rad_s']:g})"
    return key


def _paper_numbers(result: SuiteResult, s: str) -> dict:
    """The paper's column for scenario ``s`` (none when the suite changed the durations)."""
    return {} if result.spec.duration_s is not None else PAPER_TABLES.get(s, {})


def _paper_table(result: SuiteResult, s: str) -> list[str]:
    paper = _paper_numbers(result, s)
    head = (
        "| controller | "
        + " | ".join(f"{lab} ours | {lab} paper | diff" if paper else f"{lab}" for _, lab, _ in ROWS)
        + " | diverged | sustained oscillation | RMS du/dt (N/s) |"
    )
    ncol = 3 * len(ROWS) + 4 if paper else len(ROWS) + 4
    lines = [head, "|" + "---|" * ncol]
    for k in result.controllers:
        out = result.outcomes[s][k]
        o = out.figures()
        cells = [_label(k, result)]
        for m, _lab, f in ROWS:
            cells.append(_fmt(o[m], f))
            if paper:
                p = paper.get(k, {}).get(m)
                cells.append(_fmt(p, f) if p is not None else "")
                cells.append(_diff(o[m], p) if p is not None else "")
        cells.append("yes" if o["diverged"] else "no")
        osc = out.oscillation
        cells.append(f"{osc['amplitude_deg']:.2g} deg at {osc['frequency_hz']:.3g} Hz" if osc.get("detected") else "no")
        rate = out.effort.get("du_dt_rms")
        cells.append("" if rate is None else f"{rate:.0f}" if rate >= 100.0 else f"{rate:.3g}")
        lines.append("| " + " | ".join(cells) + " |")
    return lines


def _si_table(result: SuiteResult, s: str) -> list[str]:
    lines = ["| controller | ITAE (rad s^2) | ITSE (rad^2 s^2) | IAE (rad s) | diverged |", "|---|---|---|---|---|"]
    for k in result.controllers:
        o = result.outcomes[s][k]
        lines.append(
            f"| {_label(k, result)} | {o.si['itae']:.5g} | {o.si['itse']:.5g} | {o.si['iae']:.5g} |"
            f" {'yes' if o.diverged else 'no'} |"
        )
    return lines


def _best_of(result: SuiteResult, s: str, keys, metric: str) -> str:
    vals = {k: result.outcomes[s][k].figures()[metric] for k in keys if k in result.outcomes[s]}
    vals = {k: v for k, v in vals.items() if not result.outcomes[s][k].diverged}
    if not vals:
        return "-"
    return (max if metric == "reward" else min)(vals, key=lambda k: vals[k])


def _observations(result: SuiteResult) -> list[str]:
    """The paper's claims, checked on our numbers, and the differences from its tables."""
    out: list[str] = []
    keys = result.controllers
    mpcs = [k for k in keys if k.startswith("mpc-")]
    fixed = [k for k in keys if is_fixed_adrc(k)]
    for s in result.scenarios:
        oc = result.outcomes[s]
        paper = _paper_numbers(result, s)
        for m in ("itae", "itse", "iae", "reward"):
            ours = _best_of(result, s, keys, m)
            line = f"- {s}, {m.upper()}: best here **{ours}**"
            if paper:
                pb = (max if m == "reward" else min)(paper, key=lambda k: paper[k][m])
                ours_p = _best_of(result, s, [k for k in keys if k in paper], m)
                agree = "agrees" if pb == ours_p else "differs"
                line += f"; among the paper's columns best here **{ours_p}**, in the paper **{pb}**: {agree}."
            out.append(line)
        if "ddpg-adrc" in oc and fixed:
            beats = [m for m in ("itae", "itse", "iae") if all(oc["ddpg-adrc"].paper[m] < oc[k].paper[m] for k in fixed)]
            out.append(
                f"- {s}: DDPG-ADRC beats every fixed ADRC (w_c 22.2) on {', '.join(beats) or 'no metric'}"
                + (" (the paper: on all)." if paper else ".")
            )
        for key, what in ((BEST_KEY, "the best constant ADRC"), (RBEST_KEY, "the realistic best constant (adrc-rbest)")):
            if "ddpg-adrc" not in oc or key not in oc:
                continue
            d, b = oc["ddpg-adrc"].paper, oc[key].paper
            rel = ", ".join(f"{m.upper()} {100 * (d[m] - b[m]) / b[m]:+.1f} %" for m in ("itae", "itse", "iae"))
            effort = ""
            if key == RBEST_KEY:  # in the realistic world the effort says whether the policy chatters
                rate_d, rate_b = oc["ddpg-adrc"].effort.get("du_dt_rms"), oc[key].effort.get("du_dt_rms")
                effort = f"; its RMS du/dt {rate_d / rate_b:.3g} x the constant's" if rate_d is not None and rate_b else ""
            out.append(f"- {s}: DDPG-ADRC against {what}: {rel} (negative = the policy is better){effort}.")
        osc = [k for k in keys if oc[k].oscillation.get("detected")]
        if osc:
            out.append(f"- {s}: a sustained oscillation in {', '.join(osc)} ({len(osc)} of {len(keys)}).")
        if mpcs:
            line = _b_sensitivity(oc, paper, mpcs, fixed, s)
            if line:
                out.append(line)
            div = [k for k in mpcs if oc[k].diverged]
            if s == "paper-gust":
                out.append(
                    f"- paper-gust: MPC runs that diverged: {', '.join(div) or 'none'} (the paper: MPC diverges in *large* "
                    "gusts; the robustness campaign flies gusts up to three times this one)."
                )
        if s in PAPER_NOTES:
            out.append(f"- {PAPER_NOTES[s]}")
    if "paper-step" in result.outcomes and mpcs:
        oc = result.outcomes["paper-step"]
        best_mpc = min(oc[k].paper["itae"] for k in mpcs)
        best_other = min(oc[k].paper["itae"] for k in keys if k not in mpcs)
        out.append(
            f"- Nominal tracking (paper-step): best MPC ITAE {best_mpc:.3g} against {best_other:.3g} for the best other "
            f"controller (paper's claim, MPC best nominally: {'holds' if best_mpc < best_other else 'does not hold'})."
        )
    return out


def _trend(values: list[float]) -> str:
    """How a sequence over increasing b goes: falls steadily, rises steadily or non-monotonic."""
    d = np.diff(values)
    if (d < 0).all():
        return "falls steadily"
    if (d > 0).all():
        return "rises steadily"
    return "non-monotonic"


def _b_sensitivity(oc: dict, paper: dict, mpcs: list[str], fixed: list[str], s: str) -> str:
    """The paper's claim "MPC is more sensitive to b than ADRC", said with the direction, not only the spread."""
    v = [oc[k].paper["itae"] for k in mpcs if not oc[k].diverged]
    f = [oc[k].paper["itae"] for k in fixed if not oc[k].diverged]
    if len(v) < 2 or not f:
        return ""
    sm = (max(v) - min(v)) / min(v)
    sa = (max(f) - min(f)) / min(f)
    seq = ", ".join(f"{x:.3g}" for x in v)
    line = (f"- {s}: MPC ITAE over b = {', '.join(k.removeprefix('mpc-b') for k in mpcs)}: {seq} here "
            f"({_trend(v)}, spread {100 * sm:.0f} %; fixed ADRC spread {100 * sa:.1f} %)")  # fmt: skip
    pv = [paper[k]["itae"] for k in mpcs if k in paper]
    if len(pv) == len(v):
        pseq = ", ".join(f"{x:.4g}" for x in pv)
        line += f"; in the paper {pseq} ({_trend(pv)}, spread {100 * (max(pv) - min(pv)) / min(pv):.0f} %)"
        if _trend(v) != _trend(pv):
            worse = pv[-1] > pv[0]
            line += (". The paper's MPC gets " + ("worse" if worse else "better") + " away from b = 12, "
                     f"{_trend(pv)}; ours {_trend(v)} (the true b is l/Jyy = 13.92), so the paper's claim that MPC is "
                     "more sensitive to b holds here only as the size of the spread, not in the paper's direction")
        else:
            line += ": the same direction as the paper's"
    return line + "."


def _td_alone(trace: dict) -> dict:
    """Paper-convention figures of the tracking differentiator's output against the raw command, no vehicle.

    What an ADRC scores if the vehicle followed the TD's output (w_n 20 rad/s, xi 1) exactly:
    the share of the figures that is the reference filter's lag, which no loop gain removes.
    """
    from sitl_bridge.core.adrc import TrackingDifferentiator
    from sitl_bridge.core.metrics import paper_metrics

    t, r = trace["t_s"], trace["pitch_cmd_rad"]
    td = TrackingDifferentiator(20.0, 1.0, float(t[1] - t[0]) if len(t) > 1 else 1e-3)
    td.reset(0.0)
    z = np.array([td.update(float(v))[0] for v in r])
    m = paper_metrics(t, r - z, float(t[1] - t[0]) if len(t) > 1 else 1e-3)
    return {"itae": m.itae, "itse": m.itse, "iae": m.iae}


def _gaps(result: SuiteResult) -> list[str]:
    """Why our numbers differ from the paper's where they differ most (computed from this run)."""
    out: list[str] = []
    oc = result.outcomes
    fixed = [k for k in result.controllers if is_fixed_adrc(k)]
    adrcs = [*fixed, "ddpg-adrc"]
    itse, itae = [], []
    for s in ("paper-step", "paper-gust"):
        paper = _paper_numbers(result, s)
        for k in adrcs:
            if s in oc and k in oc[s] and k in paper:
                itse.append(100 * (oc[s][k].paper["itse"] - paper[k]["itse"]) / paper[k]["itse"])
                itae.append(100 * (oc[s][k].paper["itae"] - paper[k]["itae"]) / paper[k]["itae"])
    step = oc.get("paper-step", {})
    ref = fixed[0] if fixed else None
    if itse and ref in step and step[ref].trace is not None:
        td = _td_alone(step[ref].trace)
        o = step[ref].paper
        out.append(
            f"- **ITSE {min(itse):+.0f} to {max(itse):+.0f} %** for the ADRCs and DDPG-ADRC on paper-step and paper-gust, "
            f"while ITAE differs by {min(itae):+.0f} to {max(itae):+.0f} %. Most of every step figure is the tracking "
            f"differentiator's lag: the TD alone (its output against the raw command, as if the vehicle followed it "
            f"exactly) scores ITAE {td['itae']:.3g} / ITSE {td['itse']:.3g} / IAE {td['iae']:.3g} on paper-step, "
            f"{100 * td['itae'] / o['itae']:.0f} / {100 * td['itse'] / o['itse']:.0f} / {100 * td['iae'] / o['iae']:.0f} % "
            f"of {ref}'s {o['itae']:.3g} / {o['itse']:.3g} / {o['iae']:.3g}. The paper's ITSE and IAE for its fixed "
            f"ADRC ({PAPER_TABLES['paper-step']['adrc-b12']['itse']:.3g}, {PAPER_TABLES['paper-step']['adrc-b12']['iae']:.3g}) "
            "are below that of its own TD (w_n = 20 rad/s, xi = 1) against the raw command, so its errors are not taken "
            "the way we take ours: its TD is faster than it says, its error is against another reference, or its "
            "convention is not the one inferred here (the paper does not state it). A textbook double-integrator model "
            "of the paper's ADRC (b_true 13.92, b 12, w_c 22.2, this TD) gives 9.0 / 0.29 / 22.2, our figures."
        )
    gust = oc.get("paper-gust", {})
    if ref in step and ref in gust and _paper_numbers(result, "paper-gust") and ref in PAPER_TABLES["paper-gust"]:
        rise = gust[ref].paper["itae"] - step[ref].paper["itae"]
        prise = PAPER_TABLES["paper-gust"][ref]["itae"] - PAPER_TABLES["paper-step"][ref]["itae"]
        out.append(
            f"- **The gust is sized by construction.** The paper does not give its gust's size; `paper-gust.toml`'s "
            f"torque was chosen so that {ref}'s ITAE rise from paper-step to paper-gust matches Table 3's "
            f"({rise:+.2f} here, {prise:+.2f} in the paper). The agreement of the fixed ADRC's gust figures with Table 3 "
            "is therefore partly by construction; the other controllers' gust figures, and the rankings, are not."
        )
    sweep = oc.get("paper-sweep", {})
    mpcs = [k for k in result.controllers if k.startswith("mpc-") and k in sweep]
    if ref in sweep and mpcs and sweep[ref].trace is not None:
        best_mpc = min(sweep[k].paper["itae"] for k in mpcs)
        td = _td_alone(sweep[ref].trace)
        out.append(
            f"- **The sweep ranking is inverted.** Here MPC tracks the sweep best (ITAE {best_mpc:.3g} against "
            f"{sweep[ref].paper['itae']:.3g} for {ref}); the paper ranks MPC last. Our MPC follows the raw command "
            "(no reference filter), while every ADRC follows its TD's output, which lags the chirp by about "
            f"2/w_n = 0.1 s: the TD alone scores ITAE {td['itae']:.3g} on our sweep, "
            f"{100 * td['itae'] / sweep[ref].paper['itae']:.0f} % of {ref}'s. The paper's sweep parameters are not given, "
            "so a slower sweep (where the lag costs less) may be why its ADRCs do better there."
        )
    return out


def _airframe_lines(result: SuiteResult) -> list[str]:
    """Which airframe flew: one line when every scenario flew the same, else one per scenario."""
    frames = result.airframe or {}
    if not frames:
        return []
    if len(set(frames.values())) == 1:
        return [f"- Airframe: {next(iter(frames.values()))}."]
    return [f"- Airframe of {s}: {t}." for s, t in frames.items()]


def write_report(result: SuiteResult, out_dir: Path, figures: bool = True) -> Path:
    """Write ``report.md`` (and the figures) into ``out_dir``; returns the report's path."""
    out_dir.mkdir(parents=True, exist_ok=True)
    figs = write_figures(result, out_dir) if figures else []
    b = result.best
    title = f"{'Paper evaluation' if result.spec.name in ('paper', 'quick') else 'Evaluation'} ({result.spec.name} suite)"
    rbest = result.spec.rbest
    rbest_lines = []
    if rbest is not None:
        rbest_lines.append(
            f"- adrc-rbest: the realistic best constant, b = {rbest[0]:g} (rad/s^2)/N, w_c = {rbest[1]:g} rad/s "
            f"(`[adrc_rbest]` of scenarios/{REALISTIC_CAMPAIGN}: tuned on the realistic validation campaign, "
            "never on these scenarios)."
        )
    lines = [
        f"# {title}",
        "",
        "Regenerated by `sitl-bridge evaluate`. Figures in the paper's convention: sums over 1 kHz samples of the "
        "pitch error in rad against the raw command, without dt (the paper does not state its convention; this one "
        "is inferred from the size of its numbers: a double-integrator model of its fixed ADRC gives 9.0 / 0.29 / 22.2 "
        "in it against its 9.45 / 0.194 / 18.9); reward eqs. 9-11 (-1000 on divergence). SI integrals follow each "
        "table. `diff` is (ours - paper) / |paper|, left out (\"sign differs\") where the two have opposite signs.",
        "",
        *_airframe_lines(result),
        f"- Policy: `{result.policy}`.",
        f"- MPC: horizon {result.mpc.get('horizon')} moves, q_angle {result.mpc.get('q_angle')}, "
        f"q_rate {result.mpc.get('q_rate')}, r {result.mpc.get('r')} (see `core/mpc.py`).",
        f"- adrc-best: b = {b['b']:g} (rad/s^2)/N, w_c = {b['wc_rad_s']:g} rad/s, {b['method']} over the policy's action "
        f"bounds b in {b['grid']['b_bounds']}, w_c in {b['grid']['wc_bounds_rad_s']} rad/s ({b['grid']['points']} points), "
        f"tuned on {', '.join(b['tuned_on'])} (in-sample: the best a constant tuning does on these very scenarios); "
        f"objective: {b['objective']}; geometric-mean ratio to {b['reference']}: "
        f"{_fmt(b['ratio_to_reference'], '{:.3f}')}.",
        *rbest_lines,
        "- Sustained oscillation: `core/metrics.py`'s verdict on every commanded axis after settling (the largest "
        "amplitude and its frequency); RMS du/dt: of the roll and pitch controls, N/s.",
        "",
    ]
    if result.spec.duration_s is not None:
        note = f"Durations overridden to {result.spec.duration_s:g} s: the paper's numbers do not compare and are left out."
        lines += [note, ""]
    for s in result.scenarios:
        tab, what = TABLE_OF.get(s, ("Scenario", s))
        lines += [f"## {tab}: {s} ({what})", "", *_paper_table(result, s), "", "SI:", "", *_si_table(result, s), ""]
    gaps = _gaps(result) if result.spec.duration_s is None else []
    if gaps:
        lines += ["## Why our numbers differ from the paper's", "", *gaps, ""]
    lines += ["## The paper's claims and the differences", "", *_observations(result), ""]
    if figs:
        lines += ["## Figures", ""]
        lines += [f"- [{p.name}]({p.name}): {cap}" for p, cap in figs]
        lines.append("")
    p = out_dir / "report.md"
    text = "\n".join(lines)
    write_text(p, text)
    from sitl_bridge.report_html import write_html_report

    write_html_report(out_dir / "report.html", title, text)
    return p


def write_figures(result: SuiteResult, out_dir: Path) -> list[tuple[Path, str]]:
    """PNG figures like the paper's Figs. 6-12 (pitch channel, degrees); returns (path, caption)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    made: list[tuple[Path, str]] = []
    oc = result.outcomes
    fixed = [k for k in result.controllers if is_fixed_adrc(k)]
    mpcs = [k for k in result.controllers if k.startswith("mpc-")]

    def tr(s: str, k: str) -> dict | None:
        o = oc.get(s, {}).get(k)
        return o.trace if o is not None else None

    def dress(ax, ylabel: str, title: str) -> None:
        """The labels every time panel has: t (s), the quantity with its unit, title, grid, legend."""
        ax.set_xlabel("t (s)")
        ax.set_ylabel(ylabel)
        ax.set_title(title)
        ax.grid(True, alpha=0.3)
        ax.legend(fontsize=7)

    def response(ax, s: str, keys, title: str) -> None:
        drawn_cmd = False
        for k in keys:
            t = tr(s, k)
            if t is None:
                continue
            if not drawn_cmd:
                ax.plot(t["t_s"], np.degrees(t["pitch_cmd_rad"]), "k--", lw=1, label="command")
                drawn_cmd = True
            ax.plot(t["t_s"], np.degrees(t["pitch_rad"]), lw=1.2, label=k + (" (diverged)" if oc[s][k].diverged else ""))
        dress(ax, "pitch (deg)", title)

    def gains(ax, s: str) -> None:
        t = tr(s, "ddpg-adrc")
        if t is None:
            return
        ax.plot(t["t_s"], t["b_pitch"], label="b ((rad/s^2)/N)")
        ax.plot(t["t_s"], t["wc_pitch"], label="w_c (rad/s)")
        dress(ax, "b ((rad/s^2)/N), w_c (rad/s)", "DDPG-ADRC online gains")

    def compensation(ax, s: str, keys, skip_s: float = 0.0) -> None:
        """z3/b per controller; with ``skip_s`` the y range fits what follows the first ``skip_s``."""
        lo, hi, peak = math.inf, -math.inf, 0.0
        for k in keys:
            t = tr(s, k)
            if t is not None:
                c = t["z3_pitch"] / t["b_pitch"]
                ax.plot(t["t_s"], c, lw=1.2, label=k)
                late = c[t["t_s"] >= skip_s]
                if late.size and np.isfinite(late).any():
                    lo, hi = min(lo, float(np.nanmin(late))), max(hi, float(np.nanmax(late)))
                peak = max(peak, float(np.nanmax(np.abs(c))) if np.isfinite(c).any() else 0.0)
        if skip_s > 0 and math.isfinite(lo) and hi > lo and peak > max(abs(lo), abs(hi)):
            pad = 0.1 * (hi - lo)
            ax.set_ylim(lo - pad, hi + pad)
            ax.text(0.99, 0.02, f"first {skip_s:g} s clipped (peak |z3/b| {peak:.3g} N)", transform=ax.transAxes,
                    ha="right", va="bottom", fontsize=7)  # fmt: skip
        dress(ax, "z3 / b (N)", "compensation z3/b")

    def difference(ax, s: str, keys, ref_key: str | None, title: str) -> None:
        """Each curve minus the reference's (deg): where curves lie on top of each other above."""
        base = tr(s, ref_key) if ref_key else None
        if base is None:
            ax.set_visible(False)
            return
        for k in keys:
            t = tr(s, k)
            if t is None or k == ref_key or len(t["t_s"]) != len(base["t_s"]):
                continue
            ax.plot(t["t_s"], np.degrees(t["pitch_rad"] - base["pitch_rad"]), lw=1.2, label=f"{k} - {ref_key}")
        ax.axhline(0.0, color="k", lw=0.6)
        dress(ax, "pitch difference (deg)", title)

    def shade_gusts(axs, s: str) -> None:
        """Shade the scenario's torque windows (the gust) on every panel."""
        from sitl_bridge.config import ScenarioError, load_scenario

        try:
            windows = [(d.start_s, d.end_s) for d in load_scenario(s).disturbances]
        except ScenarioError:
            return
        for ax in np.atleast_1d(axs).ravel():
            for i, (a, b) in enumerate(windows):
                ax.axvspan(a, b, color="tab:orange", alpha=0.15, lw=0, label="gust" if i == 0 else None)
            if windows:
                ax.legend(fontsize=7)

    def save(fig, name: str, caption: str) -> None:
        p = out_dir / name
        fig.tight_layout()
        try:
            save_figure(fig, p, dpi=110)
        finally:
            plt.close(fig)
        made.append((p, caption))

    step, gust, sweep = "paper-step", "paper-gust", "paper-sweep"
    ref = fixed[0] if fixed else None
    if step in oc and "ddpg-adrc" in oc[step]:
        fig, axs = plt.subplots(1, 2, figsize=(10, 3.6))
        response(axs[0], step, ["ddpg-adrc"], "(a) DDPG-ADRC, step")
        gains(axs[1], step)
        save(fig, "fig06_ddpg_step.png", "Fig. 6: DDPG-ADRC step response and online b, w_c")
        if ref:
            fig, axs = plt.subplots(1, 2, figsize=(10, 3.6))
            response(axs[0], step, [ref], f"(a) fixed ADRC {ref}, step")
            compensation(axs[1], step, [ref, "ddpg-adrc"], skip_s=0.3)
            save(fig, "fig07_fixed_adrc_step.png", "Fig. 7: fixed ADRC step response; z3/b of fixed ADRC and DDPG-ADRC "
                 "(y range fitted after the first 0.3 s, whose spike is clipped)")  # fmt: skip
    mpc_ref = mpcs[0] if mpcs else None

    def sensitivity(s: str, left, right, titles, name: str, caption: str, gusty: bool = False) -> None:
        fig, axs = plt.subplots(2, 2, figsize=(10, 6.4), sharex=True, gridspec_kw={"height_ratios": [3, 2]})
        response(axs[0, 0], s, left, titles[0])
        response(axs[0, 1], s, right, titles[1])
        difference(axs[1, 0], s, left, left[0] if left else None, f"(c) difference to {left[0] if left else '-'}")
        difference(axs[1, 1], s, right, mpc_ref, f"(d) difference to {mpc_ref}")
        if gusty:
            shade_gusts(axs, s)
        save(fig, name, caption)

    if step in oc:
        sensitivity(step, fixed, mpcs, ("(a) ADRC with different b", "(b) MPC with different b"),
                    "fig08_b_sensitivity_step.png", "Fig. 8: ADRC and MPC with b = 12..15, step; below, each b's "
                    "pitch minus b = 12's (the curves above lie on top of each other)")  # fmt: skip
    if gust in oc and "ddpg-adrc" in oc[gust]:
        fig, axs = plt.subplots(1, 2, figsize=(10, 3.6))
        response(axs[0], gust, ["ddpg-adrc"], "(a) DDPG-ADRC, gust 1..1.5 s")
        gains(axs[1], gust)
        shade_gusts(axs, gust)
        save(fig, "fig09_ddpg_gust.png", "Fig. 9: DDPG-ADRC under the gust (shaded) and its online gains")
        if ref:
            fig, ax = plt.subplots(1, 1, figsize=(6, 3.6))
            compensation(ax, gust, [ref, "ddpg-adrc"], skip_s=0.3)
            shade_gusts(ax, gust)
            save(fig, "fig10_compensation_gust.png", "Fig. 10: compensation z3/b under the gust (shaded), fixed ADRC and "
                 "DDPG-ADRC (y range fitted after the first 0.3 s)")  # fmt: skip
    if gust in oc:
        sensitivity(gust, fixed, mpcs, ("(a) ADRC with different b, gust", "(b) MPC with different b, gust"),
                    "fig11_b_sensitivity_gust.png", "Fig. 11: ADRC and MPC with b = 12..15 under the gust (shaded); "
                    "below, each b's pitch minus b = 12's", gusty=True)  # fmt: skip
    if sweep in oc:
        sensitivity(sweep, [k for k in (ref, "ddpg-adrc") if k], mpcs,
                    ("(a) ADRC and DDPG-ADRC, sweep", "(b) MPC with different b, sweep"), "fig12_sweep.png",
                    "Fig. 12: sine sweep, ADRC and DDPG-ADRC; MPC with b = 12..15; below, the differences to "
                    f"{ref} and to {mpc_ref}")  # fmt: skip
    # every other scenario (the realistic suite's): the main controllers' responses and the policy's gains
    picks = [k for k in (ref, RBEST_KEY, "pid", mpc_ref, "ddpg-adrc") if k and k in result.controllers]
    for s in result.scenarios:
        if s in (step, gust, sweep) or not picks:
            continue
        fig, axs = plt.subplots(1, 2, figsize=(10, 3.6))
        response(axs[0], s, picks, f"(a) {s}: pitch")
        gains(axs[1], s)
        shade_gusts(axs, s)
        name = "".join(c if c.isalnum() or c in "-_" else "_" for c in s)
        save(fig, f"response_{name}.png", f"{s}: pitch of {', '.join(picks)}; the policy's online b, w_c")
    return made
