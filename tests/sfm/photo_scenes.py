"""A small drone "photo folder" for the from-images tests: synthetic town views as JPEGs with EXIF.

Views of the synthetic world (:mod:`radiant.data.synth`, z up; its x is taken as east, y as north)
from a 3 × 3 grid at about 40 m above the ground, rendered by the project's ray caster, written as
JPEGs with the camera's make, model and 35 mm focal length, and (optionally) GPS: the true centres
as WGS84 positions around a reference point, converted by pycolmap's own GPS code (an
implementation independent of the one under test).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pycolmap
from PIL import Image

from radiant.data import Camera
from radiant.data.synth import SyntheticWorld
from radiant.data.synth.raycast import render

REF = (46.8426, -91.9945, 190.0)  # latitude, longitude, altitude of the world's origin
W, H = 320, 240
HFOV_DEG = 60.0


def look(center: np.ndarray, target: np.ndarray) -> np.ndarray:  # -> [4, 4] world-to-camera, OpenCV axes
    f = target - center
    f = f / np.linalg.norm(f)
    r = np.cross(f, [0.0, 1.0, 0.0])  # image x roughly east, image y roughly south (north up in the photo)
    r = r / np.linalg.norm(r)
    d = np.cross(f, r)
    R = np.stack([r, d, f])
    V = np.eye(4)
    V[:3, :3] = R
    V[:3, 3] = -R @ center
    return V


def survey_cameras(world: SyntheticWorld, n_side: int = 3, spacing: float = 9.0, altitude: float = 40.0) -> list[Camera]:
    """A ``n_side`` × ``n_side`` grid of slightly oblique views (heights varying by a few metres)."""
    f = 0.5 * W / np.tan(np.radians(HFOV_DEG) / 2)
    K = np.array([[f, 0.0, W / 2], [0.0, f, H / 2], [0.0, 0.0, 1.0]])
    rng = np.random.default_rng(5)
    cams = []
    for i in range(n_side):
        for j in range(n_side):
            x, y = (i - (n_side - 1) / 2) * spacing, (j - (n_side - 1) / 2) * spacing
            ground = float(world.terrain_height(np.array([x]), np.array([y]))[0])
            c = np.array([x, y, ground + altitude + rng.uniform(-2, 2)])
            t = np.array([x + rng.uniform(-4, 4), y + 6.0 + rng.uniform(-4, 4), ground])
            cams.append(Camera(f"DJI_{len(cams) + 1:04d}.JPG", K, look(c, t), W, H))
    return cams


def gps_of(centers: np.ndarray) -> np.ndarray:
    """WGS84 (latitude, longitude, altitude) [N, 3] of world points (x east, y north, z up, metres)."""
    gps = pycolmap.GPSTransform(pycolmap.GPSTransformEllipsoid.WGS84)
    return np.asarray(gps.enu_to_ellipsoid(np.asarray(centers, np.float64), *REF))


def dms(value: float) -> tuple[float, float, float]:
    v = abs(value)
    d = int(v)
    m = int((v - d) * 60)
    return float(d), float(m), round((v - d - m / 60) * 3600, 5)


def exif_bytes(gps: tuple[float, float, float] | None) -> bytes:
    """EXIF as a drone writes it: make, model, 35 mm focal length, and the GPS IFD when given."""
    exif = Image.Exif()
    exif[0x010F] = "RadiantTest"  # Make
    exif[0x0110] = "SynthCam"  # Model
    exif_ifd = exif.get_ifd(0x8769)
    exif_ifd[0xA405] = int(round(18.0 / np.tan(np.radians(HFOV_DEG) / 2)))  # FocalLengthIn35mmFilm (36 mm wide)
    if gps is not None:
        lat, lon, alt = gps
        ifd = exif.get_ifd(0x8825)
        ifd.update({0: b"\x02\x03\x00\x00", 1: "N" if lat >= 0 else "S", 2: dms(lat), 3: "E" if lon >= 0 else "W",
                    4: dms(lon), 5: b"\x00" if alt >= 0 else b"\x01", 6: abs(float(alt))})
    return exif.tobytes()


def write_photos(folder: Path, cameras: list[Camera], images: list[np.ndarray], *, gps: bool) -> None:
    folder.mkdir(parents=True, exist_ok=True)
    fixes = gps_of(np.stack([c.center for c in cameras]))
    for k, (cam, img) in enumerate(zip(cameras, images, strict=True)):
        pixels = Image.fromarray(np.round(np.clip(img, 0, 1) * 255).astype(np.uint8))
        pixels.save(folder / cam.name, format="JPEG", quality=95, exif=exif_bytes(tuple(fixes[k]) if gps else None))


def render_survey(n_side: int = 3) -> tuple[list[Camera], list[np.ndarray]]:
    world = SyntheticWorld.generate(seed=3, extent=40.0)
    cameras = survey_cameras(world, n_side)
    return cameras, [render(world, cam, supersample=1)[0] for cam in cameras]
