"""The synthetic scene's survey: a drone-like lawn-mower flight plan and its test split.

Strips run along x, flown alternately in +x and -x, each camera tilted forward by ``tilt_deg`` off
nadir, at an altitude chosen so neighbouring views overlap by at least ``min_overlap``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from radiant.data.camera import Camera


@dataclass(frozen=True)
class Survey:
    """A lawn-mower flight: camera poses and how they were laid out."""

    cameras: list[Camera]
    strips: int
    per_strip: list[int]
    altitude: float
    tilt_deg: float
    hfov_deg: float


def _footprint_factors(tilt: float, hfov: float, aspect: float) -> tuple[float, float]:
    """Ground footprint across/along track per unit altitude for a camera tilted ``tilt`` forward."""
    half_h = math.atan(math.tan(hfov / 2) / aspect)  # half vertical fov
    across = 2 * math.tan(hfov / 2) / math.cos(tilt)  # at the optical axis
    along = math.tan(tilt + half_h) - math.tan(tilt - half_h)
    return across, along


def plan_survey(
    n_cameras: int,
    width: int,
    height: int,
    *,
    extent: float = 50.0,
    ground_z: float = 0.0,
    tilt_deg: float = 30.0,
    hfov_deg: float = 60.0,
    min_altitude: float = 40.0,
    min_overlap: float = 0.6,
    seed: int = 0,
) -> Survey:
    """A lawn-mower grid of ``n_cameras`` oblique views over ``[-extent, extent]²``.

    Strips run along x at evenly spaced y, flown alternately towards +x and -x; each camera
    looks forward (along its heading) ``tilt_deg`` off nadir. The strip count is picked so
    along-track spacing is about half the across-track spacing (as in real surveys), and the
    altitude above ``ground_z`` is the larger of ``min_altitude`` and the one at which both
    the along-track and across-track neighbour overlap reach ``min_overlap``.
    """
    if n_cameras < 1:
        raise ValueError(f"synthetic scene: need at least 1 camera, got {n_cameras}")
    if width < 16 or height < 16:
        raise ValueError(f"synthetic scene: image size must be at least 16x16, got {width}x{height}")
    if not 0.0 <= tilt_deg < 60.0:
        raise ValueError(f"synthetic scene: tilt must be in [0, 60) degrees, got {tilt_deg}")
    tilt = math.radians(tilt_deg)
    hfov = math.radians(hfov_deg)
    k_across, k_along = _footprint_factors(tilt, hfov, width / height)
    L = 2.0 * extent * 0.9  # camera target span (views near the border still look inside)
    keep = 1.0 - min_overlap

    def strip_counts(S: int) -> list[int]:
        return [n_cameras // S + (1 if i < n_cameras % S else 0) for i in range(S)]

    def needed_altitude(S: int) -> float:
        m = n_cameras // S  # the shortest strip
        # one strip (or one camera per strip) must still see the whole width of the area
        a_across = L / k_across if S == 1 else (L / (S - 1)) / (k_across * keep)
        a_along = L / k_along if m <= 1 else (L / (m - 1)) / (k_along * keep)
        return max(a_across, a_along)

    best: tuple[tuple[float, float], int] | None = None
    for S in range(1, n_cameras + 1):
        ratio = abs(math.log(max(n_cameras // S, 1) / (2.0 * S)))
        key = (max(needed_altitude(S), min_altitude), ratio)
        if best is None or key < best[0]:
            best = (key, S)
    assert best is not None
    S = best[1]
    per = strip_counts(S)
    altitude = max(needed_altitude(S), min_altitude)
    rng = np.random.default_rng([seed, 0xC0FFEE])
    fx = (width / 2) / math.tan(hfov / 2)
    K = np.array([[fx, 0.0, width / 2], [0.0, fx, height / 2], [0.0, 0.0, 1.0]])
    offset = altitude * math.tan(tilt)  # camera sits this far behind the point it looks at
    cams: list[Camera] = []
    idx = 0
    for si in range(S):
        y = 0.0 if S == 1 else -L / 2 + L * si / (S - 1)
        heading = 0.0 if si % 2 == 0 else math.pi
        m = per[si]
        xs = [0.0] if m == 1 else [-L / 2 + L * j / (m - 1) for j in range(m)]
        if heading != 0.0:
            xs = xs[::-1]
        for x_look in xs:
            psi = heading + rng.uniform(-0.04, 0.04)
            jitter = rng.uniform(-0.02, 0.02, 3) * np.array([L / max(m, 2), L / max(S, 2), altitude])
            C = (
                np.array([x_look - offset * math.cos(psi), y - offset * math.sin(psi), ground_z + altitude])
                + jitter
            )
            th = tilt + rng.uniform(-0.03, 0.03)
            fwd = np.array([math.sin(th) * math.cos(psi), math.sin(th) * math.sin(psi), -math.cos(th)])
            right = np.array([math.sin(psi), -math.cos(psi), 0.0])
            down = np.cross(fwd, right)
            cams.append(Camera(f"img_{idx:05d}.png", K.copy(), view_matrix(np.stack([right, down, fwd]), C),
                               width, height))
            idx += 1
    return Survey(cams, S, per, float(altitude), float(tilt_deg), float(hfov_deg))


def view_matrix(R: np.ndarray, center: np.ndarray) -> np.ndarray:
    """[4, 4] world -> camera matrix of a camera at ``center`` with world -> camera rotation ``R``."""
    V = np.eye(4)
    V[:3, :3] = R
    V[:3, 3] = -R @ center
    return V


TEST_EVERY = 8


def held_out_views(survey: Survey, every: int = TEST_EVERY) -> list[str]:
    """Test view names: every ``every``-th camera in capture order (3DGS's rule), except that the
    first camera of a flight line is replaced by the line's second.

    A line's first camera looks forward over ground behind the line's start, outside the surveyed
    square, that every other camera sees only at the far edge of the opposite lines' images (over
    55 m away at grazing angles with the default survey). Held out, such a view measures
    extrapolation, not reconstruction: measured on the default scene (7,000 steps), the bottom
    sixth of those views scored 17-19 dB against 26-34 dB for the rest of the image. With 20
    cameras per line and ``every = 8`` the plain rule held out all five eastbound line starts.
    """
    if every < 1:
        raise ValueError(f"synthetic scene: every must be >= 1, got {every}")
    starts = {int(i) for i in np.cumsum([0, *survey.per_strip[:-1]])}
    n = len(survey.cameras)
    names = []
    for i in range(0, n, every):
        if i in starts and i + 1 < n and i + 1 not in starts:
            i += 1
        names.append(survey.cameras[i].name)
    return names
