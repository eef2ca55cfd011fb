"""Realistic campaigns draw payloads picked up or dropped mid-flight (issue 17), and a drawn run flies the same alone."""

from __future__ import annotations

import collections
import csv
import json

from sitl_bridge.cli import main
from sitl_bridge.config import scenario_from_dict
from sitl_bridge.evaluation.campaign import base_tables, load_campaign, run_document, sample_run
from sitl_bridge.paths import scenarios_dir

CAMPAIGNS = scenarios_dir() / "campaigns"


def test_realistic_campaigns_draw_every_event_kind():
    spec = load_campaign(CAMPAIGNS / "realistic.toml")
    kinds = collections.Counter(sample_run(spec, k)["realism.event"] for k in range(spec.runs))
    assert set(kinds) == {"none", "rotor_loss", "wind", "payload"}
    assert all(30 <= n <= 70 for n in kinds.values()), kinds  # 200 runs, four equal choices
    payload_runs = [p for p in (sample_run(spec, k) for k in range(spec.runs)) if p["realism.event"] == "payload"]
    actions = collections.Counter(p["realism.payload_action"] for p in payload_runs)
    assert set(actions) == {"pick_up", "drop"}
    assert all(0.1 <= p["realism.payload_kg"] <= 0.4 and all(abs(x) <= 0.05 for x in p["realism.payload_offset_m"])
               for p in payload_runs)  # fmt: skip


def _doc(spec, params):
    choice = spec.choices()["adrc-b12"]
    return run_document(spec, params, choice, base_tables(spec))


def test_a_drop_is_a_payload_carried_from_the_start_and_released_at_the_event():
    spec = load_campaign(CAMPAIGNS / "realistic.toml")
    drop = next(p for p in (sample_run(spec, k) for k in range(spec.runs))
                if p["realism.event"] == "payload" and p["realism.payload_action"] == "drop")  # fmt: skip
    pick = next(p for p in (sample_run(spec, k) for k in range(spec.runs))
                if p["realism.event"] == "payload" and p["realism.payload_action"] == "pick_up")  # fmt: skip
    ev_drop = scenario_from_dict(_doc(spec, drop), "drop").realism.events
    ev_pick = scenario_from_dict(_doc(spec, pick), "pick").realism.events
    assert [(e.t_s, e.mass_kg) for e in ev_drop] == [(0.0, drop["realism.payload_kg"]), (drop["realism.event_t_s"], 0.0)]
    assert [(e.t_s, e.mass_kg) for e in ev_pick] == [(pick["realism.event_t_s"], pick["realism.payload_kg"])]
    assert tuple(ev_drop[0].offset_m) == tuple(drop["realism.payload_offset_m"])


SPEC = """
name = "drop"
runs = 1
seed = 3
base = "paper-step"
duration_s = 1.5
controllers = ["adrc-b12"]
[realism]
rotor_tau_up_ms = 12.5
event = "payload"
event_t_s = 0.8
payload_action = "drop"
payload_kg = 0.4
payload_offset_m = 0.03
"""


def test_a_payload_drop_run_flown_alone_gives_the_campaign_row(tmp_path, capsys):
    spec_file = tmp_path / "drop.toml"
    spec_file.write_text(SPEC)
    out = tmp_path / "campaign"
    assert main(["campaign", str(spec_file), "--out", str(out), "--no-progress", "--no-figures"]) == 0
    with (out / "runs.csv").open() as fh:
        (row,) = list(csv.DictReader(fh))
    assert (row["event"], float(row["event_value"]), row["diverged"]) == ("payload", -0.4, "false")
    capsys.readouterr()
    assert main(["campaign", str(spec_file), "--export-run", "0", "--out", str(tmp_path / "export")]) == 0
    (exported,) = capsys.readouterr().out.split()
    assert main(["run", exported, "--out", str(tmp_path / "alone")]) in (0, 1)
    pm = json.loads((tmp_path / "alone" / "summary.json").read_text())["paper_metrics"]
    for m in ("itae", "itse", "iae"):
        assert sum(pm[a][m] for a in ("roll", "pitch", "yaw")) == float(row[m]), m


def test_the_drop_changes_the_flight(tmp_path):
    rows = {}
    for event in ("payload", "none"):
        spec_file = tmp_path / f"{event}.toml"
        spec_file.write_text(SPEC.replace('event = "payload"', f'event = "{event}"'))
        out = tmp_path / event
        assert main(["campaign", str(spec_file), "--out", str(out), "--no-progress", "--no-figures"]) == 0
        with (out / "runs.csv").open() as fh:
            (rows[event],) = list(csv.DictReader(fh))
    # 0.4 kg (29 % of the vehicle) 3 cm off centre on each axis: the attitude is disturbed from the start
    assert float(rows["payload"]["iae"]) > 1.2 * float(rows["none"]["iae"]), (rows["payload"]["iae"], rows["none"]["iae"])
