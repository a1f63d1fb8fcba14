"""The world frame on the globe: a fixed datum and the local tangent-plane (ENU) conversion of fixes.

The simulator's worlds are small (≤ a few km), so the world frame is an east-north-up tangent plane at
`WORLD_DATUM` (x east, y north, z up; the world's (0, 0, 0) sits at the datum), and latitude/longitude
convert through the WGS84 radii of curvature at the datum. Over 1 km the flat-plane error is below a
millimetre, far under any fix's noise. One datum for the wire: the simulator writes fixes
(foxglove.LocationFix on sim/gnss) with it, the estimator reads them with it, and a ROS export keeps
the latitude and longitude as they are (sensor_msgs/NavSatFix).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from foxglove_schemas_protobuf.LocationFix_pb2 import LocationFix

WGS84_A = 6378137.0  # m, semi-major axis
WGS84_E2 = 6.69437999014e-3  # first eccentricity squared


@dataclass(frozen=True)
class Datum:
    """Geodetic position of the world frame's origin."""

    latitude_deg: float
    longitude_deg: float
    altitude_m: float = 0.0

    def metres_per_degree(self) -> tuple[float, float]:
        """(m per degree of latitude northwards, m per degree of longitude eastwards) at the datum."""
        lat = math.radians(self.latitude_deg)
        s = math.sin(lat)
        w = math.sqrt(1.0 - WGS84_E2 * s * s)
        meridian = WGS84_A * (1.0 - WGS84_E2) / (w * w * w)
        normal = WGS84_A / w
        return math.radians(1.0) * meridian, math.radians(1.0) * normal * math.cos(lat)


# An open field outside Montreal (the kind of place the paper's Warthog drove); any datum would do.
WORLD_DATUM = Datum(45.5, -73.6, 30.0)


def to_geodetic(x: float, y: float, z: float, datum: Datum = WORLD_DATUM) -> tuple[float, float, float]:
    """World (ENU) metres → (latitude deg, longitude deg, altitude m)."""
    north, east = datum.metres_per_degree()
    return datum.latitude_deg + y / north, datum.longitude_deg + x / east, datum.altitude_m + z


def to_local(
    latitude: float, longitude: float, altitude: float, datum: Datum = WORLD_DATUM
) -> tuple[float, float, float]:
    """(latitude deg, longitude deg, altitude m) → world (ENU) metres."""
    north, east = datum.metres_per_degree()
    return (
        (longitude - datum.longitude_deg) * east,
        (latitude - datum.latitude_deg) * north,
        altitude - datum.altitude_m,
    )


def fix_msg(
    x: float, y: float, z: float, std_xy: float, std_z: float, stamp_ns: int, frame_id: str = "base_link"
) -> LocationFix:
    """A fix of world position (x, y, z) with per-axis 1-σ errors → foxglove.LocationFix (ENU covariance)."""
    lat, lon, alt = to_geodetic(x, y, z)
    msg = LocationFix(frame_id=frame_id, latitude=lat, longitude=lon, altitude=alt)
    msg.timestamp.FromNanoseconds(int(stamp_ns))
    vxy, vz = float(std_xy) ** 2, float(std_z) ** 2
    msg.position_covariance.extend([vxy, 0.0, 0.0, 0.0, vxy, 0.0, 0.0, 0.0, vz])
    msg.position_covariance_type = LocationFix.DIAGONAL_KNOWN
    return msg


@dataclass(frozen=True)
class LocalFix:
    """A LocationFix in the world frame: position (m) and the horizontal covariance (m², ENU)."""

    stamp_ns: int
    x: float
    y: float
    z: float
    cov_xx: float
    cov_xy: float
    cov_yy: float


def fix_from_msg(msg: LocationFix) -> LocalFix:
    """foxglove.LocationFix → world-frame position and horizontal covariance (NaN where the message has
    no usable covariance: the caller decides what to do with it)."""
    x, y, z = to_local(msg.latitude, msg.longitude, msg.altitude)
    cov = list(msg.position_covariance)
    if len(cov) == 9 and msg.position_covariance_type != LocationFix.UNKNOWN:
        cxx, cxy, cyy = cov[0], cov[1], cov[4]
    else:
        cxx = cxy = cyy = math.nan
    stamp = msg.timestamp.seconds * 1_000_000_000 + msg.timestamp.nanos
    return LocalFix(int(stamp), x, y, z, cxx, cxy, cyy)
