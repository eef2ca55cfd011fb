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


# ---------------------------------------------------------------- every flag with bad values (issue 10)

import os  # noqa: E402
import socket  # noqa: E402

BAD_FLAGS = [
    (["up", "paper-step", "--duration", v], "--duration") for v in ("nan", "inf", "-inf", "0", "-5", "abc", "1e999")
] + [
    (["up", "paper-step", "--speed", v], "--speed must be a") for v in ("nan", "inf", "0", "x")
] + [
    (["up", "paper-step", "--sim-port", v], "--sim-port must be a port number") for v in ("0", "70000", "-1", "abc", "1.5")
] + [
    (["up", "paper-step", "--gcs", v], "--gcs")
    for v in ("bogus", "udpout:nohost.example:14550", "udpout:127.0.0.1:99999", "udpout:127.0.0.1", "serial:/dev/ttyS0:1",
              "udpout:127.0.0.1:0", "udpout:[::1]:14550", "udpout:127.0.0.1:port")
] + [
    (["up", "paper-step", "--gcs", "udpout:10.0.0.1:14550"], "--allow-remote"),
    (["up", "paper-step", "--signing-key", "/nonexistent/key"], "--signing-key /nonexistent/key: cannot read"),
    (["up", "paper-step", "--controller", "nope"], "unknown controller"),
    (["up", "no-such-scenario"], "not a shipped scenario"),
    (["controller", "--sim", "nonsense"], "--sim 'nonsense'"),
    (["controller", "--sim", "udpout:127.0.0.1:0"], "--sim"),
    (["controller", "--gcs", "udpin:0.0.0.0:14550"], "--allow-remote"),
    (["controller", "--gcs", "tcp:"], "--gcs"),
    (["controller", "--setpoints", "other"], "--setpoints"),
    (["controller", "--loss", "1.5"], "--loss must be a number in 0..1"),
    (["controller", "--loss", "nan"], "--loss must be a number in 0..1"),
    (["controller", "--scenario", "no-such-scenario"], "not a shipped scenario"),
    (["controller", "--signing-key", "/nonexistent/key"], "--signing-key"),
    (["sim", "paper-step", "--duration", "nan"], "--duration must be a positive finite number"),
    (["sim", "paper-step", "--duration", "0"], "--duration must be a positive finite number"),
    (["sim", "paper-step", "--url", "garbage"], "--url"),
    (["sim", "paper-step", "--url", "udpin:0.0.0.0:4560"], "--allow-remote"),
    (["sim", "paper-step", "--resend-timeout", "-1"], "--resend-timeout must be a positive finite number"),
    (["sim", "paper-step", "--stall-limit", "nan"], "--stall-limit must be a positive finite number"),
    (["sim", "paper-step", "--speed", "inf"], "--speed must be a positive finite number"),
    (["sim", "paper-step", "--loss", "-0.1"], "--loss must be a number in 0..1"),
    (["run", "paper-step", "--transport", "carrier-pigeon"], "--transport"),
    (["up", "paper-step", "--no-such-flag"], "unrecognized arguments"),
]


@pytest.mark.parametrize(("argv", "needle"), BAD_FLAGS, ids=lambda x: " ".join(x) if isinstance(x, list) else None)
def test_every_flag_with_bad_values_is_one_line_exit_2(argv, needle, capsys):
    assert main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert needle in err, err
    assert len(err.splitlines()) == 1 and "Traceback" not in err


@pytest.mark.parametrize("cmd", [["run", "paper-step"], ["up", "paper-step", "--duration", "0.1"]])
def test_out_that_is_a_file_or_not_creatable_fails_before_the_run(cmd, capsys, tmp_path):
    a_file = tmp_path / "a-file"
    a_file.write_text("x")
    for out in (a_file, a_file / "below"):
        assert main([*cmd, "--out", str(out)]) == 2
        err = capsys.readouterr().err.strip()
        assert f"--out {out}" in err and len(err.splitlines()) == 1
    assert a_file.read_text() == "x"


@pytest.mark.skipif(os.geteuid() == 0, reason="root may write into a read-only folder")
def test_read_only_out_fails_before_the_run(capsys, tmp_path):
    ro = tmp_path / "ro"
    ro.mkdir()
    ro.chmod(0o555)
    assert main(["run", "paper-step", "--out", str(ro)]) == 2
    assert "not writable" in capsys.readouterr().err


def test_sim_port_in_use_is_refused_before_the_run(capsys):
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)  # as pymavlink binds: still refused
    s.bind(("127.0.0.1", 0))
    try:
        port = s.getsockname()[1]
        assert main(["up", "paper-step", "--sim-port", str(port), "--out", "/tmp/never-written-sitl"]) == 2
        err = capsys.readouterr().err.strip()
        assert f"--sim-port udpin:127.0.0.1:{port}" in err and "not available" in err
        assert main(["sim", "paper-step", "--url", f"udpin:127.0.0.1:{port}"]) == 2
        assert "not available" in capsys.readouterr().err
    finally:
        s.close()


def test_default_out_dir_stays_inside_runs_whatever_the_name():
    import dataclasses
    from pathlib import Path

    from sitl_bridge.config import load_scenario
    from sitl_bridge.output import default_out_dir

    base = load_scenario("paper-step")
    for name in ("../../etc", "/abs/path", "a/b", "..", ".", "", "-rf", "x" * 500, "ok\x00name", "..\\..\\win", "é"):
        d = default_out_dir(dataclasses.replace(base, name=name), "adrc")
        assert d.parent == Path("runs") and d.name not in ("", ".", "..") and "/" not in d.name, (name, d)
        assert not d.name.startswith((".", "-")) and len(d.name) <= 100
        assert (Path("/root") / d).resolve().parent == Path("/root/runs")
