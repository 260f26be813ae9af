"""Distorted COLMAP models: undistorted once on load, into a cache keyed by the scene's content.

Radiant renders pinhole cameras only. A COLMAP model whose cameras are ``SIMPLE_RADIAL``,
``RADIAL``, ``OPENCV`` or ``FULL_OPENCV`` with non-zero distortion (what ``colmap mapper`` writes
before ``colmap image_undistorter``) is undistorted by pycolmap's undistorter (COLMAP's
``image_undistorter``: PINHOLE cameras, images resampled and cropped so no blank pixels remain,
poses and 3-D points unchanged, 2-D keypoints moved with the pixels) into
``CACHE/undistorted/<scene name>-<key>/`` (``images/``, ``sparse/``), and the scene is read from
there. The key hashes the model's files, each registered image's name, byte size and
modification time, the undistortion settings and the pycolmap version, so a changed model or
image makes a new copy and an unchanged scene is undistorted only once. ``CACHE`` is
``load_scene(cache_dir=...)``, else ``$RADIANT_CACHE_DIR``, else ``~/.cache/radiant``.

A copy is built in a temporary folder and renamed into place when complete, under a lock file,
so concurrent loads of one scene (devices of one run) build it once and never see half a copy.
"""

from __future__ import annotations

import fcntl
import hashlib
import json
import logging
import os
import shutil
import struct
import tempfile
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

from radiant._atomic import temporary_prefix
from radiant.data._common import image_size
from radiant.data.errors import SceneError

log = logging.getLogger(__name__)

UNDISTORTABLE_MODELS = {"SIMPLE_RADIAL": 3, "RADIAL": 3, "OPENCV": 4, "FULL_OPENCV": 4}
"""Camera models undistorted on load, with the index of their first distortion parameter."""
CACHE_VERSION = 1
"""Part of the key: bump when the copy's layout or the undistortion settings change."""
JPEG_QUALITY = 100
"""Quality of the undistorted JPEGs (PNG and other formats are written losslessly)."""


def default_cache_dir() -> Path:
    """``$RADIANT_CACHE_DIR``, else ``~/.cache/radiant``."""
    env = os.environ.get("RADIANT_CACHE_DIR")
    return Path(env) if env else Path.home() / ".cache" / "radiant"


def read_camera_models(model_dir: Path) -> dict[int, tuple[str, list[float]]]:
    """Camera id -> (model name, parameters) from ``cameras.bin`` or ``cameras.txt`` alone (cheap:
    the images and points are not read). The file is assumed well formed (the model checks of
    :mod:`radiant.data.colmap_text` / :mod:`radiant.data.colmap_binary` run before anything uses it)."""
    from radiant.data.colmap import model_format
    from radiant.data.colmap_text import camera_models

    models = camera_models()
    cameras: dict[int, tuple[str, list[float]]] = {}
    if model_format(model_dir) == "bin":
        by_id = {model_id: (name, len(params)) for name, (model_id, params) in models.items()}
        data = (model_dir / "cameras.bin").read_bytes()
        (n,) = struct.unpack_from("<Q", data, 0)
        pos = 8
        for _ in range(n):
            camera_id, model_id, _, _ = struct.unpack_from("<IiQQ", data, pos)
            name, n_params = by_id[model_id]
            pos += 24
            cameras[camera_id] = (name, list(struct.unpack_from(f"<{n_params}d", data, pos)))
            pos += 8 * n_params
        return cameras
    for line in (model_dir / "cameras.txt").read_text().splitlines():
        fields = line.split()
        if not fields or fields[0].startswith("#"):
            continue
        cameras[int(fields[0])] = (fields[1], [float(v) for v in fields[4:]])
    return cameras


def distorted_cameras(model_dir: Path) -> dict[int, str]:
    """Camera id -> model name of the cameras of ``model_dir`` that need undistorting: an
    :data:`UNDISTORTABLE_MODELS` model with a non-zero distortion parameter."""
    out: dict[int, str] = {}
    try:
        cameras = read_camera_models(model_dir)
    except (OSError, ValueError, KeyError, IndexError, struct.error):
        return {}  # a malformed cameras file: the model checks that follow report it by line or record
    for camera_id, (model, params) in cameras.items():
        first = UNDISTORTABLE_MODELS.get(model)
        if first is not None and any(v != 0.0 for v in params[first:]):
            out[camera_id] = model
    return out


def _cache_key(model_dir: Path, image_dir: Path, names: list[str]) -> str:
    import pycolmap

    h = hashlib.sha256()
    h.update(f"radiant-undistort {CACHE_VERSION} pycolmap {pycolmap.__version__} jpeg {JPEG_QUALITY}\n".encode())
    h.update(pycolmap.UndistortCameraOptions().summary().encode())
    for path in sorted(model_dir.iterdir()):
        if path.is_file() and path.suffix in (".bin", ".txt"):
            h.update(f"\n{path.name}\n".encode())
            with path.open("rb") as fh:
                for chunk in iter(lambda: fh.read(1 << 20), b""):
                    h.update(chunk)
    for name in sorted(names):
        st = (image_dir / name).stat()
        h.update(f"\n{name}\0{st.st_size}\0{st.st_mtime_ns}".encode())
    return h.hexdigest()[:20]


@contextmanager
def _locked(path: Path) -> Iterator[None]:
    path.parent.mkdir(parents=True, exist_ok=True)
    with path.open("a") as fh:
        fcntl.flock(fh, fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(fh, fcntl.LOCK_UN)


def _registered_images(model_dir: Path, image_dir: Path) -> tuple[list[str], int]:
    """Names of the model's registered images (each checked to exist with its camera's size) and
    the number of points. The model must already have passed the structure checks."""
    import pycolmap

    try:
        rec = pycolmap.Reconstruction(str(model_dir))
    except Exception as e:  # as in read_colmap_model: pycolmap's C++ checks surface as several types
        raise SceneError(model_dir, f"unreadable or inconsistent COLMAP model ({type(e).__name__}: {e})") from None
    if not image_dir.is_dir():
        raise SceneError(image_dir, "image folder is missing")
    names: list[str] = []
    missing: list[str] = []
    for image in rec.images.values():
        if not image.has_pose:
            continue
        path = image_dir / image.name
        if not path.is_file():
            missing.append(image.name)
            continue
        cam = rec.cameras[image.camera_id]
        w, h = image_size(path)
        if (w, h) != (cam.width, cam.height):
            raise SceneError(path, f"image is {w}x{h} but its camera says {cam.width}x{cam.height}")
        names.append(image.name)
    if missing:
        more = f" (and {len(missing) - 5} more)" if len(missing) > 5 else ""
        raise SceneError(image_dir, f"{len(missing)} image file(s) missing: {sorted(missing)[:5]}{more}")
    if not names:
        raise SceneError(model_dir, "scene has no cameras (no registered images)")
    return names, int(rec.num_points3D())


def undistorted_scene(
    root: Path, model_dir: Path, image_dir: Path, cache_dir: str | Path | None = None
) -> tuple[Path, Path]:
    """The model folder and image folder of the undistorted copy of the scene at ``root`` (COLMAP
    model ``model_dir``, images ``image_dir``), made now if the cache does not hold it yet."""
    from radiant.data.colmap import model_format
    from radiant.data.colmap_binary import check_binary_model
    from radiant.data.colmap_text import check_text_model

    if model_format(model_dir) == "txt":
        check_text_model(model_dir)
    else:
        check_binary_model(model_dir)
    names, n_points = _registered_images(model_dir, image_dir)
    key = _cache_key(model_dir, image_dir, names)
    cache = (Path(cache_dir) if cache_dir is not None else default_cache_dir()) / "undistorted"
    final = cache / f"{root.resolve().name or 'scene'}-{key}"
    models = sorted(set(distorted_cameras(model_dir).values()))
    if (final / "done.json").is_file():
        log.info("%s: distorted cameras (%s): using the undistorted copy cached at %s",
                 model_dir, ", ".join(models), final)
        return final / "sparse", final / "images"
    with _locked(cache / f".{final.name}.lock"):
        if (final / "done.json").is_file():  # another process made it while we waited
            log.info("%s: using the undistorted copy another process cached at %s", model_dir, final)
            return final / "sparse", final / "images"
        final.parent.mkdir(parents=True, exist_ok=True)
        tmp = Path(tempfile.mkdtemp(prefix=temporary_prefix(final), suffix=".tmp", dir=final.parent))
        try:
            undistort_model(model_dir, image_dir, names, tmp)
            (tmp / "done.json").write_text(json.dumps(
                {"source_model": str(model_dir.resolve()), "source_images": str(image_dir.resolve()),
                 "images": len(names), "points": n_points, "distorted_models": models, "key": key},
                indent=2) + "\n")
            if final.exists():  # an incomplete copy left by a killed process
                shutil.rmtree(final)
            os.replace(tmp, final)
        except BaseException:
            shutil.rmtree(tmp, ignore_errors=True)
            raise
    log.warning("%s: %d image(s) with distorted cameras (%s) undistorted to PINHOLE once; cached at %s",
                model_dir, len(names), ", ".join(models), final)
    return final / "sparse", final / "images"


def undistort_model(model_dir: Path, image_dir: Path, names: list[str], out: Path) -> None:
    """pycolmap's undistorter of the images ``names`` of the model ``model_dir`` into the new folder
    ``out``: ``images/`` (the same names) and ``sparse/`` (binary, PINHOLE cameras), nothing else."""
    import pycolmap

    previous = pycolmap.logging.minloglevel
    pycolmap.logging.minloglevel = int(pycolmap.logging.ERROR)
    try:
        pycolmap.undistort_images(
            str(out), str(model_dir), str(image_dir), image_names=names, output_type="COLMAP",
            copy_policy=pycolmap.FileCopyType.copy, jpeg_quality=JPEG_QUALITY,
            undistort_options=pycolmap.UndistortCameraOptions(),
        )
    except Exception as e:
        raise SceneError(model_dir, f"pycolmap could not undistort the model ({type(e).__name__}: {e})") from None
    finally:
        pycolmap.logging.minloglevel = previous
    for extra in out.iterdir():
        if extra.name not in ("images", "sparse"):
            shutil.rmtree(extra) if extra.is_dir() else extra.unlink()
    written = {p.relative_to(out / "images").as_posix() for p in (out / "images").rglob("*") if p.is_file()}
    lost = sorted(set(names) - written)
    if lost:
        raise SceneError(image_dir, f"pycolmap did not write undistorted images for {len(lost)} image(s): {lost[:5]}")
