"""Recorded flights: import PX4 ULog, ArduPilot DataFlash, MAVLink tlog and Betaflight blackbox
files into one :class:`FlightLog`, find in-air segments, summarise, measure recorded tracking,
identify control effectiveness and describe the logged vehicle's twin.

Owns the package's public API; each module says what it owns:
``model`` (FlightLog, Series, geometry), ``loader`` (format detection, ``load_flight``),
``ulog`` / ``dataflash`` / ``tlog`` / ``blackbox`` (one adapter per format), ``segments``,
``summary``, ``tracking``, ``identify`` (derivative fit, method choice), ``output_error``
(multi-step prediction fit), ``closed_loop`` (fit with the vehicle's own controller),
``twin`` (twin description and validation), ``commands`` (what the CLI calls), ``errors``.
"""

from sitl_bridge.flights.errors import FlightLogError
from sitl_bridge.flights.loader import detect_format, load_flight
from sitl_bridge.flights.model import FlightLog, Frame, MixerSpec, Series, SetpointGrid
from sitl_bridge.flights.segments import Segment, find_segments, in_air_windows

__all__ = [
    "FlightLog",
    "FlightLogError",
    "Frame",
    "MixerSpec",
    "Segment",
    "Series",
    "SetpointGrid",
    "detect_format",
    "find_segments",
    "in_air_windows",
    "load_flight",
]
