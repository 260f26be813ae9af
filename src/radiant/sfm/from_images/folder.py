"""The folder of photos ``radiant scene from-images`` starts from: which files, readable, with GPS.

Photos are the image files directly in the folder (``.jpg``, ``.png``, ``.tif``, ... in any case;
sub-folders and other files are ignored), in name order. Each is opened with Pillow (its header:
format and size) and its EXIF GPS read; a file Pillow cannot open is an error naming it.
"""

from __future__ import annotations

import re
from collections import Counter
from dataclasses import dataclass
from pathlib import Path

from radiant._text import counted
from radiant.data.errors import SceneError
from radiant.sfm.from_images.gps import GpsFix, read_gps
from radiant.sfm.from_images.options import MIN_PHOTOS

PHOTO_EXTENSIONS = frozenset({".jpg", ".jpeg", ".png", ".tif", ".tiff", ".bmp", ".webp"})
_FRAME_NAME = re.compile(r"(?P<prefix>.*?)(?P<number>\d+)(?P<suffix>\.[^.]+)\Z")


@dataclass(frozen=True)
class Photo:
    name: str
    """File name inside the folder (the image's name in the scene)."""
    width: int
    height: int
    gps: GpsFix | None


def list_photos(folder: Path) -> list[Photo]:
    """The photos of ``folder`` in name order; SceneError for a missing folder, no photos, or
    files that are not readable images (all of them named)."""
    from PIL import Image, UnidentifiedImageError

    if not folder.is_dir():
        raise SceneError(folder, "image folder does not exist" if not folder.exists() else "not a folder")
    files = sorted(p for p in folder.iterdir() if p.is_file() and p.suffix.lower() in PHOTO_EXTENSIONS)
    if not files:
        # a scene-like folder holds its photos one level down (images/, as COLMAP lays them out)
        inside = sorted(d.name for d in folder.iterdir() if d.is_dir()
                        and any(f.is_file() and f.suffix.lower() in PHOTO_EXTENSIONS for f in d.iterdir()))
        hint = ""
        if inside:
            hint = f"; its subfolder {inside[0]}/ holds photos: pass --images {folder / inside[0]}"
        raise SceneError(folder, f"no images found (looked for {', '.join(sorted(PHOTO_EXTENSIONS))} files "
                                 f"directly in the folder){hint}")
    photos: list[Photo] = []
    bad: list[str] = []
    for path in files:
        try:
            with Image.open(path) as im:
                width, height = im.size
                im.verify()  # the structure Pillow can check without decoding
            photos.append(Photo(path.name, int(width), int(height), read_gps(path)))
        except (UnidentifiedImageError, OSError, SyntaxError, ValueError) as e:
            bad.append(f"{path.name} ({type(e).__name__}: {e})")
    if bad:
        more = f" (and {len(bad) - 10} more)" if len(bad) > 10 else ""
        raise SceneError(folder, f"{len(bad)} unreadable image file(s): {'; '.join(bad[:10])}{more}")
    if len(photos) < MIN_PHOTOS:
        names = ", ".join(p.name for p in photos)
        raise SceneError(folder, f"only {counted(len(photos), 'image')} ({names}): a scene needs at least "
                                 f"{MIN_PHOTOS} (the mapper keeps no model of fewer)")
    return photos


def video_like(names: list[str]) -> bool:
    """Whether ``names`` look like frames of a video: one prefix and extension around a number of
    one width, and the numbers, in name order, going up by one step (the commonest) at least 90 % of
    the time (``frame_00001.png``, ``frame_00002.png``, ... or every 5th frame)."""
    if len(names) < 3:
        return False
    parts = [_FRAME_NAME.match(n) for n in names]
    if any(m is None for m in parts):
        return False
    matched = [m for m in parts if m is not None]
    if len({(m["prefix"], m["suffix"].lower(), len(m["number"])) for m in matched}) != 1:
        return False
    numbers = sorted(int(m["number"]) for m in matched)
    steps = [b - a for a, b in zip(numbers, numbers[1:], strict=False)]
    step, count = Counter(steps).most_common(1)[0]
    return step > 0 and count >= 0.9 * len(steps)
