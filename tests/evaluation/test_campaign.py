"""Campaigns: seeded runs, identical rows on both executors, resume, export, one-line errors."""

from __future__ import annotations

import csv
import json
import sys

import pytest

from sitl_bridge.cli import main
from sitl_bridge.errors import UsageError
from sitl_bridge.evaluation.campaign import ROWS_FILE, load_campaign, run_campaign, sample_run
from sitl_bridge.evaluation.executors import LocalExecutor, make_executor
from sitl_bridge.evaluation.stats import bootstrap_mean_ci, paired

SPEC = """
name = "ci"
runs = 3
seed = 7
base = "paper-step"
duration_s = 1.2
controllers = ["adrc-b12", "adrc-best", "mpc-b12", "ddpg-adrc"]
reference = "adrc-b12"
bootstrap = 200
[adrc_best]
b = 15.0
wc = 45.0
[payload]
mass_scale = { uniform = [0.7, 1.6] }
inertia_scale = { uniform = [0.7, 1.6] }
cg_offset_m = { uniform = [-0.01, 0.01] }
[gust]
torque_nm = { uniform = [0.1, 0.75] }
sign = { choice = [-1.0, 1.0] }
axis = { choice = ["roll", "pitch", "yaw"] }
shape = { choice = ["step", "one-minus-cosine"] }
start_s = { uniform = [0.2, 0.6] }
length_s = 0.3
[wind]
speed_m_s = { uniform = [0.0, 5.0] }
from_deg = { uniform = [0.0, 360.0] }
turbulence = { choice = ["none", "light"] }
[command]
axis = { choice = ["roll", "pitch"] }
kind = { choice = ["steps", "sweep"], weights = [0.6, 0.4] }
step_deg = { uniform = [-15.0, 15.0] }
second_step_s = 0.7
"""


@pytest.fixture(scope="module")
def spec_file(tmp_path_factory):
    p = tmp_path_factory.mktemp("spec") / "ci.toml"
    p.write_text(SPEC)
    return p


@pytest.fixture(scope="module")
def local_run(spec_file, tmp_path_factory):
    out = tmp_path_factory.mktemp("local")
    assert main(["campaign", str(spec_file), "--jobs", "2", "--out", str(out), "--no-progress"]) == 0
    return out


def _rows(path):
    with path.open() as fh:
        return list(csv.DictReader(fh))


@pytest.mark.slow
def test_runs_csv_one_row_per_run_and_controller(local_run):
    rows = _rows(local_run / "runs.csv")
    assert [(r["run"], r["controller"]) for r in rows] == [
        (str(k), c) for k in range(3) for c in ("adrc-b12", "adrc-best", "mpc-b12", "ddpg-adrc")
    ]
    assert all(r["diverged"] in ("true", "false") and float(r["itae"]) > 0 for r in rows)
    st = json.loads((local_run / "stats.json").read_text())
    assert st["per_controller"]["mpc-b12"]["runs"] == 3 and set(st["paired"]) == {"adrc-best", "mpc-b12", "ddpg-adrc"}
    for f in ("summary.md", "metrics.png", "divergence_payload.png", "divergence_gust.png"):
        assert (local_run / f).is_file()


@pytest.mark.slow
def test_ray_executor_gives_identical_rows(spec_file, local_run, tmp_path):
    pytest.importorskip("ray")
    out = tmp_path / "ray"
    assert main(["campaign", str(spec_file), "--executor", "ray", "--jobs", "2", "--out", str(out), "--no-progress"]) == 0
    assert (out / "runs.csv").read_text() == (local_run / "runs.csv").read_text()


@pytest.mark.slow
def test_resume_flies_only_what_is_missing(spec_file, local_run, tmp_path):
    spec = load_campaign(spec_file)
    out = tmp_path / "resume"
    first = run_campaign(spec, out, runs=1)
    assert first.flown == 4
    lines = (out / ROWS_FILE).read_text().splitlines()
    (out / ROWS_FILE).write_text("\n".join(lines[:3]) + "\n" + lines[3][:20])  # interrupted mid-line
    again = run_campaign(spec, out, LocalExecutor(1), runs=3)
    assert (again.resumed, again.flown) == (3, 9)
    assert (out / "runs.csv").read_text() == (local_run / "runs.csv").read_text()
    changed = tmp_path / "other.toml"
    changed.write_text(SPEC.replace("seed = 7", "seed = 8"))
    with pytest.raises(UsageError, match="holds another campaign"):
        run_campaign(load_campaign(changed), out, runs=1)


@pytest.mark.slow
def test_exported_run_flown_alone_gives_the_same_metrics(spec_file, local_run, tmp_path, capsys):
    assert main(["campaign", str(spec_file), "--export-run", "2", "--out", str(tmp_path)]) == 0
    files = capsys.readouterr().out.split()
    assert [f.rsplit("/", 1)[-1] for f in files] == ["adrc-b12.toml", "adrc-best.toml", "mpc-b12.toml", "ddpg-adrc.toml"]
    rows = {r["controller"]: r for r in _rows(local_run / "runs.csv") if r["run"] == "2"}
    for f in (files[1], files[3]):  # a fixed-gain ADRC (the trap: run's default picks ddpg-adrc) and the policy
        key = f.rsplit("/", 1)[-1][:-5]
        name = "adrc" if key.startswith("adrc") else key
        out = tmp_path / key
        assert main(["run", f, "--controller", name, "--out", str(out)]) in (0, 1)
        summary = json.loads((out / "summary.json").read_text())
        pm = summary["paper_metrics"]
        for m in ("itae", "itse", "iae"):
            assert sum(pm[a][m] for a in ("roll", "pitch", "yaw")) == float(rows[key][m]), (key, m)
        assert pm["reward"] == float(rows[key]["reward"])


def test_runs_are_seeded_by_index_only(spec_file):
    spec = load_campaign(spec_file)
    assert sample_run(spec, 2) == sample_run(spec, 2)
    assert sample_run(spec, 1) != sample_run(spec, 2)
    p = sample_run(spec, 0)
    assert 0.7 <= p["payload.mass_scale"] <= 1.6 and p["gust.axis"] in ("roll", "pitch", "yaw")


H = 'runs = 3\nname = "x"\ncontrollers = ["pid"]\n'
BAD = [
    (H + "bogus = 1\n", "bogus: unknown key"),
    ('runs = 3\nname = "x"\ncontrollers = ["lqr"]\n', "controllers: unknown controller key 'lqr'"),
    ('runs = 3\nname = "x"\ncontrollers = ["adrc-best"]\n', "give [adrc_best] b and wc"),
    (H + "[payload]\nmass_scale = { uniform = [0.7] }\n", "payload.mass_scale: uniform"),
    (H + "[payload]\nmass_scale = { normal = 1 }\n", "mass_scale: a distribution"),
    (H + "[payload]\nmass_scale = 9.0\n", "payload.mass_scale: 9 is outside"),
    (H + '[gust]\naxis = { choice = ["up"] }\n', "gust.axis: 'up' is not one of"),
    ('runs = 0\nname = "x"\ncontrollers = ["pid"]\n', "runs: must be in"),
    (H + 'base = "nowhere"\n', "base: nowhere: not a file"),
    (H + 'reference = "mpc-b12"\n', "reference: must be one of controllers"),
    ("runs = = 3\n", "invalid TOML"),
]


@pytest.mark.parametrize(("text", "message"), BAD, ids=[m for _, m in BAD])
def test_bad_campaign_file_is_one_line_exit_2(tmp_path, capsys, text, message):
    p = tmp_path / "bad.toml"
    p.write_text(text)
    assert main(["campaign", str(p), "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and str(p) in err and message in err, err
    assert not (tmp_path / "o").exists()


def test_missing_campaign_file(tmp_path, capsys):
    assert main(["campaign", str(tmp_path / "nope.toml")]) == 2
    assert "cannot read campaign file" in capsys.readouterr().err


def test_ray_missing_is_a_clear_error(monkeypatch):
    monkeypatch.setitem(sys.modules, "ray", None)
    with pytest.raises(UsageError, match=r"pip install 'sitl-bridge\[ray\]'"):
        make_executor("ray", 2)


def test_paired_differences_and_interval():
    rows = []
    for k in range(40):
        rows.append({"run": k, "controller": "ref", "itae": 10.0 + k % 3, "diverged": False})
        rows.append({"run": k, "controller": "new", "itae": 9.0 + k % 3, "diverged": k == 0})
    p = paired(rows, ["ref", "new"], "ref", ["itae"], 0.95, 500, 0)["new"]
    assert p["pairs"] == 39 and p["only_this_diverged"] == 1
    assert p["itae"]["mean_diff"] == pytest.approx(-1.0) and p["itae"]["ci_low"] == pytest.approx(-1.0)
    assert p["itae"]["better_fraction"] == 1.0
    lo, hi = bootstrap_mean_ci(__import__("numpy").arange(100.0), 0.95, 1000, 1)
    assert 40 < lo < 49.5 < hi < 59
