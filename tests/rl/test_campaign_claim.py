"""Issue 11: the shipped policy card's claim against the best constant ADRC on the robustness
campaign, re-checked on a CI-sized slice (the first runs of the same campaign).

The card (``card.json["campaign_claim"]``) records the full 200-run comparison and the
per-run figures of its first runs; this flies those runs again (policy and best constant),
checks the figures are reproduced, and checks that the verdict the card states follows from
its own numbers with the issue's bar (>= 5 % lower median ITSE and ITAE, CI below zero, no
more divergences, and better on paper-step/gust/sweep).
"""

from __future__ import annotations

import json

import pytest

from sitl_bridge.paths import scenarios_dir
from sitl_bridge.policy import default_policy_dir, load_card
from sitl_bridge.rl.claim import CLAIM_METRICS, MARGIN, compare_claims, fly_pair, summarise_pair

pytestmark = pytest.mark.skipif(not default_policy_dir().is_dir(), reason="no shipped policy")


def _claim() -> dict:
    card = load_card(default_policy_dir())
    assert "campaign_claim" in card, "the shipped card states no campaign claim"
    return card["campaign_claim"]


def test_card_verdict_follows_from_its_numbers():
    c = _claim()
    full = c["test"]
    bar = full["diverged_policy"] <= full["diverged_best"] and all(
        full[m]["change"] <= -MARGIN and full[m]["ci_high"] < 0.0 for m in CLAIM_METRICS
    )
    assert full["beats"] == bar
    paper = c["paper"]
    paper_bar = all(paper[s]["policy"][m] < paper[s]["best"][m] for s in paper for m in ("itae", "itse", "iae"))
    assert c["paper_beats"] == paper_bar
    assert c["beats_best_constant"] == (bar and paper_bar)


def test_slice_of_the_campaign_reproduces_the_card():
    c = _claim()
    sl = c["slice"]
    got = fly_pair(scenarios_dir() / c["campaign"], default_policy_dir(), tuple(c["best"]), sl["runs"])
    for who in ("policy", "best"):
        for g, want in zip(got[who], sl["per_run"][who]):
            assert g["diverged"] == want["diverged"]
            for m in ("itae", "itse", "iae"):
                assert g[m] == pytest.approx(want[m], rel=1e-6, abs=1e-9)  # BLAS rounding may differ by machine
    s = summarise_pair(got, n_boot=500)
    assert s["beats"] == sl["beats"]
    for m in CLAIM_METRICS:
        assert s[m]["change"] == pytest.approx(sl[m]["change"], rel=1e-5, abs=1e-7)


def test_compare_claims_names_what_differs():
    card = {"campaign": "a.toml", "best": [18.0, 45.0], "test": {"runs": 2, "itae": {"change": 0.1}, "beats": False}}
    same = {"campaign": "/abs/a.toml", "best": [18.0, 45.0], "test": {"runs": 2, "itae": {"change": 0.1 + 1e-12}, "beats": False}}
    assert compare_claims(same, card) == []
    other = {"best": [18.0, 40.0], "test": {"runs": 2, "itae": {"change": 0.2}, "beats": True}, "extra": 1}
    assert compare_claims(other, card) == [
        "best[1]: got 40.0, card 45.0",
        "test.beats: got True, card False",
        "test.itae.change: got 0.2, card 0.1",
    ]


@pytest.mark.slow
def test_card_command_writes_the_claim_of_the_first_runs(tmp_path, capsys):
    from sitl_bridge.cli import main

    c = _claim()
    out = tmp_path / "claim.json"
    assert main(["card", "--runs", "2", "--slice", "2", "--out", str(out)]) == 0
    assert "median change" in capsys.readouterr().out
    got = json.loads(out.read_text())
    assert got["best"] == c["best"] and got["campaign"] == c["campaign"] and got["test"]["runs"] == 2
    for who in ("policy", "best"):  # the first runs are the card's slice's first runs
        for g, want in zip(got["slice"]["per_run"][who], c["slice"]["per_run"][who][:2]):
            for m in ("itae", "itse", "iae"):
                assert g[m] == pytest.approx(want[m], rel=1e-6, abs=1e-9)
    for s, figures in c["paper"].items():  # the paper scenarios against the same constant
        for who in ("policy", "best"):
            for m in ("itae", "itse", "iae"):
                assert got["paper"][s][who][m] == pytest.approx(figures[who][m], rel=1e-6)
    assert got["paper_beats"] == c["paper_beats"]
    assert main(["card", "--runs", "2", "--check"]) == 2  # --check needs the card's run count
    assert "--check needs the card's 200 runs" in capsys.readouterr().err


@pytest.mark.parametrize(
    ("argv", "needle"),
    [
        (["--runs", "0"], "--runs must be in 1..100000"),
        (["--runs", "2", "--slice", "3"], "--slice in 0..runs, got 2 and 3"),
        (["--jobs", "0"], "--jobs must be >= 1"),
        (["--policy", "no-such-policy"], "no-such-policy not found"),
        (["--campaign", "nowhere.toml"], "nowhere.toml: cannot read campaign file"),
    ],
)
def test_card_command_bad_input_is_one_line_exit_2(argv, needle, capsys, tmp_path):
    from sitl_bridge.cli import main

    assert main(["card", *argv]) == 2
    err = capsys.readouterr().err
    assert needle in err and len(err.strip().splitlines()) == 1, err


@pytest.mark.parametrize(
    ("argv", "needle"),
    [
        (["--runs", "0"], "--runs must be in 1..100"),
        (["--grid", "0", "3"], "--grid must be two counts in 1..50"),
        (["--b-bounds", "20", "12"], "--b-bounds must satisfy 0 < low <= high"),
        (["--jobs", "0"], "--jobs must be >= 1"),
    ],
)
def test_best_constant_bad_input_is_one_line_exit_2(argv, needle, capsys):
    from sitl_bridge.cli import main

    assert main(["best-constant", "campaigns/validation.toml", *argv]) == 2
    err = capsys.readouterr().err
    assert needle in err and len(err.strip().splitlines()) == 1, err


def test_best_constant_ranks_the_grid_by_the_campaign_score(tmp_path, capsys):
    from sitl_bridge.cli import main

    out = tmp_path / "search.json"
    argv = ["best-constant", "campaigns/validation.toml", "--runs", "1", "--grid", "1", "2", "--no-refine"]
    assert main([*argv, "--out", str(out)]) == 0
    doc = json.loads(out.read_text())
    pts = doc["points"]
    assert [(p["b"], p["wc"]) for p in pts] == [(16.0, 45.0), (16.0, 20.0)]  # middle b, both ends of w_c
    assert pts[0]["score"] < pts[1]["score"] and doc["best"] == [16.0, 45.0] and doc["runs"] == 1
    assert "b = 16, w_c = 45 rad/s" in capsys.readouterr().out
