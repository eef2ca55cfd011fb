"""The shipped policy's claim, checked on every test run: it beats the best fixed ADRC."""

import dataclasses

import pytest

from sitl_bridge.builders import resolve_controller
from sitl_bridge.config import load_scenario
from sitl_bridge.loop import run_inprocess
from sitl_bridge.policy import default_policy_dir

pytestmark = pytest.mark.skipif(not default_policy_dir().is_dir(), reason="no shipped policy")


@pytest.mark.parametrize("name", ["paper-step", "paper-gust", "paper-sweep"])
def test_shipped_policy_beats_every_fixed_b_on_every_metric(name):
    sc = load_scenario(name)
    policy = run_inprocess(sc, resolve_controller(sc, "ddpg-adrc", None)).paper_metrics()["pitch"]
    for b in (12.0, 13.0, 14.0, 15.0):
        fixed_sc = dataclasses.replace(sc, controller=dataclasses.replace(sc.controller, b=b, wc=22.2))
        fixed = run_inprocess(fixed_sc, resolve_controller(fixed_sc, "adrc", None)).paper_metrics()["pitch"]
        assert policy.itae < fixed.itae and policy.itse < fixed.itse and policy.iae < fixed.iae, (name, b)
