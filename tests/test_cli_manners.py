"""What a new user trips over on the command line (issue 22): --version, help texts, a closed
pipe, paths inside files relative to the file."""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
from pathlib import Path

import pytest

from sitl_bridge import __version__
from sitl_bridge.cli import build_parser, main

REPO = Path(__file__).resolve().parents[1]


def _env() -> dict[str, str]:
    return dict(os.environ, PYTHONPATH=str(REPO) + os.pathsep + os.environ.get("PYTHONPATH", ""))


def test_version(capsys) -> None:
    with pytest.raises(SystemExit) as exc:
        main(["--version"])
    assert exc.value.code == 0
    assert capsys.readouterr().out.strip() == f"sitl-bridge {__version__}"


def _actions(parser: argparse.ArgumentParser, path: tuple[str, ...] = ("sitl-bridge",)):
    for a in parser._actions:
        if isinstance(a, argparse._SubParsersAction):
            for name, sub in a.choices.items():
                yield from _actions(sub, (*path, name))
        else:
            yield path, a


def test_every_option_and_argument_has_a_help_text() -> None:
    missing = [f"{' '.join(p)} {a.option_strings or a.dest}" for p, a in _actions(build_parser()) if not a.help]
    assert not missing, missing


def test_descriptions_are_plain_text() -> None:
    parser = build_parser()
    texts = [parser.description or ""]
    texts += [str(a.help) for _, a in _actions(parser)]
    sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    texts += [str(s.description or "") for s in sub.choices.values()]
    texts += [str(c.help) for c in sub._choices_actions]
    assert not [t for t in texts if "``" in t or ":func:" in t or ":class:" in t]


def test_closed_stdout_is_no_traceback(tmp_path) -> None:
    """`sitl-bridge run ... | head`: the reader is gone before the table is printed."""
    r, w = os.pipe()
    os.close(r)  # nobody will ever read: the first write gets EPIPE
    try:
        proc = subprocess.run([sys.executable, "-m", "sitl_bridge", "run", "hover", "--controller", "adrc", "--out",
                               str(tmp_path)], stdout=w, stderr=subprocess.PIPE, text=True, env=_env(), timeout=300)  # fmt: skip
    finally:
        os.close(w)
    assert "Traceback" not in proc.stderr and "BrokenPipe" not in proc.stderr, proc.stderr
    assert proc.returncode == 141
    assert (tmp_path / "summary.json").is_file() and (tmp_path / "trace.csv").is_file()  # written before the print


def test_train_config_paths_are_relative_to_the_file(tmp_path) -> None:
    """An absolute --config from another folder finds the campaign named inside it."""
    config = REPO / "scenarios" / "training" / "campaign-extended.toml"
    code = (
        "import sys; from pathlib import Path\n"
        "from sitl_bridge.rl.train_config import load_train_config\n"
        "from sitl_bridge.rl.env import QuadAttitudeEnv\n"
        f"cfg = load_train_config({str(config)!r})\n"
        "p = Path(cfg.env.campaign); assert p.is_absolute() and p.is_file(), p\n"
        "env = QuadAttitudeEnv(cfg.env); env.reset(seed=0); print(p.name)\n"
    )
    proc = subprocess.run([sys.executable, "-c", code], cwd=tmp_path, capture_output=True, text=True, env=_env(), timeout=300)
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.strip() == "training.toml"


def test_campaign_base_path_is_relative_to_the_campaign_file(tmp_path) -> None:
    from sitl_bridge.evaluation.campaign import load_campaign

    folder = tmp_path / "mine"
    folder.mkdir()
    (folder / "base.toml").write_text((REPO / "scenarios" / "hover.toml").read_text())
    spec = (REPO / "scenarios" / "campaigns" / "validation.toml").read_text()
    lines = ['base = "base.toml"' if line.startswith("base =") else line for line in spec.splitlines()]
    (folder / "c.toml").write_text("\n".join(lines) + "\n")
    assert Path(load_campaign(folder / "c.toml").base) == (folder / "base.toml").resolve()


def test_trace_hz_writes_every_nth_step_and_the_summary_uses_all(tmp_path) -> None:
    full, thin = tmp_path / "full", tmp_path / "thin"
    assert main(["run", "paper-step", "--controller", "adrc", "--out", str(full)]) == 0
    assert main(["run", "paper-step", "--controller", "adrc", "--out", str(thin), "--trace-hz", "50"]) == 0
    import json

    from sitl_bridge.output import read_trace_csv

    a, b = read_trace_csv(full / "trace.csv"), read_trace_csv(thin / "trace.csv")
    assert len(b["t_s"]) == len(a["t_s"]) // 20
    assert (b["pitch_rad"] == a["pitch_rad"][::20]).all()  # the same steps, not an average
    sa, sb = json.loads((full / "summary.json").read_text()), json.loads((thin / "summary.json").read_text())
    assert sb["metrics"] == sa["metrics"] and sb["steps"] == sa["steps"] and sb["trace_rate_hz"] == 50.0
    assert "trace_rate_hz" not in sa


@pytest.mark.parametrize("hz", ["300", "2000"])
def test_trace_hz_must_divide_the_control_rate(hz, capsys, tmp_path) -> None:
    assert main(["run", "paper-step", "--out", str(tmp_path), "--trace-hz", hz]) == 2
    assert "--trace-hz" in capsys.readouterr().err
