"""Lockstep MAVLink runs (real processes, real UDP) against the in-process loop."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from sitl_bridge.builders import make_controller, resolve_controller
from sitl_bridge.config import load_scenario
from sitl_bridge.loop import run_inprocess
from sitl_bridge.results import trace_difference
from sitl_bridge.transport.sim_process import SimOptions, serve_sim
from sitl_bridge.transport.sitl import run_lockstep

pytestmark = pytest.mark.slow  # real processes and sockets for seconds each: `-m "not slow"` skips them

DURATION_S = 1.5


@pytest.fixture(scope="module")
def scenario():
    return dataclasses.replace(load_scenario("paper-gust"), duration_s=DURATION_S)


@pytest.fixture(scope="module")
def reference(scenario):
    return run_inprocess(scenario, make_controller(scenario, "adrc"))


def _max_diff(a, b) -> float:
    assert len(a.trace["t_s"]) == len(b.trace["t_s"])
    return trace_difference(a.trace, b.trace)  # a NaN on one side only is inf


def test_lockstep_equals_inprocess(scenario, reference) -> None:
    res = run_lockstep(scenario, "adrc")
    assert res.transport == "mavlink-lockstep"
    assert len(res.trace["t_s"]) == scenario.n_control_steps
    assert _max_diff(reference, res) <= 1e-9
    assert res.extra["missing_controller_rows"] == 0


def test_lockstep_with_datagram_loss_and_sim_first_still_equals(scenario, reference) -> None:
    res = run_lockstep(scenario, "adrc", tx_loss=0.03, sim_first=True,
                       sim_options=SimOptions(resend_timeout_s=0.002))  # fmt: skip
    assert res.extra["lockstep"]["resends"] > 0
    assert res.extra["controller_report"]["duplicates"] > 0
    assert _max_diff(reference, res) <= 1e-9


def test_lockstep_is_independent_of_speed(scenario, reference) -> None:
    short = dataclasses.replace(scenario, duration_s=0.6)
    ref = run_inprocess(short, make_controller(short, "adrc"))
    res = run_lockstep(short, "adrc", sim_options=SimOptions(realtime=True, speed=3.0))
    assert _max_diff(ref, res) <= 1e-9
    # how fast the paced run went is wall-clock time: benchmarks/bench_pacing.py measures it


def test_stall_ends_the_run_with_a_clear_message(scenario) -> None:
    opts = SimOptions(url="udpin:127.0.0.1:0", startup_timeout_s=0.3)
    rep = serve_sim(scenario, opts)
    assert "no autopilot connected" in rep.error


def test_lockstep_with_the_shipped_policy_equals_inprocess(scenario) -> None:
    from sitl_bridge.policy import default_policy_dir

    if not default_policy_dir().is_dir():
        pytest.skip("no shipped policy")
    ref = run_inprocess(scenario, resolve_controller(scenario, "ddpg-adrc", None))
    res = run_lockstep(scenario, "ddpg-adrc")
    assert res.controller == "ddpg-adrc"
    assert np.ptp(res.trace["wc_pitch"]) > 1.0  # the policy really moves the gains
    assert _max_diff(ref, res) <= 1e-9
