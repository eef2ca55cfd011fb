"""Issue 18 item 3: the shipping gates, their rule on known rows, the card's verdict re-flown, the default it sets.

The shipped card (``card.json["gates"]``, written by ``sitl-bridge gates --write-card`` from
the 200-run realistic campaign and every shipped scenario) records the gates' figures and the
first runs' per-run figures. This checks the verdict follows from the card's own numbers,
flies a sample again (campaign runs and scenarios: real JSBSim flights), and checks that a
scenario naming no controller flies what the verdict says.
"""

from __future__ import annotations

import dataclasses
import json
import math

import numpy as np
import pytest

from sitl_bridge import builders
from sitl_bridge.config import load_scenario
from sitl_bridge.evaluation.campaign import load_campaign
from sitl_bridge.evaluation.campaign_search import campaign_tasks
from sitl_bridge.evaluation.flight import fly
from sitl_bridge.evaluation.gates import GATES, campaign_gates, fly_scenarios, gate_verdict
from sitl_bridge.paths import scenarios_dir
from sitl_bridge.policy import default_policy_dir, load_card


def _rows(n: int, policy_scale: float, osc_policy: tuple[int, ...] = (), rate_scale: float = 1.0) -> list[dict]:
    rng = np.random.default_rng(0)
    rows = []
    for k in range(n):
        base = float(rng.uniform(50.0, 500.0))
        for key, scale, rate in (("adrc-b12", 1.3, 40.0), ("adrc-rbest", 1.0, 30.0),
                                 ("ddpg-adrc", policy_scale, 30.0 * rate_scale)):  # fmt: skip
            e = base * scale * float(rng.uniform(0.98, 1.02))
            rows.append({"run": k, "controller": key, "itae": e, "itse": e * e / 100, "diverged": False,
                         "oscillation": key == "ddpg-adrc" and k in osc_policy, "du_dt_rms": rate})  # fmt: skip
    return rows


SCEN_OK = {"paper-step": {"policy": {"itae": 9.0, "itse": 0.28, "diverged": False, "oscillation": False},
                          "fixed": {"itae": 9.0, "itse": 0.285, "diverged": False, "oscillation": False}}}  # fmt: skip


def test_gates_pass_a_policy_10_percent_better_and_fail_each_violation():
    v = gate_verdict(campaign_gates(_rows(40, 0.9), n_boot=500), SCEN_OK)
    assert v["passed"] and set(v["gates"]) == set(GATES)
    assert v["gates"]["beats_best_constant"]["itae"]["change"] == pytest.approx(-0.1, abs=0.02)
    # 3 % better only: the margin is 5 %
    assert not gate_verdict(campaign_gates(_rows(40, 0.97), n_boot=500), SCEN_OK)["gates"]["beats_best_constant"]["passed"]
    # oscillating where the fixed ADRC does not
    v = gate_verdict(campaign_gates(_rows(40, 0.9, osc_policy=(3,)), n_boot=500), SCEN_OK)
    assert not v["passed"] and v["gates"]["no_new_oscillation"]["campaign_runs"] == [3]
    # 1.3 x the best constant's effort
    v = gate_verdict(campaign_gates(_rows(40, 0.9, rate_scale=1.3), n_boot=500), SCEN_OK)
    assert not v["gates"]["effort"]["passed"] and v["gates"]["effort"]["ratio_of_medians"] == pytest.approx(1.3)
    # a scenario 6 % worse in ITSE than the fixed ADRC
    worse = {"s": {"policy": {**SCEN_OK["paper-step"]["policy"], "itse": 0.285 * 1.06}, "fixed": SCEN_OK["paper-step"]["fixed"]}}
    v = gate_verdict(campaign_gates(_rows(40, 0.9), n_boot=500), worse)
    assert not v["gates"]["scenarios_tracking"]["passed"] and list(v["gates"]["scenarios_tracking"]["worse"]) == ["s"]
    # a divergence of the policy where the fixed ADRC holds
    rows = _rows(40, 0.9)
    next(r for r in rows if r["run"] == 5 and r["controller"] == "ddpg-adrc")["diverged"] = True
    v = gate_verdict(campaign_gates(rows, n_boot=500), SCEN_OK)
    assert not v["passed"] and v["gates"]["no_new_divergence"]["campaign_runs"] == [5]


# ---------------------------------------------------------------- the shipped card's verdict

needs_card = pytest.mark.skipif(
    not default_policy_dir().is_dir() or "gates" not in load_card(default_policy_dir()),
    reason="no gate verdict on the shipped card",
)


def _gates() -> dict:
    return load_card(default_policy_dir())["gates"]


@needs_card
def test_the_cards_verdict_follows_from_its_numbers():
    g = _gates()
    v = gate_verdict(g["campaign_figures"], g["scenarios"])
    assert {k: x["passed"] for k, x in v["gates"].items()} == {k: x["passed"] for k, x in g["gates"].items()}
    assert g["verdict"] == ("pass" if v["passed"] else "fail")
    assert g["runs"] == 200 and set(g["scenarios"]) == {p.stem for p in scenarios_dir().glob("*.toml")}
    if g["verdict"] == "fail":
        assert g["best_available"] == {"name": "adrc", "b": g["best_constant"]["b"], "wc": g["best_constant"]["wc"]}


@needs_card
def test_a_sample_of_the_gate_runs_flies_again_to_the_cards_figures():
    g = _gates()
    spec = load_campaign(scenarios_dir() / "campaigns" / "realistic.toml")
    assert (g["best_constant"]["b"], g["best_constant"]["wc"]) == spec.rbest
    runs = min(2, g["sample"]["runs"])
    choices = spec.choices()
    for key, want in g["sample"]["rows"].items():
        tasks = campaign_tasks(spec, choices[key], runs)
        if key == "ddpg-adrc":
            tasks = [dataclasses.replace(t, policy=str(default_policy_dir())) for t in tasks]
        for t, w in zip(tasks, want):
            o = fly(t)
            assert o.diverged == w["diverged"] and o.oscillation["detected"] == w["oscillation"], (key, w["run"])
            for m in ("itae", "itse"):
                assert o.paper[m] == pytest.approx(w[m], rel=1e-9), (key, w["run"], m)
            assert o.effort["du_dt_rms"] == pytest.approx(w["du_dt_rms"], rel=1e-9)
    got = fly_scenarios(default_policy_dir(), ["paper-step", "realistic-step"])
    for name, pair in got.items():
        for who, fig in pair.items():
            want = g["scenarios"][name][who]
            assert fig["diverged"] == want["diverged"] and fig["oscillation"] == want["oscillation"]
            assert fig["itae"] == pytest.approx(want["itae"], rel=1e-9) and fig["itse"] == pytest.approx(want["itse"], rel=1e-9)


@needs_card
def test_a_scenario_naming_no_controller_flies_what_the_verdict_says():
    g = _gates()
    hover = load_scenario("hover")
    assert not hover.controller.named
    ctrl = builders.resolve_controller(hover, None, None)
    reason = builders.controller_reason(hover, None, None)
    if g["verdict"] == "pass":
        assert ctrl.name == "ddpg-adrc" and "passed the shipping gates" in reason
        return
    assert ctrl.name == "adrc" and "failed its shipping gates" in reason
    gains = ctrl.spec.adrc
    assert (gains.b_pitch, gains.wc_pitch_rad_s) == (g["best_available"]["b"], g["best_available"]["wc"])
    assert (gains.b_roll, gains.wc_roll_rad_s) == (g["best_available"]["b"], g["best_available"]["wc"])
    # a named controller, --controller and --policy still win over the verdict
    assert builders.resolve_controller(load_scenario("paper-step"), None, None).spec.adrc.wc_pitch_rad_s == 22.2
    assert builders.resolve_controller(hover, "pid", None).name == "pid"
    assert builders.resolve_controller(hover, None, str(default_policy_dir())).name == "ddpg-adrc"


def test_a_failed_verdict_without_a_constant_or_a_broken_card_keeps_the_policy(tmp_path, monkeypatch):
    monkeypatch.setattr(builders, "default_policy_dir", lambda: tmp_path)
    hover = load_scenario("hover")
    for card in ({"gates": {"verdict": "fail"}}, {"gates": {"verdict": "maybe"}}, {}):
        (tmp_path / "card.json").write_text(json.dumps(card))
        assert builders.gate_verdict() is None
        assert builders.best_controller_name(hover) == "ddpg-adrc"
        assert "records no gate verdict" in builders.controller_reason(hover, None, None)
    (tmp_path / "card.json").write_text("{not json")
    assert builders.gate_verdict() is None
    good = {"gates": {"verdict": "fail", "best_available": {"name": "adrc", "b": 17.0, "wc": 7.5},
                      "gates": {"effort": {"passed": False}, "no_new_divergence": {"passed": True}}}}  # fmt: skip
    (tmp_path / "card.json").write_text(json.dumps(good))
    ctrl = builders.resolve_controller(hover, None, None)
    assert ctrl.name == "adrc" and ctrl.spec.adrc.b_pitch == 17.0 and ctrl.spec.adrc.wc_roll_rad_s == 7.5
    assert math.isclose(ctrl.spec.adrc.b_yaw, hover.controller.b_yaw)  # yaw keeps the scenario's gains
    assert "failed its shipping gates (effort)" in builders.controller_reason(hover, None, None)


@needs_card
def test_run_says_which_controller_flew_and_why(tmp_path, capsys):
    from sitl_bridge.cli import main

    g = _gates()
    assert main(["run", "hover", "--out", str(tmp_path)]) == 0
    out = capsys.readouterr().out
    summary = json.loads((tmp_path / "summary.json").read_text())
    if g["verdict"] == "pass":
        assert "controller ddpg-adrc: " in out and summary["controller"] == "ddpg-adrc"
        return
    assert "controller adrc: the scenario names no controller: the best constant ADRC" in out and "failed" in out
    rows = (tmp_path / "trace.csv").read_text().splitlines()
    head = rows[0].split(",")
    last = dict(zip(head, rows[-1].split(",")))
    assert float(last["b_pitch"]) == g["best_available"]["b"] and float(last["wc_roll"]) == g["best_available"]["wc"]


def test_gates_refuse_a_campaign_of_another_policy(tmp_path, capsys):
    from sitl_bridge.cli import main

    # the campaign flies ddpg-adrc-realistic; without --policy the shipped card would get its verdict
    rc = main(["gates", "--campaign", "campaigns/realistic-gates-realistic-policy.toml", "--dir", str(tmp_path)])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and "flies the policy" in err[-1] and "ddpg-adrc-realistic" in err[-1], err
    assert "gates" in load_card(default_policy_dir())  # the card is untouched
    # the matching policy passes the check and stops at the (empty) folder instead
    rc = main(["gates", "--campaign", "campaigns/realistic-gates-realistic-policy.toml", "--dir", str(tmp_path),
               "--policy", "ddpg-adrc-realistic"])  # fmt: skip
    assert rc == 2 and "not a flown campaign folder" in capsys.readouterr().err
