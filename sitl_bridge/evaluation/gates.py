"""Gates for shipping a gain policy (issue 18, item 3), checked on numbers, each pass or fail.

Evaluated on the test campaign's rows (a campaign folder flown with
``sitl-bridge campaign scenarios/campaigns/realistic.toml``: the policy, the paper's fixed
ADRC and the best constant tuned on the same distribution, paired by run) and on every
shipped scenario (``scenarios/*.toml``, flown here with the policy and the paper's fixed ADRC):

1. ``no_new_divergence`` -- no run or scenario where the policy diverges and the fixed ADRC
   does not;
2. ``no_new_oscillation`` -- no run or scenario where the policy oscillates (sustained, in a
   quiet window: :meth:`sitl_bridge.results.RunResult.oscillation`) and the fixed ADRC does not;
3. ``scenarios_tracking`` -- on every shipped scenario, ITAE and ITSE (paper convention,
   summed over the commanded axes) at most 5 % above the fixed ADRC's;
4. ``effort`` -- median over the campaign's runs of the RMS du/dt (roll and pitch together)
   at most 1.2 x the best constant's;
5. ``beats_best_constant`` -- median ITAE and ITSE at least 5 % below the best constant's,
   paired, with the 95 % bootstrap interval of each change below zero.

The policy ships as the "best available" controller only if it passes every gate; otherwise
the best constant does (:func:`sitl_bridge.builders.best_available`, from the verdict written
on the card).
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from pathlib import Path

import numpy as np

from sitl_bridge.config import load_scenario
from sitl_bridge.evaluation.campaign_search import median_change
from sitl_bridge.evaluation.controllers import ControllerChoice, adrc_key
from sitl_bridge.evaluation.executors import LocalExecutor
from sitl_bridge.evaluation.flight import FlightTask, fly
from sitl_bridge.paths import scenarios_dir

__all__ = [
    "EFFORT_RATIO", "GATES", "MARGIN", "campaign_gates", "comparison_markdown", "fly_scenarios", "format_verdict", "gate_verdict",
    "shipped_scenarios",
]  # fmt: skip

#: Tracking margin of gates 3 and 5 (5 %).
MARGIN = 0.05
#: Largest ratio of the policy's median RMS du/dt to the best constant's (gate 4).
EFFORT_RATIO = 1.2
GATES = ("no_new_divergence", "no_new_oscillation", "scenarios_tracking", "effort", "beats_best_constant")


def _truth(v) -> bool:
    return v is True or (isinstance(v, str) and v.lower() == "true")


def _by_run(rows: Iterable[dict], key: str) -> dict[int, dict]:
    return {int(r["run"]): r for r in rows if r["controller"] == key}


def campaign_gates(
    rows: Sequence[dict],
    policy: str = "ddpg-adrc",
    fixed: str = "adrc-b12",
    best: str = "adrc-rbest",
    confidence: float = 0.95,
    n_boot: int = 2000,
    seed: int = 0,
) -> dict:
    """The campaign's figures of every gate, paired by run (rows as in runs.csv / rows.jsonl).

    Returns
    -------
    dict
        ``runs``; per controller ``diverged``, ``oscillating`` (runs not diverged),
        ``median_itae``/``median_itse``/``median_du_dt_rms``; ``new_divergence`` and
        ``new_oscillation`` (runs where only the policy has one, against ``fixed``);
        ``against_best`` (paired median changes of ITAE, ITSE and RMS du/dt against ``best``
        over the runs where neither diverged).
    """
    p, f, b = _by_run(rows, policy), _by_run(rows, fixed), _by_run(rows, best)
    runs = sorted(set(p) & set(f) & set(b))
    if not runs:
        raise ValueError(f"no run has all of {policy}, {fixed} and {best}")
    per = {}
    for key, d in ((policy, p), (fixed, f), (best, b)):
        ok = [d[k] for k in runs if not _truth(d[k]["diverged"])]
        per[key] = {
            "diverged": len(runs) - len(ok),
            "oscillating": sum(_truth(r.get("oscillation")) for r in ok),
            **{f"median_{m}": float(np.median([float(r[m]) for r in ok])) if ok else math.nan
               for m in ("itae", "itse", "du_dt_rms")},
        }  # fmt: skip
    new_div = [k for k in runs if _truth(p[k]["diverged"]) and not _truth(f[k]["diverged"])]
    new_osc = [k for k in runs if not _truth(p[k]["diverged"]) and _truth(p[k].get("oscillation"))
               and not _truth(f[k].get("oscillation")) and not _truth(f[k]["diverged"])]  # fmt: skip
    both = [k for k in runs if not _truth(p[k]["diverged"]) and not _truth(b[k]["diverged"])]
    against = {}
    for m in ("itae", "itse", "du_dt_rms"):
        against[m] = median_change([float(p[k][m]) for k in both], [float(b[k][m]) for k in both], confidence, n_boot, seed)
    return {"runs": len(runs), "pairs_with_best": len(both), "per_controller": per, "new_divergence": new_div,
            "new_oscillation": new_osc, "against_best": against,
            "keys": {"policy": policy, "fixed": fixed, "best": best}}  # fmt: skip


def shipped_scenarios() -> list[str]:
    """The shipped scenario files' names (``scenarios/*.toml``), sorted."""
    return sorted(p.stem for p in scenarios_dir().glob("*.toml"))


def fly_scenarios(
    policy: str | Path, names: Sequence[str] | None = None, jobs: int = 1, fixed: tuple[float, float] = (12.0, 22.2)
) -> dict:
    """Each shipped scenario flown with the policy and with the paper's fixed ADRC (b, w_c on roll and pitch).

    Returns ``{scenario: {"policy": figures, "fixed": figures}}``, figures ``itae``, ``itse``
    (paper convention, summed over the commanded axes), ``diverged``, ``oscillation``.
    """
    names = shipped_scenarios() if names is None else list(names)
    fixed_choice = ControllerChoice(adrc_key(*fixed), "adrc", float(fixed[0]), float(fixed[1]))
    pol_choice = ControllerChoice("ddpg-adrc", "ddpg-adrc")
    tasks = []
    for n in names:
        sc = load_scenario(n)
        tasks.append(FlightTask(f"{n}:policy", "ddpg-adrc", pol_choice.apply(sc), str(policy)))
        tasks.append(FlightTask(f"{n}:fixed", fixed_choice.key, fixed_choice.apply(sc), None))
    out: dict = {n: {} for n in names}
    for i, o in LocalExecutor(jobs).imap(fly, tasks):
        n, who = tasks[i].task_id.split(":")
        out[n][who] = {"itae": o.paper["itae"], "itse": o.paper["itse"], "diverged": bool(o.diverged),
                       "oscillation": bool(o.oscillation.get("detected", False))}  # fmt: skip
    return out


def _rel(a: float, b: float) -> float:
    return a / b - 1.0 if b > 0 else (0.0 if a == b else math.inf)


def gate_verdict(camp: dict, scen: dict, margin: float = MARGIN, effort_ratio: float = EFFORT_RATIO) -> dict:
    """Pass or fail per gate with its numbers, and ``passed`` (all of them).

    Parameters
    ----------
    camp : dict
        :func:`campaign_gates`.
    scen : dict
        :func:`fly_scenarios`.
    """
    keys = camp["keys"]
    s_div = [n for n, v in scen.items() if v["policy"]["diverged"] and not v["fixed"]["diverged"]]
    s_osc = [n for n, v in scen.items()
             if v["policy"]["oscillation"] and not v["fixed"]["oscillation"] and not v["policy"]["diverged"]]  # fmt: skip
    worse = {}
    for n, v in scen.items():
        d = {m: _rel(v["policy"][m], v["fixed"][m]) for m in ("itae", "itse")}
        if v["policy"]["diverged"] or any(x > margin for x in d.values()):
            worse[n] = d
    ab = camp["against_best"]
    rate = camp["per_controller"][keys["policy"]]["median_du_dt_rms"] / camp["per_controller"][keys["best"]]["median_du_dt_rms"]
    beats = all(ab[m]["change"] <= -margin and ab[m]["ci_high"] < 0.0 for m in ("itae", "itse"))
    gates = {
        "no_new_divergence": {"passed": not camp["new_divergence"] and not s_div,
                              "campaign_runs": camp["new_divergence"], "scenarios": s_div},
        "no_new_oscillation": {"passed": not camp["new_oscillation"] and not s_osc,
                               "campaign_runs": camp["new_oscillation"], "scenarios": s_osc},
        "scenarios_tracking": {"passed": not worse, "margin": margin, "worse": worse,
                               "change": {n: {m: _rel(v["policy"][m], v["fixed"][m]) for m in ("itae", "itse")}
                                          for n, v in scen.items()}},
        "effort": {"passed": bool(rate <= effort_ratio), "ratio_of_medians": rate, "limit": effort_ratio},
        "beats_best_constant": {"passed": bool(beats), "margin": margin,
                                **{m: {k: ab[m][k] for k in ("change", "ci_low", "ci_high")} for m in ("itae", "itse")}},
    }  # fmt: skip
    return {"gates": gates, "passed": all(g["passed"] for g in gates.values())}


def format_verdict(v: dict, camp: dict) -> list[str]:
    """One line per gate: PASS/FAIL and its numbers."""
    g = v["gates"]
    keys = camp["keys"]
    pc = camp["per_controller"]

    def mark(name: str) -> str:
        return "PASS" if g[name]["passed"] else "FAIL"

    d, o, t, e, b = (g[n] for n in GATES)
    worst = max(((n, max(c.values())) for n, c in t["change"].items()), key=lambda x: x[1], default=("-", 0.0))
    lines = [
        f"{mark('no_new_divergence')} no new divergence: {len(d['campaign_runs'])} campaign runs and "
        f"{len(d['scenarios'])} scenarios where only the policy diverged (policy {pc[keys['policy']]['diverged']}, "
        f"fixed {pc[keys['fixed']]['diverged']}, best {pc[keys['best']]['diverged']} of {camp['runs']} runs)"
        + (f": {', '.join(d['scenarios'])}" if d["scenarios"] else ""),
        f"{mark('no_new_oscillation')} no new sustained oscillation: {len(o['campaign_runs'])} campaign runs and "
        f"{len(o['scenarios'])} scenarios where only the policy oscillates (oscillating runs: policy "
        f"{pc[keys['policy']]['oscillating']}, fixed {pc[keys['fixed']]['oscillating']}, best {pc[keys['best']]['oscillating']})"
        + (f": {', '.join(o['scenarios'])}" if o["scenarios"] else ""),
        f"{mark('scenarios_tracking')} every shipped scenario within +{100 * t['margin']:.0f} % of the fixed ADRC's ITAE "
        f"and ITSE: {len(t['worse'])} of {len(t['change'])} worse (largest {worst[0]} {100 * worst[1]:+.1f} %)",
        f"{mark('effort')} median RMS du/dt {e['ratio_of_medians']:.2f} x the best constant's (limit {e['limit']:.1f} x)",
        f"{mark('beats_best_constant')} median ITAE {100 * b['itae']['change']:+.1f} % "
        f"[{100 * b['itae']['ci_low']:+.1f}, {100 * b['itae']['ci_high']:+.1f}], ITSE {100 * b['itse']['change']:+.1f} % "
        f"[{100 * b['itse']['ci_low']:+.1f}, {100 * b['itse']['ci_high']:+.1f}] against the best constant "
        f"(needs <= -{100 * b['margin']:.0f} % with the CI below 0)",
        "verdict: " + ("the policy passes every gate" if v["passed"]
                       else "the policy fails; the best constant is the best available controller"),  # fmt: skip
    ]
    return lines



def comparison_markdown(
    rows: Sequence[dict], controllers: Sequence[str], reference: str, n_boot: int = 2000, seed: int = 0
) -> str:
    """Per controller of a campaign: divergences, oscillating runs, median ITAE/ITSE with the paired
    median change against ``reference`` (95 % bootstrap CI, runs where neither diverged) and the
    median RMS du/dt, as a markdown table (the card's and the README's)."""
    ref = _by_run(rows, reference)
    lines = [
        f"| controller | diverged | oscillating | median ITAE | ITAE vs {reference} | median ITSE | ITSE vs {reference} "
        "| RMS du/dt p50 (N/s) |",
        "|---|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for c in controllers:
        mine = _by_run(rows, c)
        runs = sorted(set(mine) & set(ref))
        ok = [mine[k] for k in runs if not _truth(mine[k]["diverged"])]
        both = [k for k in runs if not _truth(mine[k]["diverged"]) and not _truth(ref[k]["diverged"])]
        cells = [c, str(len(runs) - len(ok)), str(sum(_truth(r.get("oscillation")) for r in ok))]
        for m in ("itae", "itse"):
            cells.append(f"{np.median([float(r[m]) for r in ok]):.4g}" if ok else "-")
            if c == reference or not both:
                cells.append("-")
            else:
                ch = median_change([float(mine[k][m]) for k in both], [float(ref[k][m]) for k in both], 0.95, n_boot, seed)
                cells.append(f"{100 * ch['change']:+.1f} % [{100 * ch['ci_low']:+.1f}, {100 * ch['ci_high']:+.1f}]")
        cells.append(f"{np.median([float(r['du_dt_rms']) for r in ok]):.4g}" if ok else "-")
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"
