"""Issue 18 item 2-3: the policy trained for the realistic world (``policies/ddpg-adrc-realistic``).

Its card records the gates (``sitl-bridge gates --policy policies/ddpg-adrc-realistic
--write-card``) on the 200-run test campaign and every shipped scenario. This checks that the
verdict follows from the card's numbers, re-flies a sample of its gate runs and scenarios
(real JSBSim flights with the realistic vehicle: noise, estimator, delay, rotor lag) to the
card's figures, and that a failed verdict leaves the default alone: a scenario naming no
controller does not fly this policy.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from sitl_bridge import builders
from sitl_bridge.config import load_scenario
from sitl_bridge.evaluation.campaign import load_campaign
from sitl_bridge.evaluation.campaign_search import campaign_tasks
from sitl_bridge.evaluation.flight import fly
from sitl_bridge.evaluation.gates import campaign_gates, fly_scenarios, gate_verdict
from sitl_bridge.paths import policies_dir, scenarios_dir
from sitl_bridge.policy import load_actor, load_card

POLICY = policies_dir() / "ddpg-adrc-realistic"

pytestmark = pytest.mark.skipif(not (POLICY / "card.json").is_file(), reason="no realistic policy shipped")


def _gates() -> dict:
    return load_card(POLICY)["gates"]


def test_the_policy_sees_only_the_autopilot_observation_and_its_box_holds_the_best_constant():
    actor = load_actor(POLICY)
    assert actor.meta["observation"] == "autopilot" and actor.n_obs == 9
    b, wc = _gates()["best_constant"]["b"], _gates()["best_constant"]["wc"]
    assert actor.action_low[0] <= b <= actor.action_high[0] and actor.action_low[1] <= wc <= actor.action_high[1]
    assert sum(p.stat().st_size for p in POLICY.iterdir()) < 1 << 20


def test_the_verdict_follows_from_the_cards_numbers():
    g = _gates()
    v = gate_verdict(g["campaign_figures"], g["scenarios"])
    assert {k: x["passed"] for k, x in v["gates"].items()} == {k: x["passed"] for k, x in g["gates"].items()}
    assert g["verdict"] == ("pass" if v["passed"] else "fail")
    assert g["runs"] == 200 and set(g["scenarios"]) == {p.stem for p in scenarios_dir().glob("*.toml")}
    rows = [dict(r, controller=k) for k, rs in g["sample"]["rows"].items() for r in rs]
    assert campaign_gates(rows, n_boot=200)["runs"] == g["sample"]["runs"]


def test_a_sample_of_its_gate_runs_flies_again_to_the_cards_figures():
    g = _gates()
    spec = load_campaign(scenarios_dir() / "campaigns" / "realistic.toml")
    tasks = [dataclasses.replace(t, policy=str(POLICY)) for t in campaign_tasks(spec, spec.choices()["ddpg-adrc"], 2)]
    for t, w in zip(tasks, g["sample"]["rows"]["ddpg-adrc"]):
        o = fly(t)
        assert o.diverged == w["diverged"] and o.oscillation["detected"] == w["oscillation"], w["run"]
        for m in ("itae", "itse"):
            assert o.paper[m] == pytest.approx(w[m], rel=1e-9), (w["run"], m)
        assert o.effort["du_dt_rms"] == pytest.approx(w["du_dt_rms"], rel=1e-9)
    for name, pair in fly_scenarios(POLICY, ["realistic-step"]).items():
        want = g["scenarios"][name]["policy"]
        got = pair["policy"]
        assert got["diverged"] == want["diverged"] and got["oscillation"] == want["oscillation"]
        assert got["itae"] == pytest.approx(want["itae"], rel=1e-9) and got["itse"] == pytest.approx(want["itse"], rel=1e-9)


def test_a_failed_verdict_does_not_make_it_the_default():
    g = _gates()
    hover = load_scenario("hover")
    assert not hover.controller.named
    mine = load_actor(POLICY).weights[0]
    ctrl = builders.resolve_controller(hover, None, None)
    if g["verdict"] == "fail":
        assert builders.default_policy_dir().resolve() != POLICY.resolve()
        assert ctrl.scheduler is None or not np.array_equal(ctrl.scheduler.actor.weights[0], mine)
    # asked for with --policy, it flies
    asked = builders.resolve_controller(hover, None, str(POLICY))
    assert asked.name == "ddpg-adrc" and np.array_equal(asked.scheduler.actor.weights[0], mine)
    assert "--policy" in builders.controller_reason(hover, None, str(POLICY))
