"""The evaluation report's wording (issue 22): no percent across a change of sign, trends said with their direction."""

from __future__ import annotations

import numpy as np
import pytest

from sitl_bridge.evaluation.report import _diff, _td_alone, _trend


def test_no_percent_difference_across_a_change_of_sign() -> None:
    assert _diff(8477.0, -19203.0) == "sign differs"  # the sweep's reward: ours positive, the paper's negative
    assert _diff(-8477.0, 19203.0) == "sign differs"
    assert _diff(9.027, 9.4512) == "-4 %"
    assert _diff(-100.0, -50.0) == "-100 %"  # same sign: (ours - paper) / |paper|


def test_trend_says_the_direction() -> None:
    assert _trend([5.39, 5.26, 5.15, 5.05]) == "falls steadily"
    assert _trend([9.50, 13.05, 10.63, 14.05]) == "non-monotonic"
    assert _trend([1.0, 2.0]) == "rises steadily"


def test_td_alone_is_the_reference_filter_lag() -> None:
    """A held command gives a TD error that ends; its IAE is the filter's 2 / w_n lag times the step."""
    t = np.arange(5000) * 1e-3
    r = np.full_like(t, 0.1)
    m = _td_alone({"t_s": t, "pitch_cmd_rad": r})
    # critically damped, w_n = 20: integral of the error of a unit step is 2 / w_n = 0.1 s
    assert m["iae"] == pytest.approx(0.1 * 0.1 * 1000, rel=0.02)
