"""``load_scene``: read a scene folder in any supported layout into a :class:`Scene`.

Layouts, tried in this order (or named with ``layout=``):

* ``colmap``: ``sparse/0/``, ``sparse/`` or the folder itself holding ``cameras``/``images``/
  ``points3D`` ``.bin`` or ``.txt``; images in ``images/``.
* ``transforms``: ``transforms.json`` (nerfstudio / instant-ngp); ``path`` may also be the
  json file itself.
* ``meganerf``: ``train/`` and ``val/`` with ``metadata/*.pt`` and ``rgbs/``, ``coordinates.pt``.
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from radiant.data._common import check_images
from radiant.data.camera import Camera
from radiant.data.errors import SceneError
from radiant.data.ground import estimate_up, normalize_up
from radiant.data.scene import Scene, default_test_names

LAYOUTS = ("colmap", "transforms", "meganerf")
UpSpec = str | Sequence[float] | np.ndarray | None
AXES = {"+x": (1, 0, 0), "-x": (-1, 0, 0), "+y": (0, 1, 0), "-y": (0, -1, 0), "+z": (0, 0, 1), "-z": (0, 0, -1)}


def detect_layout(root: Path) -> str:
    """Name of the layout of scene folder ``root``; SceneError if none matches."""
    from radiant.data.colmap import find_model_dir
    from radiant.data.meganerf import is_meganerf

    if root.is_file() and root.suffix == ".json":
        return "transforms"
    if not root.is_dir():
        raise SceneError(root, "is a file, not a scene folder (or a transforms .json)" if root.exists()
                         else "scene folder does not exist")
    if find_model_dir(root) is not None:
        return "colmap"
    if (root / "transforms.json").is_file():
        return "transforms"
    if is_meganerf(root):
        return "meganerf"
    raise SceneError(
        root,
        "no scene found: expected a COLMAP model (sparse/0/ or sparse/ with cameras, images, points3D "
        ".bin/.txt), a transforms.json, or a Mega-NeRF layout (train/metadata, train/rgbs, coordinates.pt)",
    )


def load_scene(
    path: str | Path,
    *,
    up: UpSpec = None,
    test_every: int = 8,
    layout: str | None = None,
    cache_dir: str | Path | None = None,
) -> Scene:
    """Read the scene at ``path``.

    ``up``: None for the layout's default (+z for COLMAP and transforms.json, -x for
    Mega-NeRF's down-right-back frame), ``"estimate"`` for the normal of the plane fitted to
    the camera centres, oriented so the cameras look down on average (aerial captures), an
    axis name (``"+z"``, ``"-y"``, ...) or a 3-vector.

    Test split: ``split.json`` (``{"test": [names]}``) or ``test.txt`` (one name per line) at
    the scene root if present, else the layout's own (transforms.json ``test_filenames`` or
    ``val_filenames``; Mega-NeRF ``val/``), else every ``test_every``-th image by name
    (``test_every=0``: no test views).

    A COLMAP model with distorted cameras (``SIMPLE_RADIAL``, ``RADIAL``, ``OPENCV``,
    ``FULL_OPENCV``) is undistorted once into ``cache_dir`` (default ``$RADIANT_CACHE_DIR``, else
    ``~/.cache/radiant``) and read from there (:mod:`radiant.data.undistort`): the scene's
    ``image_dir`` is then the cached copy's.

    Every image is checked to exist and to have its camera's size (from its header).
    Raises :class:`SceneError` (a ValueError) naming the file and the problem.
    """
    root = Path(path)
    if not root.exists():
        raise SceneError(root, "scene folder does not exist")
    kind = layout or detect_layout(root)
    if kind not in LAYOUTS:
        raise ValueError(f"unknown scene layout {layout!r}; expected one of {LAYOUTS}")
    if test_every < 0:
        raise ValueError(f"test_every must be >= 0, got {test_every}")

    points = np.zeros((0, 3), np.float32)
    colors = np.zeros((0, 3), np.uint8)
    own_test: frozenset[str] | None = None
    if kind == "colmap":
        from radiant.data.colmap import find_model_dir, read_colmap_model

        model_dir = find_model_dir(root)
        if model_dir is None:
            raise SceneError(root / "sparse" / "0", "COLMAP model is missing (cameras, images, points3D .bin/.txt)")
        image_dir = root / "images"
        from radiant.data.undistort import distorted_cameras, undistorted_scene

        if distorted_cameras(model_dir):
            model_dir, image_dir = undistorted_scene(root, model_dir, image_dir, cache_dir)
        cameras, points, colors = read_colmap_model(model_dir)
        default_up = np.array([0.0, 0.0, 1.0])
        source = model_dir
    elif kind == "transforms":
        from radiant.data.transforms import read_transforms

        json_path = root if root.is_file() else root / "transforms.json"
        cameras, image_dir, points, colors, own_test = read_transforms(json_path)
        root = json_path.parent
        default_up = np.array([0.0, 0.0, 1.0])
        source = json_path
    else:
        from radiant.data.meganerf import MEGANERF_UP, read_meganerf

        cameras, own_test = read_meganerf(root)
        image_dir = root
        default_up = MEGANERF_UP
        source = root

    if not cameras:
        raise SceneError(source, "scene has no cameras (no registered images)")
    names = [c.name for c in cameras]
    if len(set(names)) != len(names):
        dup = sorted({n for n in names if names.count(n) > 1})
        raise SceneError(source, f"duplicate image names: {dup[:5]}")
    check_images(cameras, image_dir)

    test = test_split(root, names, own_test, test_every)
    return Scene(root=root, cameras=cameras, image_dir=image_dir, points=points, point_colors=colors,
                 up=resolve_up(up, cameras, default_up), test_names=test)


def resolve_up(up: UpSpec, cameras: list[Camera], default: np.ndarray) -> np.ndarray:
    """The unit up vector [3] for an ``up`` argument of :func:`load_scene`."""
    if up is None:
        return normalize_up(default)
    if isinstance(up, str):
        if up == "estimate":
            return estimate_aerial_up(cameras)
        if up in AXES:
            return normalize_up(AXES[up])
        try:
            return normalize_up([float(x) for x in up.split(",")])
        except ValueError:
            raise ValueError(f"up must be 'estimate', an axis {sorted(AXES)} or 'x,y,z', got {up!r}") from None
    return normalize_up(np.asarray(up, dtype=np.float64))


def estimate_aerial_up(cameras: list[Camera]) -> np.ndarray:
    """Normal of the plane through the camera centres, signed so the mean viewing direction
    points against it (cameras look down)."""
    return estimate_up(np.stack([c.center for c in cameras]), np.stack([c.forward for c in cameras]))


def test_split(root: Path, names: Sequence[str], own_test: frozenset[str] | None = None,
               test_every: int = 8) -> frozenset[str]:
    """The test views of the scene at ``root`` with images ``names``: its ``split.json`` or
    ``test.txt``, else the layout's own split (``own_test``), else every ``test_every``-th image by
    name (none for 0)."""
    test = read_split_file(root, set(names))
    if test is not None:
        return test
    if own_test is not None:
        return own_test
    return default_test_names(list(names), test_every) if test_every else frozenset()


def read_split_file(root: Path, names: set[str]) -> frozenset[str] | None:
    """Test names from ``root/split.json`` or ``root/test.txt``; None if neither exists."""
    split_json = root / "split.json"
    test_txt = root / "test.txt"
    if split_json.is_file():
        try:
            data = json.loads(split_json.read_text())
        except (OSError, UnicodeDecodeError, json.JSONDecodeError) as e:
            raise SceneError(split_json, f"not a readable JSON file ({e})") from None
        if not isinstance(data, dict) or not isinstance(data.get("test"), list):
            raise SceneError(split_json, "expected an object with a 'test' list of image names")
        listed, src = [str(n) for n in data["test"]], split_json
    elif test_txt.is_file():
        lines = test_txt.read_text().splitlines()
        listed, src = [s.strip() for s in lines if s.strip() and not s.strip().startswith("#")], test_txt
    else:
        return None
    unknown = sorted(set(listed) - names)
    if unknown:
        raise SceneError(src, f"names images that are not in the scene: {unknown[:5]}")
    return frozenset(listed)
