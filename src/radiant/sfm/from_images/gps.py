"""GPS positions from the photos' EXIF (Pillow) and local east-north-up metres around their mean.

A photo's fix counts when its GPS IFD holds latitude, longitude and altitude (with their N/S, E/W
and above/below sea level references). WGS84 latitude/longitude/height go to Earth-centred
Cartesian coordinates and from there to east-north-up (ENU) metres at a reference point, the mean
of the fixes: x east, y north, z up. The local tangent plane is exact at the reference and good to
centimetres over a few kilometres, which is all a survey covers.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

GPS_IFD = 0x8825
WGS84_A = 6378137.0
WGS84_E2 = 6.69437999014e-3  # first eccentricity squared


@dataclass(frozen=True)
class GpsFix:
    """A photo's position: degrees north and east (WGS84), metres above sea level."""

    latitude: float
    longitude: float
    altitude: float


def _degrees(value: object) -> float:
    """A degrees/minutes/seconds triple of EXIF rationals (or one number) as degrees."""
    parts = [float(v) for v in value] if isinstance(value, tuple | list) else [float(value)]  # type: ignore[arg-type]
    while len(parts) < 3:
        parts.append(0.0)
    return parts[0] + parts[1] / 60.0 + parts[2] / 3600.0


def _ref(value: object) -> str:
    if isinstance(value, bytes):
        value = value.decode("ascii", errors="replace")
    return str(value).strip("\x00 ").upper()


def read_gps(path: Path) -> GpsFix | None:
    """The GPS fix in ``path``'s EXIF, or None when it has none (or an incomplete or invalid one).
    The file must be a readable image (checked before)."""
    from PIL import Image

    with Image.open(path) as im:
        gps = im.getexif().get_ifd(GPS_IFD)
    try:
        lat, lon, alt = _degrees(gps[2]), _degrees(gps[4]), float(gps[6])
    except (KeyError, TypeError, ValueError, ZeroDivisionError):
        return None
    if _ref(gps.get(1, "N")) == "S":
        lat = -lat
    if _ref(gps.get(3, "E")) == "W":
        lon = -lon
    alt_ref = gps.get(5, 0)
    if (alt_ref[0] if isinstance(alt_ref, bytes) and alt_ref else alt_ref) == 1:  # below sea level
        alt = -alt
    if not (math.isfinite(lat) and math.isfinite(lon) and math.isfinite(alt)) or abs(lat) > 90 or abs(lon) > 180:
        return None
    return GpsFix(lat, lon, alt)


def to_ecef(lla: np.ndarray) -> np.ndarray:
    """Earth-centred Cartesian metres [N, 3] of WGS84 (latitude, longitude in degrees, height in m) [N, 3]."""
    lat, lon, h = np.radians(lla[:, 0]), np.radians(lla[:, 1]), lla[:, 2]
    n = WGS84_A / np.sqrt(1.0 - WGS84_E2 * np.sin(lat) ** 2)
    return np.stack([(n + h) * np.cos(lat) * np.cos(lon), (n + h) * np.cos(lat) * np.sin(lon),
                     (n * (1.0 - WGS84_E2) + h) * np.sin(lat)], axis=1)


def enu_basis(latitude: float, longitude: float) -> np.ndarray:
    """Rows east, north, up [3, 3] of the local tangent frame at a point, in ECEF axes."""
    lat, lon = math.radians(latitude), math.radians(longitude)
    return np.array([
        [-math.sin(lon), math.cos(lon), 0.0],
        [-math.sin(lat) * math.cos(lon), -math.sin(lat) * math.sin(lon), math.cos(lat)],
        [math.cos(lat) * math.cos(lon), math.cos(lat) * math.sin(lon), math.sin(lat)],
    ])


def to_enu(fixes: list[GpsFix], origin: GpsFix) -> np.ndarray:
    """East-north-up metres [N, 3] of ``fixes`` relative to ``origin``."""
    lla = np.array([[f.latitude, f.longitude, f.altitude] for f in fixes], dtype=np.float64).reshape(-1, 3)
    ref = to_ecef(np.array([[origin.latitude, origin.longitude, origin.altitude]]))[0]
    return (to_ecef(lla) - ref) @ enu_basis(origin.latitude, origin.longitude).T


def mean_fix(fixes: list[GpsFix]) -> GpsFix:
    """The mean position of ``fixes`` (plain means: a survey does not straddle the antimeridian)."""
    return GpsFix(float(np.mean([f.latitude for f in fixes])), float(np.mean([f.longitude for f in fixes])),
                  float(np.mean([f.altitude for f in fixes])))
