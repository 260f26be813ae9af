"""Image loading for a scene: decode, composite alpha, downscale, cache.

``ImageLoader(scene, downscale=4)`` serves the scene's images at a quarter of their size
(the paper trains Mill-19 at 1/4) together with cameras whose intrinsics match. Pixels go
through one path: decode → RGB (grey replicated; alpha composited on ``scene.background``
as ``rgb·a + bg·(1-a)``) → 8-bit → box-filter resize (each output pixel is the area-weighted
mean of the input pixels it covers) → float32 in [0, 1]. Results are cached in memory
(least-recently-used, bounded in bytes) and, with ``cache_dir``, on disk as ``.npy`` files
keyed by source file, size, modification time, target size and background.
"""

from __future__ import annotations

import hashlib
from collections import OrderedDict
from pathlib import Path

import numpy as np

from radiant._atomic import atomic_path
from radiant.data.camera import Camera
from radiant.data.errors import SceneError
from radiant.data.scene import Scene


class ImageLoader:
    """The images of ``scene`` by camera name, downscaled by ``downscale`` (>= 1; 4 = quarter size).

    ``memory_cache_bytes`` bounds the in-memory cache (uint8 images; 0 disables it).
    Only names of the scene's cameras can be loaded, so no path outside the scene is ever read.
    """

    def __init__(
        self,
        scene: Scene,
        downscale: float = 1.0,
        cache_dir: str | Path | None = None,
        memory_cache_bytes: int = 1 << 30,
    ) -> None:
        if not (np.isfinite(downscale) and downscale >= 1.0):
            raise ValueError(f"downscale must be a finite factor >= 1 (4 = quarter size), got {downscale}")
        if memory_cache_bytes < 0:
            raise ValueError(f"memory_cache_bytes must be >= 0, got {memory_cache_bytes}")
        self.scene = scene
        self.downscale = float(downscale)
        self.cache_dir = Path(cache_dir) if cache_dir is not None else None
        self.memory_cache_bytes = int(memory_cache_bytes)
        self._cache: OrderedDict[str, np.ndarray] = OrderedDict()  # name -> [H, W, 3] u8
        self._cached_bytes = 0
        self._cameras: dict[str, Camera] = {}
        self.decodes = 0
        """How many images were decoded from their source files (the rest came from a cache)."""

    # ----------------------------------------------------------------- cameras
    @property
    def names(self) -> list[str]:
        return self.scene.names

    def camera(self, name: str) -> Camera:
        """The camera of image ``name`` for the loaded (downscaled) image size."""
        cam = self._cameras.get(name)
        if cam is None:
            full = self.scene.camera(name)
            cam = full if self.downscale == 1.0 else full.scaled(1.0 / self.downscale)
            self._cameras[name] = cam
        return cam

    def cameras(self, names: list[str] | None = None) -> list[Camera]:
        return [self.camera(n) for n in (self.scene.names if names is None else names)]

    def path(self, name: str) -> Path:
        """Source file of image ``name`` (ValueError for a name not in the scene)."""
        self.scene.camera(name)
        return self.scene.image_dir / name

    # ------------------------------------------------------------------ pixels
    def load(self, name: str) -> np.ndarray:
        """Image ``name`` as float32 [H, W, 3] in [0, 1] at the loader's size (a fresh array)."""
        return self.load_uint8(name).astype(np.float32) / np.float32(255.0)

    def load_uint8(self, name: str) -> np.ndarray:
        """Image ``name`` as uint8 [H, W, 3] at the loader's size (a fresh array)."""
        cached = self._cache.get(name)
        if cached is not None:
            self._cache.move_to_end(name)
            return cached.copy()
        cam = self.camera(name)
        src = self.path(name)
        disk = self._disk_path(src, cam) if self.cache_dir is not None else None
        img = _read_npy(disk, (cam.height, cam.width, 3)) if disk is not None else None
        if img is None:
            img = self._decode(src, cam)
            if disk is not None:
                _write_npy_atomic(disk, img)
        self._remember(name, img)
        return img.copy()

    def clear_cache(self) -> None:
        """Forget the in-memory cache (the on-disk cache stays)."""
        self._cache.clear()
        self._cached_bytes = 0

    # --------------------------------------------------------------- internals
    def _decode(self, src: Path, cam: Camera) -> np.ndarray:
        from PIL import Image, UnidentifiedImageError

        full = self.scene.camera(cam.name)
        try:
            with Image.open(src) as im:
                if im.size != (full.width, full.height):
                    raise SceneError(src, f"image is {im.size[0]}x{im.size[1]} but its camera says "
                                          f"{full.width}x{full.height}")
                rgb = to_rgb_uint8(im, self.scene.background)
        except FileNotFoundError:
            raise SceneError(src, "image file is missing") from None
        except (UnidentifiedImageError, OSError) as e:
            raise SceneError(src, f"not a readable image ({e})") from None
        self.decodes += 1
        if (cam.width, cam.height) != (full.width, full.height):
            rgb = box_resize(rgb, cam.width, cam.height)
        return np.ascontiguousarray(rgb, dtype=np.uint8)

    def _remember(self, name: str, img: np.ndarray) -> None:
        if img.nbytes > self.memory_cache_bytes:
            return
        self._cache[name] = img
        self._cached_bytes += img.nbytes
        while self._cached_bytes > self.memory_cache_bytes:
            _, old = self._cache.popitem(last=False)
            self._cached_bytes -= old.nbytes

    def _disk_path(self, src: Path, cam: Camera) -> Path:
        assert self.cache_dir is not None
        try:
            st = src.stat()
        except FileNotFoundError:
            raise SceneError(src, "image file is missing") from None
        key = f"{src.resolve()}|{st.st_size}|{st.st_mtime_ns}|{cam.width}x{cam.height}|{self.scene.background}"
        digest = hashlib.sha256(key.encode()).hexdigest()[:20]
        return self.cache_dir / f"{Path(cam.name).stem}-{digest}.npy"


def box_resize(rgb: np.ndarray, width: int, height: int) -> np.ndarray:  # [H, W, 3] u8 -> [height, width, 3] u8
    """Area-average resize: each output pixel is the mean of the input area it covers, computed
    per channel in float32 (PIL's 8-bit path rounds in fixed point, off by up to one level)."""
    from PIL import Image

    out = np.empty((height, width, 3), np.float32)
    for c in range(3):
        ch = Image.fromarray(np.ascontiguousarray(rgb[..., c], dtype=np.float32), mode="F")
        out[..., c] = np.asarray(ch.resize((width, height), Image.Resampling.BOX))
    return np.round(np.clip(out, 0.0, 255.0)).astype(np.uint8)


def to_rgb_uint8(im: object, background: tuple[float, float, float]) -> np.ndarray:
    """A PIL image as uint8 [H, W, 3]: grey is replicated, alpha (RGBA, LA, palette with
    transparency) is composited on ``background`` (RGB in [0, 1]); 16-bit grey is scaled
    from 0..65535, float grey clipped to [0, 1]."""
    from PIL import Image

    assert isinstance(im, Image.Image)
    mode = im.mode
    if mode in ("I;16", "I;16B", "I;16L", "I"):  # 16-bit grey (PIL opens 16-bit PNGs as I;16 or I)
        arr = np.asarray(im, dtype=np.float64) / 65535.0
        g = np.round(np.clip(arr, 0.0, 1.0) * 255.0).astype(np.uint8)
        return np.repeat(g[..., None], 3, axis=2)
    if mode == "F":
        g = np.round(np.clip(np.asarray(im, dtype=np.float64), 0.0, 1.0) * 255.0).astype(np.uint8)
        return np.repeat(g[..., None], 3, axis=2)
    has_alpha = mode in ("RGBA", "LA", "RGBa", "La", "PA") or (mode == "P" and "transparency" in im.info)
    if not has_alpha:
        return np.asarray(im.convert("RGB"), dtype=np.uint8)
    rgba = np.asarray(im.convert("RGBA"), dtype=np.float32) / np.float32(255.0)
    a = rgba[..., 3:4]
    bg = np.asarray(background, dtype=np.float32).reshape(1, 1, 3)
    out = rgba[..., :3] * a + bg * (1.0 - a)
    return np.round(np.clip(out, 0.0, 1.0) * 255.0).astype(np.uint8)


def _read_npy(path: Path, shape: tuple[int, int, int]) -> np.ndarray | None:
    """A cached image, or None if absent or unusable (it is then rebuilt)."""
    if not path.is_file():
        return None
    try:
        arr = np.load(path, allow_pickle=False)
    except (OSError, ValueError):
        return None
    if arr.dtype != np.uint8 or arr.shape != shape:
        return None
    return arr


def _write_npy_atomic(path: Path, arr: np.ndarray) -> None:
    with atomic_path(path) as tmp, open(tmp, "wb") as f:
        np.save(f, arr, allow_pickle=False)
