"""Headroom of gain scheduling (issue 18, item 1): the validation campaign, the table's choices, real grid flights."""

from __future__ import annotations

import json
import math
import sys
from pathlib import Path

import pytest

from sitl_bridge.cli import main
from sitl_bridge.evaluation.campaign import load_campaign, sample_run
from sitl_bridge.evaluation.executors import LocalExecutor
from sitl_bridge.evaluation.headroom import condition_of, fly_grid, headroom, headroom_markdown
from sitl_bridge.evaluation.search import GridSpec

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover - Python 3.10
    import tomli as tomllib

CAMPAIGNS = Path(__file__).resolve().parents[2] / "scenarios" / "campaigns"


def test_the_validation_campaign_is_the_test_distribution_with_another_seed():
    test = tomllib.loads((CAMPAIGNS / "realistic.toml").read_text())
    val = tomllib.loads((CAMPAIGNS / "realistic-validation.toml").read_text())
    differ = {k for k in set(test) | set(val) if test.get(k) != val.get(k)}
    assert differ == {"name", "description", "runs", "seed"}
    assert val["seed"] != test["seed"] and val["runs"] >= 40
    a, b = load_campaign(CAMPAIGNS / "realistic.toml"), load_campaign(CAMPAIGNS / "realistic-validation.toml")
    assert a.dists == b.dists
    assert sample_run(a, 0)["realism.rotor_tau_up_ms"] != sample_run(b, 0)["realism.rotor_tau_up_ms"]  # other draws


def _row(k: int, p: tuple[float, float], v: float, diverged: bool = False) -> dict:
    return {"run": k, "b": p[0], "wc": p[1], "itae": v, "itse": v * v, "iae": v, "diverged": diverged, "reason": ""}


def test_single_per_condition_and_oracle_on_known_rows():
    """Two constants: A is 2x better with noise on, B 2x better with it off, C never best and
    diverges once. Per noise condition the constant is the oracle's; the single constant is one of them."""
    spec = load_campaign(CAMPAIGNS / "realistic-validation.toml")
    runs = 12
    A, B, C = (10.0, 8.0), (20.0, 8.0), (16.0, 30.0)
    done = {}
    for k in range(runs):
        on = condition_of(spec, k)["noise and estimator"] == "on"
        done[(k, A)] = _row(k, A, 100.0 if on else 200.0)
        done[(k, B)] = _row(k, B, 200.0 if on else 100.0)
        done[(k, C)] = _row(k, C, 300.0, diverged=k == 0)
    n_on = sum(condition_of(spec, k)["noise and estimator"] == "on" for k in range(runs))
    assert 0 < n_on < runs
    h = headroom(spec, done, runs, conditions=("noise and estimator",), n_boot=200)
    best = tuple(h["best"])
    assert best == (A if n_on >= runs - n_on else B)
    single, per_noise, oracle = h["table"]
    assert single["choice"] == "best single constant" and single["itae_change"] == 0.0
    assert h["per_condition"]["noise and estimator"] == {
        "off": {"b": B[0], "wc": B[1], "runs": runs - n_on, "score": pytest.approx(math.log(100.0) * 4 / 3)},
        "on": {"b": A[0], "wc": A[1], "runs": n_on, "score": pytest.approx(math.log(100.0) * 4 / 3)},
    }
    assert per_noise["median_itae"] == oracle["median_itae"] == 100.0
    assert per_noise["median_itse"] == 1e4
    assert oracle["diverged"] == 0
    assert h["oracle_picks"] == {"10/8": n_on, "20/8": runs - n_on}
    assert [p["diverged"] for p in h["points"] if (p["b"], p["wc"]) == C] == [1]
    md = headroom_markdown(h)
    assert "| oracle per run (best grid point of each run) | 100 |" in md and "on: 10 / 8" in md


def test_grid_flights_are_real_resumed_and_summarised(tmp_path):
    """Two constants on the first two validation runs (real JSBSim flights), then a resume flies nothing."""
    spec = load_campaign(CAMPAIGNS / "realistic-validation.toml")
    grid = GridSpec((12.0, 18.0), (8.0, 8.0), 2, 1, refine=False)
    rows = tmp_path / "grid-rows.jsonl"
    done = fly_grid(spec, grid, 2, LocalExecutor(1), rows)
    assert set(done) == {(k, p) for k in (0, 1) for p in ((12.0, 8.0), (18.0, 8.0))}
    lines = rows.read_text().splitlines()
    assert len(lines) == 4
    assert all(r["itae"] > 0 and r["itse"] > 0 for r in map(json.loads, lines))
    again = fly_grid(spec, grid, 2, LocalExecutor(1), rows)
    assert again == done and len(rows.read_text().splitlines()) == 4  # nothing flown again


def test_headroom_cli_errors_are_one_line(capsys):
    assert main(["headroom", "campaigns/realistic-validation.toml", "--runs", "0", "--out", "/tmp/x"]) == 2
    assert "--runs must be in 1..50" in capsys.readouterr().err
