"""Lossy simulator link (issue 10): a real proxy process drops, duplicates and reorders datagrams."""

from __future__ import annotations

import dataclasses
import sys
from pathlib import Path

import numpy as np
import pytest

from sitl_bridge.builders import make_controller
from sitl_bridge.config import load_scenario
from sitl_bridge.core.types import AXES
from sitl_bridge.loop import run_inprocess
from sitl_bridge.results import trace_difference
from sitl_bridge.transport.faults import FaultSpec
from sitl_bridge.transport.sim_process import SimOptions
from sitl_bridge.transport.sitl import run_lockstep

sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "benchmarks"))
from bench_lossy import settled_error_deg  # noqa: E402

pytestmark = pytest.mark.slow  # real processes and sockets for seconds each: `-m "not slow"` skips them

LOSSY = FaultSpec(drop=0.10, duplicate=0.02, reorder=0.02)


def test_lockstep_at_10_percent_loss_both_ways_equals_the_loss_free_run() -> None:
    sc = dataclasses.replace(load_scenario("paper-gust"), duration_s=1.5)
    ref = run_inprocess(sc, make_controller(sc, "adrc"))
    res = run_lockstep(sc, "adrc", faults=(LOSSY, LOSSY, 5), sim_options=SimOptions(resend_timeout_s=0.003))
    assert len(res.trace["t_s"]) == len(ref.trace["t_s"])
    assert trace_difference(ref.trace, res.trace) == 0.0
    assert res.extra["lockstep"]["resends"] > 50 and res.extra["controller_report"]["duplicates"] > 10
    assert res.extra["missing_controller_rows"] == 0


@pytest.mark.parametrize(("name", "duration_s"), [("paper-step", 3.0), ("hover", 2.0)])
def test_real_time_at_10_percent_loss_holds_the_attitude_within_2_deg(name, duration_s) -> None:
    sc = dataclasses.replace(load_scenario(name), duration_s=duration_s)
    res = run_lockstep(sc, "adrc", faults=(LOSSY, LOSSY, 5), sim_options=SimOptions(realtime=True, lockstep=False))
    assert len(res.trace["t_s"]) == sc.n_control_steps and not res.diverged
    ref = run_inprocess(sc, make_controller(sc, "adrc"))
    for a in AXES:  # a lost state has no controller row: its command is the scenario's
        cmd = res.trace[f"{a}_cmd_rad"]
        cmd[np.isnan(cmd)] = ref.trace[f"{a}_cmd_rad"][np.isnan(cmd)]
    assert res.extra["lockstep"]["late_answers"] > 0.05 * sc.n_control_steps  # the loss really bit
    assert settled_error_deg(res) < 2.0
