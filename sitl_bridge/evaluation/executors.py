"""Running many flights: in this process, on local worker processes, or on a Ray cluster.

Every executor maps :func:`sitl_bridge.evaluation.flight.fly` (or any picklable top-level
function) over a list of tasks and yields ``(index, result)`` as flights finish, in whatever
order; callers key results by index, so the numbers never depend on the executor or the
number of workers. A progress callback is the caller's business (the CLI draws a bar).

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

import logging
import multiprocessing
import os
from collections.abc import Callable, Iterator, Sequence
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from typing import Any

from sitl_bridge.errors import UsageError

log = logging.getLogger(__name__)

EXECUTORS = ("local", "ray")


class LocalExecutor:
    """This process (jobs == 1) or ``jobs`` spawned worker processes.

    Parameters
    ----------
    jobs : int
        Worker processes (>= 1).
    """

    name = "local"

    def __init__(self, jobs: int = 1) -> None:
        if jobs < 1:
            raise UsageError(f"--jobs must be >= 1, got {jobs}")
        self.jobs = int(jobs)

    def imap(self, fn: Callable[[Any], Any], tasks: Sequence[Any]) -> Iterator[tuple[int, Any]]:
        """Yield ``(index, fn(tasks[index]))`` as each finishes."""
        if self.jobs == 1 or len(tasks) <= 1:
            for i, t in enumerate(tasks):
                yield i, fn(t)
            return
        ctx = multiprocessing.get_context("spawn")
        with ProcessPoolExecutor(max_workers=min(self.jobs, len(tasks)), mp_context=ctx) as pool:
            pending = {pool.submit(fn, t): i for i, t in enumerate(tasks)}
            try:
                while pending:
                    done, _ = wait(pending, return_when=FIRST_COMPLETED)
                    for fut in done:
                        i = pending.pop(fut)
                        yield i, fut.result()
            finally:
                for fut in pending:
                    fut.cancel()

    def close(self) -> None:
        """Nothing to release (the pool lives for one :meth:`imap`)."""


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
        self.jobs = max(1, int(jobs))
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

    def imap(self, fn: Callable[[Any], Any], tasks: Sequence[Any]) -> Iterator[tuple[int, Any]]:
        """Yield ``(index, fn(tasks[index]))`` as each Ray task finishes."""
        if not tasks:
            return
        self._init()
        ray = self._ray
        remote = self._remote.get(fn)
        if remote is None:
            remote = self._remote[fn] = ray.remote(num_cpus=1, max_retries=0)(fn)
        refs = {remote.remote(t): i for i, t in enumerate(tasks)}
        try:
            while refs:
                done, _ = ray.wait(list(refs), num_returns=1)
                for ref in done:
                    i = refs.pop(ref)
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
