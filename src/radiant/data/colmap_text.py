"""Line-by-line checks of a COLMAP text model, run before pycolmap reads it.

pycolmap's text reader stops at the first token it cannot parse with a message that names its own
C++ source line, not the model's file, line or image, and it silently accepts some malformed
lines (extra fields, a POINTS2D list whose length is not a multiple of three, a colour of 300).
:func:`check_text_model` reads ``cameras.txt``, ``rigs.txt``, ``frames.txt`` (COLMAP >= 3.12),
``images.txt`` and ``points3D.txt`` as COLMAP does (blank lines and ``#`` comments skipped, any
whitespace between fields, two lines per image) and raises :class:`SceneError` naming the file,
the 1-based line number and the camera, image or point, e.g.
``sparse/0/images.txt:7: image 'IMG_0003.jpg': qw is not a number ('abc')``.

Checked: field counts; numbers (decimal only; NaN and infinities are errors, as are overflows);
integer ids, sizes and colours in range; known camera models with their parameter count;
duplicate ids and image names; an image's camera and frame against the other files; and, on
request (``tracks=True``), each track element against the image and keypoint it names.
"""

from __future__ import annotations

import math
import re
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path
from typing import NoReturn

import numpy as np

from radiant.data.errors import SceneError

_NUM = r"[+-]?+(?>\d++(?:\.\d*+)?+|\.\d++)(?:[eE][+-]?+\d++)?+"  # a decimal number (possessive: no backtracking)
_BYTE = r"(?>25[0-5]|2[0-4]\d|[01]?\d?\d)(?!\d)"  # 0..255
NUMBER = re.compile(_NUM + r"\Z")
INTEGER = re.compile(r"[+-]?\d+\Z")
# Whole-line shapes of the long lines: the fast path; a line that fails is re-read field by field
# to say which field is wrong. Numbers can still overflow to inf ("1e999"): checked when the line
# has an exponent.
POINTS2D_LINE = re.compile(rf"(?:{_NUM}\s++{_NUM}\s++(?>-1|\d++)(?:\s++|\Z))*+\Z")
POINT3D_LINE = re.compile(rf"\d++(?:\s++{_NUM}){{3}}(?:\s++{_BYTE}){{3}}\s++{_NUM}(?:\s++\d++\s++\d++)*+\Z")
FOCAL_PARAMETERS = frozenset({"f", "fx", "fy"})  # of COLMAP's camera models (camera_models)
POSE_FIELDS = ("qw", "qx", "qy", "qz", "tx", "ty", "tz")
SENSOR_TYPES = ("CAMERA", "IMU")
IMAGE_FIELDS = "IMAGE_ID QW QX QY QZ TX TY TZ CAMERA_ID NAME"
IMAGE_COUNT_COMMENT = re.compile(r"#\s*Number of images:\s*(\d+)")  # COLMAP's header line
POINT3D_FIELDS = "POINT3D_ID X Y Z R G B ERROR, then TRACK[] as IMAGE_ID POINT2D_IDX pairs"


@lru_cache(maxsize=1)
def camera_models() -> dict[str, tuple[int, tuple[str, ...]]]:
    """COLMAP camera model name -> (model id, parameter names), from pycolmap."""
    import pycolmap

    models: dict[str, tuple[int, tuple[str, ...]]] = {}
    for name, model_id in pycolmap.CameraModelId.__members__.items():
        if int(model_id) < 0:  # INVALID
            continue
        cam = pycolmap.Camera.create_from_model_id(1, model_id, 1.0, 1, 1)
        models[name] = (int(model_id), tuple(p.strip() for p in cam.params_info.split(",")))
    return models


@dataclass(frozen=True)
class _Where:
    """The file, line and subject (``image 'a.jpg'``, ``camera 3``) an error is reported against."""

    path: Path
    line: int
    subject: str = ""

    def fail(self, problem: str) -> NoReturn:
        raise SceneError(self.path, f"{self.subject}: {problem}" if self.subject else problem, line=self.line)

    def about(self, subject: str) -> _Where:
        return _Where(self.path, self.line, subject)

    def number(self, token: str, name: str) -> float:
        if NUMBER.match(token):
            value = float(token)
            if math.isfinite(value):
                return value
            self.fail(f"{name} is not finite ({token!r})")
        try:
            parsed: float | None = float(token)
        except ValueError:
            parsed = None
        if parsed is not None and not math.isfinite(parsed):
            self.fail(f"{name} is not finite ({token!r})")
        self.fail(f"{name} is not a number ({token!r})")

    def integer(self, token: str, name: str, low: int = 0, high: int | None = None) -> int:
        if not INTEGER.match(token):
            self.fail(f"{name} is not an integer ({token!r})")
        value = int(token)
        if value < low or (high is not None and value > high):
            bound = f">= {low}" if high is None else f"in {low}..{high}"
            self.fail(f"{name} must be {bound}, got {value}")
        return value

    def pose(self, tokens: list[str]) -> None:
        values = [self.number(token, name) for name, token in zip(POSE_FIELDS, tokens, strict=True)]
        check_quaternion(values[:4], self.fail)


def check_quaternion(q: Sequence[float], fail: Callable[[str], NoReturn]) -> None:
    """``fail`` where a pose's QW QX QY QZ is (near) zero: COLMAP's readers turn it into the identity
    rotation without a word, where a quaternion of another length shows as a pose that is not a
    rotation (``Camera``)."""
    norm = math.sqrt(sum(float(v) * float(v) for v in q))
    if math.isfinite(norm) and norm < 0.5:
        fail(f"QW QX QY QZ {' '.join(f'{float(v):g}' for v in q)} is not a rotation (its length is {norm:g}, not 1)")


def _lines(path: Path) -> Iterator[tuple[int, str]]:
    """(1-based line number, stripped line) of every line of ``path``; lines end at ``\\n`` only,
    as COLMAP reads them (a CR before it is stripped with the other blanks)."""
    try:
        with path.open(encoding="utf-8", newline="\n") as fh:
            for number, raw in enumerate(fh, start=1):
                yield number, raw.strip()
    except UnicodeDecodeError as e:
        raise SceneError(path, f"not a text file ({e})") from None
    except OSError as e:
        raise SceneError(path, f"cannot be read ({e.strerror or e})") from None


def _data_lines(path: Path) -> Iterator[tuple[int, str]]:
    for number, line in _lines(path):
        if line and not line.startswith("#"):
            yield number, line


def _check_unique(seen: dict[int, int], key: int, where: _Where, what: str) -> None:
    if key in seen:
        where.fail(f"{what} appears again (first on line {seen[key]})")
    seen[key] = where.line


def _check_cameras(path: Path) -> dict[int, int]:
    """Camera id -> line."""
    models = camera_models()
    cameras: dict[int, int] = {}
    for number, line in _data_lines(path):
        where = _Where(path, number)
        tokens = line.split()
        if len(tokens) < 4:
            where.fail(f"expected CAMERA_ID MODEL WIDTH HEIGHT PARAMS[], got {len(tokens)} fields")
        camera_id = where.integer(tokens[0], "CAMERA_ID")
        where = where.about(f"camera {camera_id}")
        if tokens[1] not in models:
            where.fail(f"unknown camera model {tokens[1]!r} (COLMAP's models: {', '.join(models)})")
        where.integer(tokens[2], "width", low=1)
        where.integer(tokens[3], "height", low=1)
        names = models[tokens[1]][1]
        params = tokens[4:]
        if len(params) != len(names):
            where.fail(f"{tokens[1]} takes {len(names)} parameters ({', '.join(names)}), got {len(params)}")
        for name, token in zip(names, params, strict=True):
            # a focal length that is not positive was reported against the image using the camera
            if where.number(token, name) <= 0 and name in FOCAL_PARAMETERS:
                where.fail(f"focal length {name} must be positive, got {token}")
        _check_unique(cameras, camera_id, where, f"camera id {camera_id}")
    return cameras


def _check_rigs(path: Path, cameras: dict[int, int]) -> dict[int, set[tuple[str, int]]]:
    """Rig id -> its sensors ``(type, id)``."""
    rigs: dict[int, set[tuple[str, int]]] = {}
    lines: dict[int, int] = {}
    for number, line in _data_lines(path):
        where = _Where(path, number)
        tokens = line.split()
        if len(tokens) < 2:
            where.fail(f"expected RIG_ID NUM_SENSORS [REF_SENSOR_TYPE REF_SENSOR_ID SENSORS[]], got {len(tokens)} fields")
        rig_id = where.integer(tokens[0], "RIG_ID")
        where = where.about(f"rig {rig_id}")
        n_sensors = where.integer(tokens[1], "NUM_SENSORS")
        sensors: list[tuple[str, int]] = []
        k = 2
        for s in range(n_sensors):
            need = 2 if s == 0 else 3
            if len(tokens) < k + need:
                where.fail(f"line ends inside sensor {s + 1} of {n_sensors}")
            kind, sensor_id = tokens[k], where.integer(tokens[k + 1], f"sensor {s + 1} id")
            if kind not in SENSOR_TYPES:
                where.fail(f"sensor {s + 1} has unknown type {kind!r} (expected one of {SENSOR_TYPES})")
            if kind == "CAMERA" and sensor_id not in cameras:
                where.fail(f"sensor {s + 1} is camera {sensor_id}, which is not in cameras.txt")
            sensors.append((kind, sensor_id))
            k += need
            if s > 0:
                has_pose = where.integer(tokens[k - 1], f"sensor {s + 1} HAS_POSE", high=1)
                if has_pose:
                    if len(tokens) < k + 7:
                        where.fail(f"line ends inside the pose of sensor {s + 1}")
                    where.pose(tokens[k : k + 7])
                    k += 7
        if len(tokens) != k:
            where.fail(f"{len(tokens) - k} unexpected field(s) after the {n_sensors} sensor(s)")
        _check_unique(lines, rig_id, where, f"rig id {rig_id}")
        rigs[rig_id] = set(sensors)
    return rigs


def _check_frames(path: Path, rigs: dict[int, set[tuple[str, int]]] | None) -> dict[int, tuple[int, int, int]]:
    """Image id -> (its camera id in the frame, frame id, line)."""
    images: dict[int, tuple[int, int, int]] = {}
    lines: dict[int, int] = {}
    for number, line in _data_lines(path):
        where = _Where(path, number)
        tokens = line.split()
        if len(tokens) < 10:
            where.fail(f"expected FRAME_ID RIG_ID QW QX QY QZ TX TY TZ NUM_DATA_IDS DATA_IDS[], got {len(tokens)} fields")
        frame_id = where.integer(tokens[0], "FRAME_ID")
        where = where.about(f"frame {frame_id}")
        rig_id = where.integer(tokens[1], "RIG_ID")
        if rigs is not None and rig_id not in rigs:
            where.fail(f"refers to rig {rig_id}, which is not in rigs.txt")
        where.pose(tokens[2:9])
        n_data = where.integer(tokens[9], "NUM_DATA_IDS")
        if len(tokens) != 10 + 3 * n_data:
            where.fail(f"NUM_DATA_IDS is {n_data}, so expected {10 + 3 * n_data} fields, got {len(tokens)}")
        for k in range(n_data):
            kind, sensor, data = tokens[10 + 3 * k : 13 + 3 * k]
            sensor_id = where.integer(sensor, f"data id {k + 1} SENSOR_ID")
            data_id = where.integer(data, f"data id {k + 1} DATA_ID")
            if kind not in SENSOR_TYPES:
                where.fail(f"data id {k + 1} has unknown sensor type {kind!r} (expected one of {SENSOR_TYPES})")
            if rigs is not None and (kind, sensor_id) not in rigs[rig_id]:
                where.fail(f"data id {k + 1} is from {kind} {sensor_id}, which rig {rig_id} does not have")
            if kind == "CAMERA":
                if data_id in images:
                    where.fail(f"image {data_id} is already in frame {images[data_id][1]} (line {images[data_id][2]})")
                images[data_id] = (sensor_id, frame_id, number)
        _check_unique(lines, frame_id, where, f"frame id {frame_id}")
    return images


@dataclass
class _Images:
    """Per image of images.txt, in file order: id, name, line of its POINTS2D list and, when the
    tracks are to be checked, the point id each keypoint is assigned (-1 for none)."""

    ids: list[int]
    names: list[str]
    lines: list[int]
    keypoint_points: list[np.ndarray] | None  # per image [k] int64
    header_count: int | None = None
    """The count of COLMAP's ``# Number of images: N`` comment, where the file has one."""

    def shortfall(self, images_file: Path) -> str:
        """A hint for an error that an image is missing: the header promised more than the file holds."""
        if self.header_count is None or self.header_count <= len(self.ids):
            return ""
        return (f" ({images_file.name} holds {len(self.ids)} images where its header says {self.header_count}: "
                "is it truncated?)")


def _check_points2d(where: _Where, line: str) -> None:
    """One POINTS2D line: X Y POINT3D_ID triples, numbers finite, ids >= -1."""
    if POINTS2D_LINE.match(line):
        if "e" not in line and "E" not in line:
            return  # plain decimals cannot overflow
        values = np.array(line.split(), dtype=np.float64)
        if np.all(np.isfinite(values)):
            return
    tokens = line.split()  # slow path: find the first bad field
    if len(tokens) % 3:
        where.fail(f"POINTS2D has {len(tokens)} values, not a multiple of 3 (X Y POINT3D_ID per keypoint)")
    for k in range(0, len(tokens), 3):
        where.number(tokens[k], f"keypoint {k // 3} x")
        where.number(tokens[k + 1], f"keypoint {k // 3} y")
        where.integer(tokens[k + 2], f"keypoint {k // 3} POINT3D_ID", low=-1)


def _check_images(
    path: Path,
    cameras: dict[int, int],
    frames: dict[int, tuple[int, int, int]] | None,
    frames_file: Path,
    *,
    keypoints: bool,
) -> _Images:
    out = _Images([], [], [], [] if keypoints else None)
    ids: dict[int, int] = {}
    name_lines: dict[str, int] = {}
    lines = _lines(path)
    for number, line in lines:
        if line.startswith("#") and (m := IMAGE_COUNT_COMMENT.match(line)):
            out.header_count = int(m.group(1))
        if not line or line.startswith("#"):
            continue
        where = _Where(path, number)
        tokens = line.split()
        image_id = where.integer(tokens[0], "IMAGE_ID")
        if len(tokens) != 10:
            hint = " (image names cannot contain spaces)" if len(tokens) > 10 else ""
            where.about(f"image {image_id}").fail(f"expected 10 fields ({IMAGE_FIELDS}), got {len(tokens)}{hint}")
        name = tokens[9]
        where = where.about(f"image {name!r}")
        _check_unique(ids, image_id, where, f"image id {image_id}")
        where.pose(tokens[1:8])
        camera_id = where.integer(tokens[8], "CAMERA_ID")
        if camera_id not in cameras:
            where.fail(f"refers to camera {camera_id}, which is not in cameras.txt")
        if frames is not None:
            if image_id not in frames:
                where.fail(f"image id {image_id} is in no frame of {frames_file.name}")
            if frames[image_id][0] != camera_id:
                frame_camera, frame_id, frame_line = frames[image_id]
                where.fail(f"has camera {camera_id}, but frame {frame_id} ({frames_file.name} line {frame_line}) "
                           f"lists it with camera {frame_camera}")
        if name in name_lines:
            where.fail(f"the name appears again (first on line {name_lines[name]})")
        name_lines[name] = number
        points_line = next(lines, None)  # the next line, even blank or '#', is this image's POINTS2D
        if points_line is None:
            where.fail("the POINTS2D line is missing (each image takes two lines; the file ends here)")
        _check_points2d(_Where(path, points_line[0], f"image {name!r}"), points_line[1])
        out.ids.append(image_id)
        out.names.append(name)
        out.lines.append(points_line[0])
        if out.keypoint_points is not None:
            out.keypoint_points.append(np.array(points_line[1].split()[2::3], dtype=np.int64))
    return out


def _check_points(path: Path, images: _Images, images_file: Path) -> None:
    point_ids: dict[int, int] = {}
    owner_lines: list[int] = []  # per track element: the line of its point
    owner_ids: list[int] = []  # per track element: its point's id
    elements: list[str] = []  # the track fields of every point, in order
    for number, line in _data_lines(path):
        tokens = line.split()
        if not POINT3D_LINE.match(line) or (("e" in line or "E" in line) and not _finite(tokens[1:8])):
            _explain_point3d(_Where(path, number), tokens)
        point_id = int(tokens[0])
        if point_id in point_ids:
            _Where(path, number, f"point {point_id}").fail(
                f"point id {point_id} appears again (first on line {point_ids[point_id]})")
        point_ids[point_id] = number
        if images.keypoint_points is not None:
            n = (len(tokens) - 8) // 2
            elements.extend(tokens[8:])
            owner_lines.extend([number] * n)
            owner_ids.extend([point_id] * n)
    if images.keypoint_points is not None and elements:
        track = np.array(elements, dtype=np.int64).reshape(-1, 2)
        _check_tracks(path, images, images_file, track, np.asarray(owner_lines), np.asarray(owner_ids))


def _finite(tokens: list[str]) -> bool:
    return all(math.isfinite(float(t)) for t in tokens)


def _explain_point3d(where: _Where, tokens: list[str]) -> NoReturn:
    """Raise for the first bad field of a points3D.txt line that failed the fast check."""
    if len(tokens) < 8 or (len(tokens) - 8) % 2:
        where.fail(f"expected {POINT3D_FIELDS}, got {len(tokens)} fields")
    point_id = where.integer(tokens[0], "POINT3D_ID")
    where = where.about(f"point {point_id}")
    for name, token in zip("xyz", tokens[1:4], strict=True):
        where.number(token, name)
    for name, token in zip("rgb", tokens[4:7], strict=True):
        where.integer(token, name, high=255)
    where.number(tokens[7], "error")
    for k in range(8, len(tokens), 2):
        where.integer(tokens[k], f"track element {(k - 8) // 2} IMAGE_ID")
        where.integer(tokens[k + 1], f"track element {(k - 8) // 2} POINT2D_IDX")
    where.fail("malformed line")  # not reached: the fast check fails only where a field does


def _check_tracks(
    path: Path, images: _Images, images_file: Path, elements: np.ndarray, owner_lines: np.ndarray, owner_ids: np.ndarray
) -> None:
    """Every track element (image id, keypoint index) [E, 2] names an image, one of its keypoints,
    and a keypoint that images.txt assigns to no point or to this one."""
    assert images.keypoint_points is not None
    if not images.ids:
        where = _Where(path, int(owner_lines[0]), f"point {int(owner_ids[0])}")
        where.fail(f"track element 0 names image {int(elements[0, 0])}, but {images_file.name} has no images")
    order = np.argsort(images.ids)
    sorted_ids = np.asarray(images.ids, dtype=np.int64)[order]
    pos = np.clip(np.searchsorted(sorted_ids, elements[:, 0]), 0, len(sorted_ids) - 1)
    known = sorted_ids[pos] == elements[:, 0]
    image = order[pos]
    counts = np.array([len(k) for k in images.keypoint_points], dtype=np.int64)
    in_range = known & (elements[:, 1] < counts[image])
    offsets = np.concatenate([[0], np.cumsum(counts)])
    flat = np.concatenate([*images.keypoint_points, np.full(1, -1, np.int64)])  # a spare: index 0 exists
    assigned = np.where(in_range, flat[np.where(in_range, offsets[image] + elements[:, 1], 0)], -1)
    consistent = in_range & ((assigned == -1) | (assigned == owner_ids))
    bad = np.nonzero(~consistent)[0]
    if len(bad) == 0:
        return
    e = int(bad[0])
    first = int(np.searchsorted(owner_lines, owner_lines[e]))  # this point's first track element
    where = _Where(path, int(owner_lines[e]), f"point {int(owner_ids[e])}")
    image_id, keypoint = int(elements[e, 0]), int(elements[e, 1])
    element = f"track element {e - first} names"
    if not known[e]:
        where.fail(f"{element} image {image_id}, which is not in {images_file.name}{images.shortfall(images_file)}")
    i = int(image[e])
    name = images.names[i]
    if not in_range[e]:
        where.fail(f"{element} keypoint {keypoint} of image {name!r}, which has {counts[i]} keypoints")
    where.fail(f"{element} keypoint {keypoint} of image {name!r}, which {images_file.name} (line "
               f"{images.lines[i]}) assigns to point {int(assigned[e])}")


def check_text_model(model_dir: Path, *, tracks: bool = False) -> None:
    """Raise :class:`SceneError` for the first malformed line of the text model in ``model_dir``
    (see the module docstring); return quietly when every line is well formed.

    ``tracks``: also check every point's track against the images' keypoints (keeps every
    keypoint in memory; :func:`radiant.data.colmap.read_colmap_model` asks for it only to explain
    a model pycolmap refused).
    """
    cameras = _check_cameras(model_dir / "cameras.txt")
    rigs_file, frames_file = model_dir / "rigs.txt", model_dir / "frames.txt"
    rigs = _check_rigs(rigs_file, cameras) if rigs_file.is_file() else None
    frames = _check_frames(frames_file, rigs) if frames_file.is_file() else None
    images = _check_images(model_dir / "images.txt", cameras, frames, frames_file, keypoints=tracks)
    points_file = model_dir / "points3D.txt"
    if points_file.is_file():
        _check_points(points_file, images, model_dir / "images.txt")
