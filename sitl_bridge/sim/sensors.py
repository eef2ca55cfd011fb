"""Sensor and world models the simulator reports: geodetic home, ISA atmosphere, magnetic field.

The simulated vehicle flies in a local NED frame whose origin is the ground point below the
start. What a real autopilot would measure of that world -- latitude and longitude on a
flat earth around a home point, the ISA static pressure and temperature at the altitude
AMSL, the Earth's magnetic field seen in the body frame -- is modelled here, in SI units and
degrees of latitude/longitude. The transport layer turns these values into wire types
(degE7, mm, hPa as float32) and nothing else. Standard library only.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import cached_property

#: Earth radius of the flat-earth approximation (WGS-84 equatorial), m.
EARTH_RADIUS_M = 6378137.0
#: Earth magnetic field at home in NED, gauss (approximately Zurich, WMM).
MAG_NED_GAUSS = (0.2145, 0.0094, 0.4290)


@dataclass(frozen=True)
class Home:
    """Geodetic origin of the local NED frame.

    Attributes
    ----------
    lat_deg, lon_deg : float
        Latitude and longitude, degrees.
    alt_m : float
        Altitude AMSL of the NED origin (ground), m.
    """

    lat_deg: float = 47.397742
    lon_deg: float = 8.545594
    alt_m: float = 488.0

    @cached_property
    def north_m_per_deg(self) -> float:
        """Metres north per degree of latitude (flat earth)."""
        return EARTH_RADIUS_M * math.pi / 180.0

    @cached_property
    def east_m_per_deg(self) -> float:
        """Metres east per degree of longitude at the home latitude (flat earth)."""
        return EARTH_RADIUS_M * math.pi / 180.0 * math.cos(math.radians(self.lat_deg))


#: Default home: PX4 SITL's Zurich default.
HOME = Home()


def ned_to_lat_lon_deg(north_m: float, east_m: float, home: Home = HOME) -> tuple[float, float]:
    """Flat-earth NED offset from home, m -> (latitude, longitude), degrees."""
    return home.lat_deg + north_m / home.north_m_per_deg, home.lon_deg + east_m / home.east_m_per_deg


def lat_lon_deg_to_ned(lat_deg: float, lon_deg: float, home: Home = HOME) -> tuple[float, float]:
    """Inverse of :func:`ned_to_lat_lon_deg`: degrees -> (north_m, east_m)."""
    return (lat_deg - home.lat_deg) * home.north_m_per_deg, (lon_deg - home.lon_deg) * home.east_m_per_deg


#: ISA troposphere: sea-level pressure (hPa), the pressure law's coefficient (1/m) and exponent,
#: sea-level temperature (deg C), lapse rate (K/m). A caller that writes the two laws out uses these.
ISA_P0_HPA = 1013.25
ISA_P_COEF_PER_M = 2.25577e-5
ISA_P_EXP = 5.25588
ISA_T0_C = 15.0
ISA_LAPSE_K_PER_M = 0.0065


def isa_pressure_hpa(alt_amsl_m: float) -> float:
    """ISA static pressure at an altitude AMSL (troposphere), hPa."""
    return ISA_P0_HPA * (1.0 - ISA_P_COEF_PER_M * alt_amsl_m) ** ISA_P_EXP


def isa_temperature_c(alt_amsl_m: float) -> float:
    """ISA temperature at an altitude AMSL (troposphere), deg C."""
    return ISA_T0_C - ISA_LAPSE_K_PER_M * alt_amsl_m


def ned_to_frd(q: tuple[float, float, float, float], v: tuple[float, float, float]) -> tuple[float, float, float]:
    """Express the NED vector ``v`` in the body frame of attitude ``q`` (w, x, y, z): R(q)^T v."""
    w, x, y, z = q
    vx, vy, vz = v
    r00 = 1 - 2 * (y * y + z * z)
    r01 = 2 * (x * y - w * z)
    r02 = 2 * (x * z + w * y)
    r10 = 2 * (x * y + w * z)
    r11 = 1 - 2 * (x * x + z * z)
    r12 = 2 * (y * z - w * x)
    r20 = 2 * (x * z - w * y)
    r21 = 2 * (y * z + w * x)
    r22 = 1 - 2 * (x * x + y * y)
    return (
        r00 * vx + r10 * vy + r20 * vz,
        r01 * vx + r11 * vy + r21 * vz,
        r02 * vx + r12 * vy + r22 * vz,
    )


def magnetometer_gauss(q: tuple[float, float, float, float]) -> tuple[float, float, float]:
    """Earth field :data:`MAG_NED_GAUSS` seen by a body-fixed magnetometer, FRD, gauss."""
    return ned_to_frd(q, MAG_NED_GAUSS)
