"""The stop request: an object each process creates and hands to its loops (no shared class state)."""

from __future__ import annotations

import os
import signal
import socket

from sitl_bridge.config import load_scenario
from sitl_bridge.transport.addresses import free_udp_port
from sitl_bridge.transport.faults import FaultSpec, serve_proxy
from sitl_bridge.transport.sim_process import SimOptions, serve_sim
from sitl_bridge.transport.stop import StopRequest, install_stop_handlers


def test_a_signal_sets_the_installed_request_only() -> None:
    old = signal.getsignal(signal.SIGINT), signal.getsignal(signal.SIGTERM)
    other = StopRequest()
    try:
        stop = install_stop_handlers()
        assert not stop.requested and stop.signum is None
        os.kill(os.getpid(), signal.SIGTERM)  # the handler runs before the next bytecode
        assert stop.requested and stop.signum == signal.SIGTERM
        assert not other.requested and other.signum is None
        again = install_stop_handlers(StopRequest())  # a new run starts from a fresh request
        assert not again.requested
        os.kill(os.getpid(), signal.SIGINT)
        assert again.requested and again.signum == signal.SIGINT
    finally:
        signal.signal(signal.SIGINT, old[0])
        signal.signal(signal.SIGTERM, old[1])


def test_a_set_request_stops_the_simulator_before_it_flies() -> None:
    stop = StopRequest()
    stop.set(signal.SIGTERM)
    rep = serve_sim(load_scenario("hover"), SimOptions(url="udpin:127.0.0.1:0", startup_timeout_s=60.0), stop=stop)
    assert rep.reason == "stopped by signal" and rep.steps == 0 and not rep.error


def test_a_set_request_stops_the_proxy() -> None:
    stop = StopRequest()
    stop.set(signal.SIGINT)
    port = free_udp_port()
    stats = serve_proxy(port, free_udp_port(), FaultSpec(), FaultSpec(), stop=stop)
    assert stats.forwarded == {"up": 0, "down": 0}
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as again:
        again.bind(("127.0.0.1", port))  # the proxy closed its socket on the way out
