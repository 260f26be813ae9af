"""Structure checks of a COLMAP binary model, run before pycolmap reads it.

pycolmap reads past the end of a truncated ``.bin`` file without noticing: a cut ``cameras.bin``
can load as a model with a camera of garbage, and a cut ``images.bin`` or ``points3D.bin`` fails
later with an unrelated message (``unordered_map::at``, ``std::bad_alloc``). :func:`check_binary_model`
walks each file's records as COLMAP writes them (little-endian; COLMAP >= 3.12 adds ``rigs.bin``
and ``frames.bin``) and raises :class:`SceneError` naming the file and what was being read where
it ends, e.g. ``sparse/0/images.bin: the file ends (at byte 16,463) inside the keypoints of image
'img_00009.png' (10 of 40): truncated?``. It also catches an unknown camera model and bytes left
after the last record. Values are not checked here (non-finite poses and points are reported
after reading).
"""

from __future__ import annotations

import struct
from pathlib import Path
from typing import NoReturn

from radiant.data.colmap_text import FOCAL_PARAMETERS, camera_models, check_quaternion
from radiant.data.errors import SceneError


class _Reader:
    """A cursor over a file's bytes that names the record being read when the bytes run out."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self.data = path.read_bytes()
        self.pos = 0

    def fail(self, problem: str) -> NoReturn:
        raise SceneError(self.path, problem)

    def take(self, fmt: str, what: str) -> tuple[int, ...]:
        """The integers of struct format ``fmt`` (little-endian) at the cursor."""
        start = self.pos
        self.skip(struct.calcsize("<" + fmt), what)
        return tuple(int(v) for v in struct.unpack_from("<" + fmt, self.data, start))

    def skip(self, size: int, what: str) -> None:
        if self.pos + size > len(self.data):
            self.fail(f"the file ends (at byte {len(self.data):,}) inside {what}: truncated?")
        self.pos += size

    def pose(self, what: str) -> None:
        """A pose (QW QX QY QZ TX TY TZ, f64): its quaternion must not be zero (:func:`check_quaternion`)."""
        start = self.pos
        self.skip(56, what)
        q = struct.unpack_from("<4d", self.data, start)
        check_quaternion(q, lambda problem: self.fail(f"{what}: {problem}"))

    def count(self, what: str) -> int:
        """A record count (u64). A wrong one shows as a file that ends early or goes on too long."""
        (n,) = self.take("Q", f"the number of {what}")
        return n

    def name(self, what: str) -> str:
        end = self.data.find(b"\0", self.pos)
        if end < 0:
            self.fail(f"the file ends (at byte {len(self.data):,}) inside {what}: truncated?")
        text = self.data[self.pos : end].decode("utf-8", errors="replace")
        self.pos = end + 1
        return text

    def finish(self, what: str) -> None:
        extra = len(self.data) - self.pos
        if extra:
            self.fail(f"{extra:,} byte(s) after the last {what}: the file does not end where its counts say")


def _check_cameras(path: Path) -> None:
    by_id = {model_id: (name, params) for name, (model_id, params) in camera_models().items()}
    f = _Reader(path)
    n = f.count("cameras")
    for i in range(n):
        camera_id, model_id, _, _ = f.take("IiQQ", f"camera {i + 1} of {n}")
        if model_id not in by_id:
            f.fail(f"camera {camera_id} ({i + 1} of {n}) has unknown camera model id {model_id}")
        model, names = by_id[model_id]
        start = f.pos
        f.skip(8 * len(names), f"the {len(names)} parameters of camera {camera_id} ({model}, {i + 1} of {n})")
        for name, value in zip(names, struct.unpack_from(f"<{len(names)}d", f.data, start), strict=True):
            if name in FOCAL_PARAMETERS and value <= 0:  # (a NaN is reported with the images that use it)
                f.fail(f"camera {camera_id} ({i + 1} of {n}): focal length {name} must be positive, got {value:g}")
    f.finish("camera")


def _check_rigs(path: Path) -> None:
    f = _Reader(path)
    n = f.count("rigs")
    for i in range(n):
        rig_id, n_sensors = f.take("II", f"rig {i + 1} of {n}")
        if n_sensors > 0:
            f.take("iI", f"the reference sensor of rig {rig_id} ({i + 1} of {n})")
        for s in range(1, n_sensors):
            what = f"sensor {s + 1} of {n_sensors} of rig {rig_id} ({i + 1} of {n})"
            _, _, has_pose = f.take("iIB", what)
            if has_pose:
                f.pose(f"the pose of {what}")
    f.finish("rig")


def _check_frames(path: Path) -> None:
    f = _Reader(path)
    n = f.count("frames")
    for i in range(n):
        (frame_id,) = f.take("I", f"frame {i + 1} of {n}")
        what = f"frame {frame_id} ({i + 1} of {n})"
        f.skip(4, f"the rig id of {what}")
        f.pose(f"the pose of {what}")
        (n_data,) = f.take("I", f"the number of data ids of {what}")
        f.skip(16 * int(n_data), f"the {n_data} data ids of {what}")
    f.finish("frame")


def _check_images(path: Path) -> None:
    f = _Reader(path)
    n = f.count("images")
    for i in range(n):
        (image_id,) = f.take("I", f"image {i + 1} of {n}")
        f.pose(f"the pose of image id {image_id} ({i + 1} of {n})")
        f.skip(4, f"the camera id of image id {image_id} ({i + 1} of {n})")
        name = f.name(f"the name of image id {image_id} ({i + 1} of {n})")
        what = f"image {name!r} ({i + 1} of {n})"
        (n_points,) = f.take("Q", f"the number of keypoints of {what}")
        f.skip(24 * int(n_points), f"the {n_points:,} keypoints of {what}")
    f.finish("image")


def _check_points(path: Path) -> None:
    f = _Reader(path)
    n = f.count("points")
    data, pos, size = f.data, f.pos, len(f.data)
    # a record: id u64, xyz 3 f64, rgb 3 u8, error f64, track length u64, then 8 bytes per element
    track_length_at = struct.Struct("<Q").unpack_from
    for i in range(n):  # the hot loop of large models: only the track length is read
        if pos + 51 > size:
            f.pos = pos
            f.skip(51, f"point {i + 1} of {n:,}")
        (track_length,) = track_length_at(data, pos + 43)
        end = pos + 51 + 8 * track_length
        if end > size:
            (point_id,) = track_length_at(data, pos)
            f.pos = pos + 51
            f.skip(8 * track_length, f"the track ({track_length:,} elements) of point id {point_id} ({i + 1} of {n:,})")
        pos = end
    f.pos = pos
    f.finish("point")


def check_binary_model(model_dir: Path) -> None:
    """Raise :class:`SceneError` when a ``.bin`` file of the model in ``model_dir`` ends early,
    holds an unknown camera model, or has bytes after its last record (see the module docstring)."""
    for name, check in (("cameras", _check_cameras), ("rigs", _check_rigs), ("frames", _check_frames),
                        ("images", _check_images), ("points3D", _check_points)):
        path = model_dir / f"{name}.bin"
        if path.is_file():
            check(path)
