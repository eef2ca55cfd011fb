"""A process's stop request: one object, created by whoever starts the loop and passed in.

SIGINT and SIGTERM (:func:`install_stop_handlers`) and the death of the parent process
(:func:`watch_parent`) set a :class:`StopRequest`; every loop (simulator, autopilot, pilot,
proxy and the launcher's own wait) is handed the object and looks at it. Nothing raises out
of a signal handler, so shutdown itself is never interrupted. A loop given no request runs
until its own end.
"""

from __future__ import annotations

import logging
import os
import signal
import threading
import time
from typing import Any

log = logging.getLogger(__name__)

#: Children check that their parent is alive this often, s.
PARENT_POLL_S = 0.1


class StopRequest:
    """Whether the process was asked to stop, and by which signal.

    Attributes
    ----------
    requested : bool
        Set once a stop was asked for; never cleared (make a new request for a new run).
    signum : int or None
        The signal that asked (``SIGHUP`` for a dead parent), None while not requested.
    """

    __slots__ = ("requested", "signum")

    def __init__(self) -> None:
        self.requested = False
        self.signum: int | None = None

    def set(self, signum: int) -> None:
        """Ask the loops to stop, because of signal ``signum``."""
        self.signum = signum
        self.requested = True

    def __repr__(self) -> str:
        return f"StopRequest(requested={self.requested}, signum={self.signum})"


def install_stop_handlers(stop: StopRequest | None = None) -> StopRequest:
    """Make SIGINT and SIGTERM set ``stop`` (a new request if None) instead of raising; returns it."""
    request = StopRequest() if stop is None else stop

    def handler(signum: int, frame: Any) -> None:
        request.set(signum)

    signal.signal(signal.SIGTERM, handler)
    signal.signal(signal.SIGINT, handler)
    return request


def watch_parent(stop: StopRequest, poll_s: float = PARENT_POLL_S) -> threading.Thread:
    """Set ``stop`` (as SIGTERM would) when this process's parent dies; returns the watching thread.

    A daemon thread compares ``os.getppid()`` with the parent at start every ``poll_s``
    seconds: an orphan is re-parented (to init or a subreaper), so a change means the parent
    is gone.
    """
    parent = os.getppid()

    def watch() -> None:
        while not stop.requested:
            if os.getppid() != parent:
                log.warning("parent process %d died: stopping", parent)
                stop.set(signal.SIGHUP)
                return
            time.sleep(poll_s)

    thread = threading.Thread(target=watch, name="watch-parent", daemon=True)
    thread.start()
    return thread
