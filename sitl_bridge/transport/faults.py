"""A lossy link for tests and measurements: a loopback UDP proxy that drops, duplicates, reorders and delays.

:class:`LossyProxy` sits between the autopilot and the simulator: the autopilot sends to the
proxy's ``front`` port as if it were the simulator, the proxy forwards to the simulator from
its own ``back`` socket and carries the answers back. Each direction has its own
:class:`FaultSpec` (probabilities per datagram, seeded), so a run is repeatable.

Run it in its own process with :func:`serve_proxy` (``fly`` does, when a
:class:`~sitl_bridge.transport.launch.FlightPlan` has ``proxy``), or from the shell::

    python -m sitl_bridge.transport.faults --front 4561 --back 4560 --drop 0.1
"""

from __future__ import annotations

import argparse
import heapq
import logging
import random
import select
import socket
import time
from dataclasses import dataclass, field

from sitl_bridge.transport.stop import StopRequest, install_stop_handlers

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class FaultSpec:
    """Faults of one direction, per datagram.

    Attributes
    ----------
    drop : float
        Probability of dropping it.
    duplicate : float
        Probability of sending it twice.
    reorder : float
        Probability of holding it back by ``reorder_delay_s`` (later datagrams overtake it).
    delay_s : float
        Fixed delay of every datagram, s.
    jitter_s : float
        Uniform random extra delay 0..jitter_s, s.
    reorder_delay_s : float
        Hold-back of a reordered datagram, s.
    """

    drop: float = 0.0
    duplicate: float = 0.0
    reorder: float = 0.0
    delay_s: float = 0.0
    jitter_s: float = 0.0
    reorder_delay_s: float = 0.002

    def __post_init__(self) -> None:
        for name in ("drop", "duplicate", "reorder"):
            v = getattr(self, name)
            if not 0.0 <= v < 1.0:
                raise ValueError(f"{name} must be in 0..1, got {v!r}")
        for name in ("delay_s", "jitter_s", "reorder_delay_s"):
            v = getattr(self, name)
            if not 0.0 <= v < 10.0:
                raise ValueError(f"{name} must be in 0..10 s, got {v!r}")

    @property
    def idle(self) -> bool:
        """No fault at all."""
        return not (self.drop or self.duplicate or self.reorder or self.delay_s or self.jitter_s)


@dataclass
class ProxyStats:
    """What the proxy did, per direction (``up``: autopilot -> simulator, ``down``: back)."""

    forwarded: dict[str, int] = field(default_factory=lambda: {"up": 0, "down": 0})
    dropped: dict[str, int] = field(default_factory=lambda: {"up": 0, "down": 0})
    duplicated: dict[str, int] = field(default_factory=lambda: {"up": 0, "down": 0})
    reordered: dict[str, int] = field(default_factory=lambda: {"up": 0, "down": 0})


class LossyProxy:
    """The proxy's sockets and its fault schedule.

    Parameters
    ----------
    front_port : int
        Where the autopilot sends (127.0.0.1; 0 picks a free port, see :attr:`front_port`).
    back_port : int
        The simulator's port (127.0.0.1).
    up, down : FaultSpec
        Faults towards the simulator and towards the autopilot.
    seed : int
    """

    def __init__(self, front_port: int, back_port: int, up: FaultSpec, down: FaultSpec, seed: int = 0) -> None:
        self.front = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.front.bind(("127.0.0.1", front_port))
        self.front.setblocking(False)
        self.back = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.back.bind(("127.0.0.1", 0))
        self.back.connect(("127.0.0.1", back_port))
        self.back.setblocking(False)
        self.front_port = self.front.getsockname()[1]
        self.specs = {"up": up, "down": down}
        self.rng = random.Random(seed)
        self.client: tuple[str, int] | None = None
        self.stats = ProxyStats()
        self._queue: list[tuple[float, int, str, bytes]] = []
        self._n = 0

    def _schedule(self, direction: str, data: bytes, now: float) -> None:
        spec = self.specs[direction]
        rng = self.rng
        if spec.drop and rng.random() < spec.drop:
            self.stats.dropped[direction] += 1
            return
        copies = 2 if spec.duplicate and rng.random() < spec.duplicate else 1
        if copies == 2:
            self.stats.duplicated[direction] += 1
        for _ in range(copies):
            delay = spec.delay_s + (rng.random() * spec.jitter_s if spec.jitter_s else 0.0)
            if spec.reorder and rng.random() < spec.reorder:
                delay += spec.reorder_delay_s
                self.stats.reordered[direction] += 1
            if delay <= 0.0 and not self._queue:
                self._send(direction, data)
            else:
                self._n += 1
                heapq.heappush(self._queue, (now + delay, self._n, direction, data))

    def _send(self, direction: str, data: bytes) -> None:
        try:
            if direction == "up":
                self.back.send(data)
            elif self.client is not None:
                self.front.sendto(data, self.client)
            self.stats.forwarded[direction] += 1
        except OSError:
            pass  # the peer is not there (yet): as a lossy link would

    def step(self, timeout_s: float) -> None:
        """Forward what is due, then wait up to ``timeout_s`` for datagrams and schedule them."""
        now = time.perf_counter()
        q = self._queue
        while q and q[0][0] <= now:
            _, _, direction, data = heapq.heappop(q)
            self._send(direction, data)
        if q:
            timeout_s = min(timeout_s, max(0.0, q[0][0] - now))
        try:
            ready = select.select([self.front, self.back], [], [], timeout_s)[0]
        except InterruptedError:
            return
        now = time.perf_counter()
        for sock in ready:
            for _ in range(256):
                try:
                    data, addr = sock.recvfrom(65535)
                except (BlockingIOError, ConnectionRefusedError):
                    break
                except OSError:
                    break
                if sock is self.front:
                    self.client = addr
                    self._schedule("up", data, now)
                else:
                    self._schedule("down", data, now)

    def close(self) -> None:
        """Close both sockets."""
        self.front.close()
        self.back.close()


def serve_proxy(
    front_port: int, back_port: int, up: FaultSpec, down: FaultSpec, seed: int = 0, stop: StopRequest | None = None
) -> ProxyStats:
    """Run a :class:`LossyProxy` until ``stop`` is set (SIGINT/SIGTERM, :mod:`sitl_bridge.transport.stop`)."""
    stop = StopRequest() if stop is None else stop
    proxy = LossyProxy(front_port, back_port, up, down, seed)
    try:
        while not stop.requested:
            proxy.step(0.05)
    finally:
        proxy.close()
        log.info("proxy: %s", proxy.stats)
    return proxy.stats


def main(argv: list[str] | None = None) -> int:
    """``python -m sitl_bridge.transport.faults``: a lossy proxy from the shell."""
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--front", type=int, required=True, help="port the autopilot sends to")
    p.add_argument("--back", type=int, required=True, help="the simulator's port")
    for name in ("drop", "duplicate", "reorder"):
        p.add_argument(f"--{name}", type=float, default=0.0, help=f"{name} probability, both ways")
    p.add_argument("--delay", type=float, default=0.0, help="fixed delay, s")
    p.add_argument("--jitter", type=float, default=0.0, help="random extra delay 0..jitter, s")
    p.add_argument("--seed", type=int, default=0)
    a = p.parse_args(argv)
    spec = FaultSpec(a.drop, a.duplicate, a.reorder, a.delay, a.jitter)
    logging.basicConfig(level=logging.INFO)
    serve_proxy(a.front, a.back, spec, spec, a.seed, stop=install_stop_handlers())
    return 0


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())
