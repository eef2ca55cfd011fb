"""The paper suite: a shortened run gives a consistent report.md and results.json; any --jobs gives the same numbers."""

from __future__ import annotations

import json
import math
import re

import pytest

from sitl_bridge.cli import main
from sitl_bridge.errors import UsageError
from sitl_bridge.evaluation.controllers import is_fixed_adrc, parse_controller
from sitl_bridge.evaluation.executors import LocalExecutor, make_executor
from sitl_bridge.evaluation.search import GridSpec
from sitl_bridge.evaluation.suite import SuiteSpec, run_suite

KEYS = ["mpc-b12", "mpc-b13", "mpc-b14", "mpc-b15", "adrc-b12", "adrc-b13", "adrc-b14", "adrc-b15", "adrc-best", "ddpg-adrc"]


@pytest.fixture(scope="module")
def quick(tmp_path_factory):
    out = tmp_path_factory.mktemp("evaluate")
    argv = ["evaluate", "--suite", "quick", "--scenarios", "paper-step", "paper-gust", "--jobs", "2", "--no-progress"]
    assert main([*argv, "--out", str(out)]) == 0
    return out, json.loads((out / "results.json").read_text())


@pytest.mark.slow
def test_results_json_has_the_paper_shape(quick):
    _, doc = quick
    assert list(doc["scenarios"]) == ["paper-step", "paper-gust"]
    for s, by_ctrl in doc["scenarios"].items():
        assert list(by_ctrl) == KEYS
        for k, f in by_ctrl.items():
            assert set(f) == {"itae", "itse", "iae", "reward", "diverged"}, (s, k)
            assert f["diverged"] is False and all(math.isfinite(f[m]) and f[m] > 0 for m in ("itae", "itse", "iae"))
            si = doc["si"][s][k]
            # SI integrals are the paper figures times dt (1 kHz runs)
            assert si["itae"] == pytest.approx(f["itae"] * 1e-3, rel=1e-12)
    best = doc["adrc_best"]
    assert best["tuned_on"] == ["paper-step", "paper-gust"]
    assert 12.0 <= best["b"] <= 20.0 and 20.0 <= best["wc_rad_s"] <= 45.0  # the shipped policy's action bounds
    scored = [p for p in doc["search"] if p["score"] is not None]
    assert min(scored, key=lambda p: p["score"])["score"] == best["score"]
    assert doc["controllers"]["adrc-best"] == {"name": "adrc", "b": best["b"], "wc_rad_s": best["wc_rad_s"]}


@pytest.mark.slow
def test_report_shows_the_numbers_of_results_json(quick):
    out, doc = quick
    text = (out / "report.md").read_text()
    assert "## Table 2: paper-step" in text and "## Table 3: paper-gust" in text
    assert "Durations overridden" in text  # the quick suite does not compare with the paper's numbers
    for s, by_ctrl in doc["scenarios"].items():
        section = text.split(f": {s} (")[1].split("## ")[0]
        for k, f in by_ctrl.items():
            row = next(line for line in section.splitlines() if line.startswith(f"| {k}"))
            assert f"{f['itae']:.4g}" in row and f"{f['reward']:.0f}" in row, (s, k, row)
    figs = ("fig06_ddpg_step.png", "fig07_fixed_adrc_step.png", "fig08_b_sensitivity_step.png", "fig11_b_sensitivity_gust.png")
    for fig in figs:
        assert (out / fig).stat().st_size > 5000
        assert f"]({fig})" in text


@pytest.mark.slow
def test_any_number_of_jobs_gives_identical_numbers():
    spec = SuiteSpec("tiny", scenarios=("paper-gust",), mpc_b=(13.0,), adrc_b=(12.0,), grid_b=2, grid_wc=1, duration_s=1.2)
    one = run_suite(spec, LocalExecutor(1)).results_json()
    two = run_suite(spec, LocalExecutor(2)).results_json()
    assert json.dumps(one, sort_keys=True) == json.dumps(two, sort_keys=True)
    assert list(one["scenarios"]["paper-gust"]) == ["mpc-b13", "adrc-b12", "adrc-best", "ddpg-adrc"]
    stages = [p["stage"] for p in one["search"]]
    assert stages.count("coarse") == 2 and 1 <= stages.count("fine") <= 8
    assert all(12.0 <= p["b"] <= 20.0 and 20.0 <= p["wc_rad_s"] <= 45.0 for p in one["search"])


def test_controller_keys():
    assert parse_controller("adrc-b13").wc_rad_s == 22.2 and parse_controller("adrc-b13").b == 13.0
    assert parse_controller("adrc-b14.5-wc30").wc_rad_s == 30.0
    assert parse_controller("mpc-b12").name == "mpc" and parse_controller("adrc-best", (15.0, 45.0)).b == 15.0
    assert is_fixed_adrc("adrc-b12") and not is_fixed_adrc("adrc-best")
    for bad in ("adrc", "mpc-b", "adrc-best", "lqr", "adrc-b0.01"):
        with pytest.raises(UsageError):
            parse_controller(bad)


def test_grid_stays_inside_the_bounds():
    g = GridSpec((12.0, 20.0), (20.0, 45.0), 5, 6)
    assert len(g.coarse()) == 30 and g.coarse()[0] == (12.0, 20.0) and g.coarse()[-1] == (20.0, 45.0)
    assert sorted(g.fine((20.0, 45.0))) == [(19.0, 42.5), (19.0, 45.0), (20.0, 42.5)]


def test_bad_executor_and_jobs_are_usage_errors(capsys):
    with pytest.raises(UsageError, match="--address needs --executor ray"):
        make_executor("local", 1, "auto")
    assert main(["evaluate", "--jobs", "0"]) == 2
    assert re.search(r"--jobs must be >= 1", capsys.readouterr().err)


def test_progress_total_never_changes_during_a_run():
    # a 2 x 2 coarse grid has its best point on a corner: fewer than 8 refinement points exist
    spec = SuiteSpec("progress", scenarios=("paper-step",), mpc_b=(12.0,), adrc_b=(12.0,), grid_b=2, grid_wc=2,
                     refine=True, duration_s=0.3)  # fmt: skip
    seen: list[tuple[int, int]] = []
    run_suite(spec, LocalExecutor(1), None, lambda done, total: seen.append((done, total)))
    totals = {t for _, t in seen}
    assert len(totals) == 1, totals
    dones = [d for d, _ in seen]
    assert dones == sorted(dones) and dones[-1] == totals.pop()


def test_the_realistic_suite_flies_the_realistic_scenarios_with_the_realistic_best_constant_and_pid():
    from sitl_bridge.evaluation.campaign import load_campaign
    from sitl_bridge.evaluation.suite import REALISTIC_CAMPAIGN, REALISTIC_SCENARIOS, suite_spec
    from sitl_bridge.paths import scenarios_dir

    spec = suite_spec("realistic")
    assert spec.scenarios == REALISTIC_SCENARIOS == ("realistic-step", "realistic-gust", "slow-rotors")
    assert spec.rbest == load_campaign(scenarios_dir() / REALISTIC_CAMPAIGN).rbest == (16.0, 6.0)
    keys = [c.key for c in spec.matrix()]
    assert keys[-3:] == ["adrc-rbest", "pid", "ddpg-adrc"] and keys[:8] == KEYS[:8]
    rbest = next(c for c in spec.matrix() if c.key == "adrc-rbest")
    assert (rbest.name, rbest.b, rbest.wc_rad_s) == ("adrc", 16.0, 6.0)
    assert suite_spec("paper").rbest is None and not suite_spec("paper").pid
    with pytest.raises(UsageError, match="unknown suite 'nope'"):
        suite_spec("nope")


@pytest.mark.slow
def test_a_realistic_run_reports_oscillation_and_effort(tmp_path):
    import dataclasses

    from sitl_bridge.evaluation.report import write_report
    from sitl_bridge.evaluation.suite import suite_spec

    spec = dataclasses.replace(suite_spec("realistic"), scenarios=("realistic-step",), mpc_b=(12.0,), adrc_b=(12.0,),
                               grid_b=2, grid_wc=2, refine=False)  # fmt: skip
    res = run_suite(spec, LocalExecutor(1))
    doc = res.results_json()
    assert list(doc["scenarios"]["realistic-step"]) == ["mpc-b12", "adrc-b12", "adrc-rbest", "pid", "adrc-best", "ddpg-adrc"]
    osc, eff = doc["oscillation"]["realistic-step"], doc["effort"]["realistic-step"]
    # measured on the full run: the paper's fixed ADRC oscillates (3.4 deg at 7.3 Hz, 627 N/s), b 16 / w_c 6 does not (2.7 N/s)
    assert osc["adrc-b12"]["detected"] and 5.0 < osc["adrc-b12"]["frequency_hz"] < 10.0
    assert not osc["adrc-rbest"]["detected"]
    assert eff["adrc-b12"]["du_dt_rms"] > 50 * eff["adrc-rbest"]["du_dt_rms"]
    assert doc["controllers"]["adrc-rbest"] == {"name": "adrc", "b": 16.0, "wc_rad_s": 6.0}
    text = write_report(res, tmp_path).read_text()
    assert (tmp_path / "response_realistic-step.png").stat().st_size > 5000 and "](response_realistic-step.png)" in text
    assert text.startswith("# Evaluation (realistic suite)") and "| sustained oscillation | RMS du/dt (N/s) |" in text
    row = next(ln for ln in text.splitlines() if ln.startswith("| adrc-b12 |"))
    assert f"at {osc['adrc-b12']['frequency_hz']:.3g} Hz" in row and f"{eff['adrc-b12']['du_dt_rms']:.3g}" in row
    assert "against the realistic best constant (adrc-rbest)" in text
