"""Campaigns and evaluations under attack (issue 21, items 7-10, 12): lazy tasks, workers that
die with their parent, SIGTERM like Ctrl-C, --jobs capped, outputs checked before flying."""

from __future__ import annotations

import itertools
import json
import logging
import os
import resource
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from sitl_bridge.errors import UsageError
from sitl_bridge.evaluation.campaign import MAX_RUNS, ROWS_FILE, campaign_from_dict, run_campaign
from sitl_bridge.evaluation.executors import LocalExecutor, usable_cpus

ROOT = Path(__file__).resolve().parents[2]

#: Keys of 50 distinct controllers (fixed ADRC at 50 gains).
FIFTY = [f"adrc-b{12 + k // 10}-wc{20 + k % 10}" for k in range(50)]

SMALL = """
name = "small"
runs = {runs}
seed = 3
base = "paper-step"
duration_s = {duration}
controllers = ["adrc-b12", "pid"]
"""


def _cli(args: list[str], **kw) -> subprocess.Popen:
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    return subprocess.Popen(
        [sys.executable, "-m", "sitl_bridge", *args],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env=env,
        cwd=ROOT,
        start_new_session=True,
        **kw,
    )


def _children(pid: int) -> list[int]:
    """Live processes whose parent is ``pid`` (from /proc)."""
    out = []
    for entry in os.listdir("/proc"):
        if not entry.isdigit():
            continue
        try:
            with open(f"/proc/{entry}/stat") as fh:
                fields = fh.read().rsplit(")", 1)[1].split()
        except OSError:
            continue
        if int(fields[1]) == pid and fields[0] != "Z":
            out.append(int(entry))
    return out


def _alive(pid: int) -> bool:
    try:
        with open(f"/proc/{pid}/stat") as fh:
            return fh.read().rsplit(")", 1)[1].split()[0] != "Z"
    except OSError:
        return False


def _wait(cond, timeout: float) -> bool:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if cond():
            return True
        time.sleep(0.1)
    return cond()


def test_largest_campaign_starts_flying_at_once_in_bounded_memory(tmp_path) -> None:
    """MAX_RUNS runs x 50 controllers (5 million flights): the first flights come at once and
    memory stays flat; on main the task list alone reached 1.4 GB in 90 s with nothing flown."""
    spec = campaign_from_dict(
        {"name": "huge", "runs": MAX_RUNS, "seed": 1, "duration_s": 0.05, "controllers": FIFTY}, "huge.toml"
    )
    flown = []

    def progress(done: int, total: int) -> None:
        assert total == MAX_RUNS * 50
        flown.append(done)
        if done >= 3:
            raise KeyboardInterrupt

    rss0 = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
    with pytest.raises(KeyboardInterrupt):
        run_campaign(spec, tmp_path / "out", LocalExecutor(1), progress=progress)
    grown = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0 - rss0
    assert flown == [0, 1, 2, 3]
    rows = (tmp_path / "out" / ROWS_FILE).read_text().splitlines()
    assert [json.loads(r)["controller"] for r in rows] == FIFTY[:3]  # what finished is written
    assert grown < 150.0, f"peak RSS grew {grown:.0f} MB"


def test_local_executor_takes_tasks_only_as_workers_free_up() -> None:
    pulled = []

    def tasks():
        for k in itertools.count():
            pulled.append(k)
            yield -k

    ex = LocalExecutor(2)
    it = ex.imap(abs, tasks())
    first = [next(it) for _ in range(3)]
    assert {r for _, r in first} <= set(range(10))
    # at most the window ahead (2 per worker) plus one refill per result
    assert len(pulled) <= ex.jobs * 2 + len(first)
    it.close()


def test_jobs_beyond_the_cpus_are_capped_with_a_warning(caplog) -> None:
    with caplog.at_level(logging.WARNING, logger="sitl_bridge.evaluation.executors"):
        ex = LocalExecutor(10000)
    assert ex.jobs == usable_cpus()
    assert "--jobs 10000 capped at" in caplog.text


def test_huge_weights_give_finite_cumulative_weights() -> None:
    kind = {"choice": ["steps", "sweep"], "weights": [1e308, 1e308]}
    spec = campaign_from_dict({"name": "w", "runs": 1, "controllers": ["pid"], "command": {"kind": kind}})
    assert spec.dists["command.kind"].cumulative == (0.5, 1.0)


def test_zero_weights_are_refused() -> None:
    with pytest.raises(UsageError, match="positive sum"):
        kind = {"choice": ["steps"], "weights": [0.0]}
        campaign_from_dict({"name": "w", "runs": 1, "controllers": ["pid"], "command": {"kind": kind}})


def _spawned(spec: Path, out: Path, command: str = "campaign") -> tuple[subprocess.Popen, list[int]]:
    args = [command, str(spec)] if command == "campaign" else [command, "--suite", "quick"]
    proc = _cli([*args, "--jobs", "2", "--out", str(out), "--no-progress"])
    assert _wait(lambda: len(_children(proc.pid)) >= 2 or proc.poll() is not None, 60.0), "no workers started"
    assert proc.poll() is None, proc.communicate()
    return proc, _children(proc.pid)


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads /proc and relies on PR_SET_PDEATHSIG (Linux)")
def test_sigkill_of_a_campaign_kills_its_workers(tmp_path) -> None:
    spec = tmp_path / "small.toml"
    spec.write_text(SMALL.format(runs=200, duration=1.0))
    proc, kids = _spawned(spec, tmp_path / "out")
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait(timeout=10)
    assert _wait(lambda: not any(_alive(k) for k in kids), 15.0), f"orphans left: {[k for k in kids if _alive(k)]}"


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads /proc")
def test_sigterm_of_a_campaign_is_an_interrupt_that_keeps_what_finished(tmp_path) -> None:
    spec = tmp_path / "small.toml"
    spec.write_text(SMALL.format(runs=200, duration=1.0))
    out = tmp_path / "out"
    proc, kids = _spawned(spec, out)
    rows = out / ROWS_FILE
    assert _wait(lambda: rows.is_file() and len(rows.read_text().splitlines()) >= 2, 90.0), "nothing flown"
    os.kill(proc.pid, signal.SIGTERM)
    _, err = proc.communicate(timeout=30)
    assert proc.returncode == 130, err
    assert err.strip().splitlines()[-1] == "sitl-bridge: interrupted" and "Traceback" not in err
    assert _wait(lambda: not any(_alive(k) for k in kids), 15.0), f"orphans left: {[k for k in kids if _alive(k)]}"
    kept = [json.loads(line) for line in rows.read_text().splitlines()]
    assert len(kept) >= 2 and all(r["controller"] in ("adrc-b12", "pid") for r in kept)


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads /proc and relies on PR_SET_PDEATHSIG (Linux)")
def test_sigkill_of_an_evaluation_kills_its_workers(tmp_path) -> None:
    proc, kids = _spawned(Path("-"), tmp_path / "out", command="evaluate")
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait(timeout=10)
    assert _wait(lambda: not any(_alive(k) for k in kids), 15.0), f"orphans left: {[k for k in kids if _alive(k)]}"


@pytest.mark.parametrize("command", ["campaign", "evaluate"])
def test_out_naming_a_file_is_refused_before_flying(tmp_path, command) -> None:
    spec = tmp_path / "small.toml"
    spec.write_text(SMALL.format(runs=2, duration=0.2))
    taken = tmp_path / "taken"
    taken.write_text("mine\n")
    args = [command, str(spec)] if command == "campaign" else [command, "--suite", "quick"]
    proc = _cli([*args, "--out", str(taken), "--no-progress"])
    out, err = proc.communicate(timeout=120)
    assert proc.returncode == 2, err
    assert err.strip().splitlines() == [f"sitl-bridge: error: --out {taken}: exists and is not a folder"]
    assert taken.read_text() == "mine\n" and out == ""


def test_deeply_nested_campaign_file_is_one_line(tmp_path) -> None:
    spec = tmp_path / "deep.toml"
    spec.write_text("x = " + "[" * 5000 + "\n")
    proc = _cli(["campaign", str(spec), "--out", str(tmp_path / "out")])
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 2 and err.strip().splitlines() == [f"sitl-bridge: error: {spec}: invalid TOML: nested too deeply"]


def test_ray_executor_takes_tasks_only_as_workers_free_up() -> None:
    pytest.importorskip("ray")
    from sitl_bridge.evaluation.executors import IN_FLIGHT_PER_WORKER, RayExecutor

    pulled = []

    def tasks():
        for k in itertools.count():
            pulled.append(k)
            yield k

    ex = RayExecutor(1)
    try:
        it = ex.imap(json.dumps, tasks())  # any picklable Python function
        first = [next(it) for _ in range(3)]
        cpus = int(ex._ray.cluster_resources().get("CPU", 1))
        assert all(r == json.dumps(i) for i, r in first)
        assert len(pulled) <= cpus * IN_FLIGHT_PER_WORKER + len(first)
        it.close()
    finally:
        ex.close()
