"""``up`` with the pilot: three processes fly the scenario by SET_ATTITUDE_TARGET and write the run."""

from __future__ import annotations

import dataclasses
import json
import math

import numpy as np
import pytest

from sitl_bridge.config import load_scenario
from sitl_bridge.output import json_safe
from sitl_bridge.transport.addresses import free_udp_port
from sitl_bridge.transport.sitl import up

pytestmark = pytest.mark.slow  # real processes and sockets for seconds each: `-m "not slow"` skips them


def test_up_with_pilot_flies_the_profile(tmp_path) -> None:
    sc = dataclasses.replace(load_scenario("paper-step"), duration_s=3.0)
    out = tmp_path / "run"
    out.mkdir()
    stale = out / ".controller-rows-2.bin"  # left by an earlier flight killed after two restarts
    stale.write_bytes(b"SITLROWS" + bytes(100))
    res = up(sc, out, gcs_url="", pilot=True, sim_url=f"udpin:127.0.0.1:{free_udp_port()}", controller_name="adrc",
             keep_trace=True)
    assert not stale.exists() and not list(out.glob(".*"))  # no hidden record files are left
    assert res is not None and not res.diverged
    summary = json.loads((out / "summary.json").read_text())
    assert summary["transport"] == "mavlink-up" and summary["steps"] == 3000
    # the summary streamed from the row files is the one of the whole merged trace (the way before issue 22)
    whole = dataclasses.replace(res, figures=None, plot_lines=None).summary()
    for group in ("metrics", "paper_metrics", "effort"):
        for k, v in whole[group].items():
            want = v if isinstance(v, dict) else {"": v}
            got = summary[group][k] if isinstance(v, dict) else {"": summary[group][k]}
            assert got == pytest.approx(want, rel=1e-9), (group, k)
    assert summary["oscillation"] == json_safe(whole["oscillation"]) and whole["steps"] == 3000
    tr = res.trace
    late = tr["t_s"] > 2.7
    assert np.all(np.abs(np.degrees(tr["pitch_rad"][late]) - 8.0) < 0.5)  # second step (8 deg at 2 s) followed
    assert res.extra["controller_report"]["setpoints_received"] > 50
    assert math.isfinite(res.extra["lockstep"]["realtime_factor"])
    assert (out / "flight.tlog").stat().st_size > 0
