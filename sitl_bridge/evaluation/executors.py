"""Running many flights: in this process, on local worker processes, or on a Ray cluster.

Every executor maps :func:`sitl_bridge.evaluation.flight.fly` (or any picklable top-level
function) over tasks and yields ``(index, result)`` as flights finish, in whatever order;
callers key results by index, so the numbers never depend on the executor or the number of
workers. The tasks may be a lazy iterable: an executor takes the next one only when a worker
is free (at most :data:`IN_FLIGHT_PER_WORKER` per worker submitted ahead), so a campaign of
any size holds only the tasks being flown. A progress callback is the caller's business
(the CLI draws a bar).

``--jobs`` beyond the CPUs this process may use is capped to them, with a warning: more
workers than CPUs only share them and cost memory. Local workers die with the process that
started them (``PR_SET_PDEATHSIG`` on Linux, and a check of the parent), also after a
``kill -9`` of it; a pool left by an exception or an interrupt is terminated, not waited for.

* :class:`LocalExecutor` -- ``jobs == 1`` flies in this process; more jobs use a
  :class:`concurrent.futures.ProcessPoolExecutor` with the ``spawn`` start method (no
  forked JSBSim or thread state).
* :class:`RayExecutor` -- Ray tasks of one CPU each, on the cluster at ``address`` or on a
  local Ray instance started for the run (``jobs`` CPUs) and stopped after it. Ray is the
  optional extra ``ray`` (``pip install 'sitl-bridge[ray]'``); without it this executor is
  a clear :class:`~sitl_bridge.errors.UsageError`. A remote cluster must have the same
  ``sitl-bridge`` installed on its workers.
"""

from __future__ import annotations

import ctypes
import itertools
import logging
import multiprocessing
import os
import signal
import sys
from collections.abc import Callable, Iterable, Iterator, Sequence
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from typing import Any

from sitl_bridge.errors import UsageError

log = logging.getLogger(__name__)

EXECUTORS = ("local", "ray")
#: Tasks submitted ahead per worker (one flying, one queued: workers never wait for the parent).
IN_FLIGHT_PER_WORKER = 2
_PR_SET_PDEATHSIG = 1


def usable_cpus() -> int:
    """CPUs this process may run on (its affinity mask where the OS has one)."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except (AttributeError, OSError):
        return max(1, os.cpu_count() or 1)


def capped_jobs(jobs: int) -> int:
    """``jobs`` capped at :func:`usable_cpus`, with a warning when it was higher.

    Raises
    ------
    UsageError
        ``jobs`` < 1.
    """
    if jobs < 1:
        raise UsageError(f"--jobs must be >= 1, got {jobs}")
    cpus = usable_cpus()
    if jobs > cpus:
        log.warning("--jobs %d capped at %d: this machine lets the process use %d CPUs", jobs, cpus, cpus)
        return cpus
    return int(jobs)


def _die_with_parent(parent_pid: int) -> None:
    """Worker initializer: be killed when the parent dies (Linux), and exit if it already has."""
    if sys.platform.startswith("linux"):
        try:
            libc = ctypes.CDLL(None, use_errno=True)
            libc.prctl(_PR_SET_PDEATHSIG, signal.SIGKILL, 0, 0, 0)
        except (OSError, AttributeError):  # no prctl: the parent check below still holds at start
            pass
    # SIGINT is the parent's to handle (it stops the pool); a worker only dies with it
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    if os.getppid() != parent_pid:
        os._exit(1)


def _numbered(tasks: Iterable[Any]) -> Iterator[tuple[int, Any]]:
    return iter(enumerate(tasks))


class LocalExecutor:
    """This process (jobs == 1) or ``jobs`` spawned worker processes.

    Parameters
    ----------
    jobs : int
        Worker processes (>= 1).
    """

    name = "local"

    def __init__(self, jobs: int = 1) -> None:
        self.jobs = capped_jobs(jobs)

    def imap(self, fn: Callable[[Any], Any], tasks: Iterable[Any]) -> Iterator[tuple[int, Any]]:
        """Yield ``(index, fn(task))`` as each finishes; ``tasks`` is consumed as workers free up."""
        known = len(tasks) if isinstance(tasks, Sequence) else None
        if self.jobs == 1 or (known is not None and known <= 1):
            for i, t in enumerate(tasks):
                yield i, fn(t)
            return
        workers = self.jobs if known is None else min(self.jobs, known)
        ctx = multiprocessing.get_context("spawn")
        pool = ProcessPoolExecutor(max_workers=workers, mp_context=ctx, initializer=_die_with_parent, initargs=(os.getpid(),))
        source = _numbered(tasks)
        pending: dict[Any, int] = {}
        finished = False
        try:
            for i, t in itertools.islice(source, workers * IN_FLIGHT_PER_WORKER):
                pending[pool.submit(fn, t)] = i
            while pending:
                done, _ = wait(pending, return_when=FIRST_COMPLETED)
                for fut in done:
                    i = pending.pop(fut)
                    for j, t in itertools.islice(source, 1):
                        pending[pool.submit(fn, t)] = j
                    yield i, fut.result()
            finished = True
        finally:
            if finished:
                pool.shutdown(wait=True)
            else:
                _terminate(pool)

    def close(self) -> None:
        """Nothing to release (the pool lives for one :meth:`imap`)."""


def _terminate(pool: ProcessPoolExecutor) -> None:
    """Stop a pool now: cancel what is queued and kill its workers (an interrupt, an error)."""
    processes = list(getattr(pool, "_processes", {}).values())  # the pool's own worker table
    pool.shutdown(wait=False, cancel_futures=True)
    for p in processes:
        if p.is_alive():
            p.terminate()
    for p in processes:
        p.join(timeout=5.0)
        if p.is_alive():
            p.kill()


class RayExecutor:
    """Ray tasks of one CPU each.

    Parameters
    ----------
    jobs : int
        CPUs of the local Ray instance started when ``address`` is None (ignored on a
        cluster, which schedules on all its CPUs).
    address : str or None
        ``ray://host:10001``, ``host:6379`` or ``auto`` for an existing cluster; None starts
        a local instance for the run.

    Raises
    ------
    UsageError
        Ray is not installed, or the cluster cannot be reached.
    """

    name = "ray"

    def __init__(self, jobs: int = 1, address: str | None = None) -> None:
        try:
            import ray
        except ImportError:
            raise UsageError("--executor ray needs Ray, the optional extra 'ray': pip install 'sitl-bridge[ray]'") from None
        self._ray = ray
        self.jobs = capped_jobs(jobs) if address is None else max(1, int(jobs))
        self.address = address
        self._started = False
        self._remote: dict[Callable, Any] = {}

    def _init(self) -> None:
        ray = self._ray
        if ray.is_initialized():
            return
        os.environ.setdefault("RAY_DEDUP_LOGS", "0")
        kw: dict[str, Any] = {"log_to_driver": False, "logging_level": logging.WARNING}
        try:
            if self.address is None:
                ray.init(num_cpus=self.jobs, include_dashboard=False, **kw)
                log.info("started a local Ray instance with %d CPUs", self.jobs)
            else:
                ray.init(address=self.address, **kw)
                log.info("connected to the Ray cluster at %s", self.address)
        except (ConnectionError, RuntimeError, ValueError) as exc:
            raise UsageError(f"--executor ray: cannot start or reach Ray ({self.address or 'local'}): {exc}") from None
        self._started = True

    def imap(self, fn: Callable[[Any], Any], tasks: Iterable[Any]) -> Iterator[tuple[int, Any]]:
        """Yield ``(index, fn(task))`` as each Ray task finishes; at most a window of tasks is submitted."""
        source = _numbered(tasks)
        first = list(itertools.islice(source, 1))
        if not first:
            return
        self._init()
        ray = self._ray
        remote = self._remote.get(fn)
        if remote is None:
            remote = self._remote[fn] = ray.remote(num_cpus=1, max_retries=0)(fn)
        try:
            cpus = int(ray.cluster_resources().get("CPU", self.jobs))
        except Exception:  # noqa: BLE001 - an older or remote Ray without the call: the local count
            cpus = self.jobs
        window = max(1, cpus) * IN_FLIGHT_PER_WORKER
        refs = {remote.remote(t): i for i, t in first}
        for i, t in itertools.islice(source, window - 1):
            refs[remote.remote(t)] = i
        try:
            while refs:
                done, _ = ray.wait(list(refs), num_returns=1)
                for ref in done:
                    i = refs.pop(ref)
                    for j, t in itertools.islice(source, 1):
                        refs[remote.remote(t)] = j
                    yield i, ray.get(ref)
        finally:
            for ref in refs:
                ray.cancel(ref, force=True)

    def close(self) -> None:
        """Shut down the Ray connection (and the local instance) this executor started."""
        if self._started and self._ray.is_initialized():
            self._ray.shutdown()
        self._started = False


def make_executor(kind: str = "local", jobs: int = 1, address: str | None = None) -> LocalExecutor | RayExecutor:
    """The executor a command asks for (``local`` or ``ray``).

    Raises
    ------
    UsageError
        Unknown kind, ``--address`` without Ray, Ray missing.
    """
    if kind == "local":
        if address is not None:
            raise UsageError("--address needs --executor ray")
        return LocalExecutor(jobs)
    if kind == "ray":
        return RayExecutor(jobs, address)
    raise UsageError(f"unknown executor {kind!r} (choose from {', '.join(EXECUTORS)})")


def run_all(
    executor: LocalExecutor | RayExecutor,
    fn: Callable[[Any], Any],
    tasks: Sequence[Any],
    on_result: Callable[[int, Any], None] | None = None,
) -> list[Any]:
    """Every ``fn(task)`` in task order, calling ``on_result(index, result)`` as each finishes."""
    out: list[Any] = [None] * len(tasks)
    for i, r in executor.imap(fn, tasks):
        out[i] = r
        if on_result is not None:
            on_result(i, r)
    return out
