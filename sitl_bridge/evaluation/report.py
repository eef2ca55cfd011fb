"""The paper suite's report: ``report.md`` (Tables 2-4 with the paper's numbers beside ours,
SI tables, the paper's claims checked) and PNG figures like the paper's Figs. 6-12.

The paper's numbers (:data:`PAPER_TABLES`) are transcribed from Tables 2, 3 and 4 of the
paper, in its convention (sums over 1 kHz samples of the pitch error in rad, no dt; reward
eqs. 9-11). Table 3 gives only the traditional ADRC (taken as b = 12, the paper's fixed
gains) and DDPG-ADRC. Degrees appear only in the figures.
"""

from __future__ import annotations

import logging
import math
from pathlib import Path

import numpy as np

from sitl_bridge.evaluation.controllers import BEST_KEY, is_fixed_adrc
from sitl_bridge.evaluation.suite import SuiteResult
from sitl_bridge.fileio import save_figure, write_text

log = logging.getLogger(__name__)


def _col(itae: float, itse: float, iae: float, reward: float) -> dict:
    return {"itae": itae, "itse": itse, "iae": iae, "reward": reward}


#: The paper's Tables 2-4, paper convention.
PAPER_TABLES: dict[str, dict[str, dict]] = {
    "paper-step": {
        "mpc-b12": _col(9.5016, 0.0664, 13.895, 24470),
        "mpc-b13": _col(13.047, 0.2393, 22.555, 22230),
        "mpc-b14": _col(10.629, 0.2504, 20.976, 22010),
        "mpc-b15": _col(14.049, 0.2781, 24.614, 21459),
        "adrc-b12": _col(9.4512, 0.19384, 18.868, 21943),
        "adrc-b13": _col(9.4512, 0.19337, 18.868, 21949),
        "adrc-b14": _col(9.4512, 0.19293, 18.868, 21956),
        "adrc-b15": _col(9.4512, 0.19252, 18.868, 21966),
        "ddpg-adrc": _col(9.357, 0.1848, 18.273, 22010),
    },
    "paper-gust": {
        "adrc-b12": _col(11.971, 0.2064, 20.73, 21829),
        "ddpg-adrc": _col(11.87, 0.1848, 20.131, 21904),
    },
    "paper-sweep": {
        "mpc-b12": _col(375.85, 41.985, 192.85, -19203),
        "mpc-b13": _col(361.27, 38.145, 188.61, -18821),
        "mpc-b14": _col(351.32, 35.623, 186.37, -18513),
        "mpc-b15": _col(344.28, 33.911, 185.33, -18267),
        "adrc-b12": _col(288.38, 23.772, 155.2, -16996),
        "adrc-b13": _col(288.62, 23.811, 155.25, -17027),
        "adrc-b14": _col(288.89, 23.856, 155.31, -17071),
        "adrc-b15": _col(289.18, 23.905, 155.38, -17104),
        "ddpg-adrc": _col(286.3, 23.456, 154.25, -16946),
    },
}
TABLE_OF = {"paper-step": ("Table 2", "4.1, step with internal disturbance"),
            "paper-gust": ("Table 3", "4.2, external disturbance (gust)"),
            "paper-sweep": ("Table 4", "4.3, sine sweep")}  # fmt: skip
PAPER_NOTES = {
    "paper-gust": "The paper's Table 3 repeats Table 2's DDPG-ADRC ITSE (0.1848) exactly, probably a copy slip; "
    "its text gives the ITSE gain as 10.4 %, which 0.2064 -> 0.1848 matches.",
    "paper-sweep": "The paper gives no sweep parameters (ours: 10 deg, 0.1 to 1 Hz over 5 s, see the scenario); "
    "its rewards are negative, so its sweep is harder than ours and only the ranking compares.",
}
ROWS = (("itae", "ITAE", "{:.4g}"), ("itse", "ITSE", "{:.4g}"), ("iae", "IAE", "{:.4g}"), ("reward", "Reward", "{:.0f}"))


def _fmt(v, f: str) -> str:
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return "-"
    return f.format(v)


def _diff(ours: float, paper: float) -> str:
    if paper == 0 or not math.isfinite(ours):
        return "-"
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
        + " | diverged |"
    )
    ncol = 3 * len(ROWS) + 2 if paper else len(ROWS) + 2
    lines = [head, "|" + "---|" * ncol]
    for k in result.controllers:
        o = result.outcomes[s][k].figures()
        cells = [_label(k, result)]
        for m, _lab, f in ROWS:
            cells.append(_fmt(o[m], f))
            if paper:
                p = paper.get(k, {}).get(m)
                cells.append(_fmt(p, f) if p is not None else "")
                cells.append(_diff(o[m], p) if p is not None else "")
        cells.append("yes" if o["diverged"] else "no")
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
        if "ddpg-adrc" in oc and BEST_KEY in oc:
            d = oc["ddpg-adrc"].paper
            b = oc[BEST_KEY].paper
            rel = ", ".join(f"{m.upper()} {100 * (d[m] - b[m]) / b[m]:+.1f} %" for m in ("itae", "itse", "iae"))
            out.append(f"- {s}: DDPG-ADRC against the best constant ADRC: {rel} (negative = the policy is better).")
        if mpcs:
            v = [oc[k].paper["itae"] for k in mpcs if not oc[k].diverged]
            f = [oc[k].paper["itae"] for k in fixed if not oc[k].diverged]
            if v and f:
                sm = (max(v) - min(v)) / min(v)
                sa = (max(f) - min(f)) / min(f)
                out.append(
                    f"- {s}: ITAE spread over b = 12..15: MPC {100 * sm:.0f} %, fixed ADRC {100 * sa:.1f} % "
                    f"(paper's claim, MPC more sensitive to b: {'holds' if sm > sa else 'does not hold'} here)."
                )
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


def write_report(result: SuiteResult, out_dir: Path, figures: bool = True) -> Path:
    """Write ``report.md`` (and the figures) into ``out_dir``; returns the report's path."""
    out_dir.mkdir(parents=True, exist_ok=True)
    figs = write_figures(result, out_dir) if figures else []
    b = result.best
    lines = [
        f"# Paper evaluation ({result.spec.name} suite)",
        "",
        "Regenerated by `sitl-bridge evaluate`. Figures in the paper's convention: sums over 1 kHz samples of the "
        "pitch error in rad against the raw command, without dt (inferred from the size of the paper's numbers, "
        "see NOTES); reward eqs. 9-11 (-1000 on divergence). SI integrals follow each table. `diff` is "
        "(ours - paper) / paper.",
        "",
        f"- Policy: `{result.policy}`.",
        f"- MPC: horizon {result.mpc.get('horizon')} moves, q_angle {result.mpc.get('q_angle')}, "
        f"q_rate {result.mpc.get('q_rate')}, r {result.mpc.get('r')} (see `core/mpc.py`).",
        f"- adrc-best: b = {b['b']:g} (rad/s^2)/N, w_c = {b['wc_rad_s']:g} rad/s, {b['method']} over the policy's action "
        f"bounds b in {b['grid']['b_bounds']}, w_c in {b['grid']['wc_bounds_rad_s']} rad/s ({b['grid']['points']} points), "
        f"tuned on {', '.join(b['tuned_on'])} (in-sample: the best a constant tuning does on these very scenarios); "
        f"objective: {b['objective']}; geometric-mean ratio to {b['reference']}: "
        f"{_fmt(b['ratio_to_reference'], '{:.3f}')}.",
        "",
    ]
    if result.spec.duration_s is not None:
        note = f"Durations overridden to {result.spec.duration_s:g} s: the paper's numbers do not compare and are left out."
        lines += [note, ""]
    for s in result.scenarios:
        tab, what = TABLE_OF.get(s, ("Scenario", s))
        lines += [f"## {tab}: {s} ({what})", "", *_paper_table(result, s), "", "SI:", "", *_si_table(result, s), ""]
    lines += ["## The paper's claims and the differences", "", *_observations(result), ""]
    if figs:
        lines += ["## Figures", ""]
        lines += [f"- [{p.name}]({p.name}): {cap}" for p, cap in figs]
        lines.append("")
    p = out_dir / "report.md"
    write_text(p, "\n".join(lines))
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
        ax.set_xlabel("t (s)")
        ax.set_ylabel("pitch (deg)")
        ax.set_title(title)
        ax.grid(True, alpha=0.3)
        ax.legend(fontsize=7)

    def gains(ax, s: str) -> None:
        t = tr(s, "ddpg-adrc")
        if t is None:
            return
        ax.plot(t["t_s"], t["b_pitch"], label="b ((rad/s^2)/N)")
        ax.plot(t["t_s"], t["wc_pitch"], label="w_c (rad/s)")
        ax.set_xlabel("t (s)")
        ax.set_title("DDPG-ADRC online gains")
        ax.grid(True, alpha=0.3)
        ax.legend(fontsize=7)

    def compensation(ax, s: str, keys) -> None:
        for k in keys:
            t = tr(s, k)
            if t is not None:
                ax.plot(t["t_s"], t["z3_pitch"] / t["b_pitch"], lw=1.2, label=k)
        ax.set_xlabel("t (s)")
        ax.set_ylabel("z3 / b (N)")
        ax.set_title("compensation z3/b")
        ax.grid(True, alpha=0.3)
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
            compensation(axs[1], step, [ref, "ddpg-adrc"])
            save(fig, "fig07_fixed_adrc_step.png", "Fig. 7: fixed ADRC step response; z3/b of fixed ADRC and DDPG-ADRC")
    if step in oc:
        fig, axs = plt.subplots(1, 2, figsize=(10, 3.6))
        response(axs[0], step, fixed, "(a) ADRC with different b")
        response(axs[1], step, mpcs, "(b) MPC with different b")
        save(fig, "fig08_b_sensitivity_step.png", "Fig. 8: ADRC and MPC with b = 12..15, step")
    if gust in oc and "ddpg-adrc" in oc[gust]:
        fig, axs = plt.subplots(1, 2, figsize=(10, 3.6))
        response(axs[0], gust, ["ddpg-adrc"], "(a) DDPG-ADRC, gust 1..1.5 s")
        gains(axs[1], gust)
        save(fig, "fig09_ddpg_gust.png", "Fig. 9: DDPG-ADRC under the gust and its online gains")
        if ref:
            fig, ax = plt.subplots(1, 1, figsize=(6, 3.6))
            compensation(ax, gust, [ref, "ddpg-adrc"])
            save(fig, "fig10_compensation_gust.png", "Fig. 10: compensation z3/b under the gust, fixed ADRC and DDPG-ADRC")
    if gust in oc:
        fig, axs = plt.subplots(1, 2, figsize=(10, 3.6))
        response(axs[0], gust, fixed, "(a) ADRC with different b, gust")
        response(axs[1], gust, mpcs, "(b) MPC with different b, gust")
        save(fig, "fig11_b_sensitivity_gust.png", "Fig. 11: ADRC and MPC with b = 12..15 under the gust")
    if sweep in oc:
        fig, axs = plt.subplots(1, 2, figsize=(10, 3.6))
        response(axs[0], sweep, [k for k in (ref, "ddpg-adrc") if k], "(a) ADRC and DDPG-ADRC, sweep")
        response(axs[1], sweep, mpcs, "(b) MPC with different b, sweep")
        save(fig, "fig12_sweep.png", "Fig. 12: sine sweep, ADRC and DDPG-ADRC; MPC with b = 12..15")
    return made
