"""``--override FILE``: partial scenario files merged over a scenario (e.g. identify.toml)."""

from __future__ import annotations

import pytest

from sitl_bridge.cli import main
from sitl_bridge.config import ScenarioError, load_scenario


def test_override_merges_tables_and_replaces_values(tmp_path) -> None:
    over = tmp_path / "identify.toml"
    over.write_text("[controller]\nb = 14.02\n[payload]\ninertia_scale = 0.993\n")
    base = load_scenario("paper-gust")
    sc = load_scenario("paper-gust", (over,))
    assert sc.controller.b == pytest.approx(14.02) and sc.payload.inertia_scale == pytest.approx(0.993)
    # everything the override does not name is the scenario's
    assert sc.controller.wc == base.controller.wc and sc.disturbances == base.disturbances
    assert sc.payload.mass_scale == base.payload.mass_scale and sc.commands == base.commands


def test_later_override_wins(tmp_path) -> None:
    a, b = tmp_path / "a.toml", tmp_path / "b.toml"
    a.write_text("duration_s = 2.0\n[controller]\nb = 13.0\n")
    b.write_text("[controller]\nb = 15.0\n")
    sc = load_scenario("paper-step", (a, b))
    assert sc.duration_s == 2.0 and sc.controller.b == 15.0


@pytest.mark.parametrize(
    ("text", "needle"),
    [("[controller]\nbb = 1.0\n", "unknown key"), ("[controller]\nb = -3.0\n", "controller.b"), ("b = [", "invalid TOML")],
)
def test_bad_override_is_one_line_naming_it(tmp_path, text, needle) -> None:
    over = tmp_path / "bad.toml"
    over.write_text(text)
    with pytest.raises(ScenarioError) as err:
        load_scenario("paper-step", (over,))
    msg = str(err.value)
    assert needle in msg and "bad.toml" in msg and "\n" not in msg


def test_run_with_a_missing_override_exits_2(tmp_path, capsys) -> None:
    assert main(["run", "paper-step", "--override", str(tmp_path / "nope.toml"), "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err.strip()
    assert "override file not found" in err and len(err.splitlines()) == 1
