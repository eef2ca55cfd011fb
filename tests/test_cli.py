"""Command-line edge: bad input is one line on stderr and exit status 2."""

import pytest

from sitl_bridge.cli import main


@pytest.mark.parametrize(
    ("argv", "needle"),
    [
        (["up", "paper-step", "--speed", "-1"], "--speed must be a positive finite number"),
        (["run", "no-such-scenario"], "not a shipped scenario"),
        (["run", "paper-step", "--controller", "ddpg-adrc", "--policy", "/nonexistent/policy"], "not found"),
        (["run", "paper-step", "--controller", "no-such-controller"], "unknown controller"),
    ],
)
def test_bad_input_exits_2_with_one_line(argv, needle, capsys, tmp_path):
    assert main([*argv, "--out", str(tmp_path)] if argv[0] == "run" else argv) == 2
    err = capsys.readouterr().err.strip()
    assert needle in err and len(err.splitlines()) == 1


@pytest.mark.parametrize("cmd", [["run", "paper-step", "--transport", "mavlink"], ["up", "paper-step"]])
def test_bad_controller_fails_before_any_process_starts(cmd, capsys):
    assert main([*cmd, "--controller", "ddpg-adrc", "--policy", "/nonexistent/policy"]) == 2
    assert "not found" in capsys.readouterr().err
