"""The pycolmap stages of SfM with unknown poses: features, GPS priors, matching, incremental mapping.

Matching is the device SfM's (:func:`radiant.sfm.stages.colmap_match`: COLMAP's matcher and RANSAC
verification over exhaustive, spatial or sequential pairs); spatial pairs come from the
east-north-up GPS positions written here as CARTESIAN pose priors.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from radiant.data.errors import SceneError
from radiant.sfm.from_images.options import MIN_PHOTOS, FromImagesOptions

if TYPE_CHECKING:
    import pycolmap


def extract_features(database_path: Path, image_dir: Path, names: Sequence[str],
                     options: FromImagesOptions) -> tuple[dict[str, int], int]:
    """SIFT on the CPU into a new database: (keypoints per photo, number of cameras). A photo
    pycolmap could not read is an error naming it."""
    import pycolmap

    reader = pycolmap.ImageReaderOptions()
    reader.camera_model = options.camera_model
    extraction = pycolmap.FeatureExtractionOptions()
    extraction.num_threads = options.num_threads or -1
    extraction.max_image_size = options.max_image_size
    extraction.sift.max_num_features = options.max_features
    extraction.use_gpu = False
    mode = {"auto": pycolmap.CameraMode.AUTO, "single": pycolmap.CameraMode.SINGLE,
            "per_image": pycolmap.CameraMode.PER_IMAGE}[options.camera_mode]
    try:
        pycolmap.extract_features(database_path, image_dir, image_names=list(names), camera_mode=mode,
                                  reader_options=reader, extraction_options=extraction, device=pycolmap.Device.cpu)
    except Exception as e:  # pycolmap's C++ checks (e.g. one camera for photos of two sizes)
        raise SceneError(image_dir, f"feature extraction failed ({type(e).__name__}: {e})") from None
    db = pycolmap.Database.open(database_path)
    try:
        keypoints = {img.name: int(db.num_keypoints_for_image(img.image_id)) for img in db.read_all_images()}
        n_cameras = int(db.num_cameras())
    finally:
        db.close()
    unread = [n for n in names if n not in keypoints]
    if unread:
        hint = "--camera-mode per_image" if options.camera_mode != "per_image" else "converting them to PNG"
        raise SceneError(image_dir, f"pycolmap could not read {len(unread)} photo(s): {unread[:10]} (it skips a file "
                                    "it cannot decode, and a photo whose size differs from the other photos of its "
                                    f"camera: try {hint})")
    return keypoints, n_cameras


def write_position_priors(database_path: Path, positions: Mapping[str, np.ndarray]) -> None:
    """Replace the database's pose priors by ``positions`` (photo name -> east-north-up metres [3])
    as CARTESIAN position priors (what spatial pairing reads)."""
    import pycolmap

    db = pycolmap.Database.open(database_path)
    try:
        db.clear_pose_priors()  # whatever pycolmap took from EXIF itself: ours are metres
        for image in db.read_all_images():
            if image.name not in positions:
                continue
            db.write_pose_prior(pycolmap.PosePrior(
                position=np.asarray(positions[image.name], np.float64),
                coordinate_system=pycolmap.PosePriorCoordinateSystem.CARTESIAN,
                corr_data_id=pycolmap.data_t(pycolmap.sensor_t(pycolmap.SensorType.CAMERA, image.camera_id),
                                             image.image_id),
            ))
    finally:
        db.close()


def incremental_mapping(database_path: Path, image_dir: Path, output_path: Path, options: FromImagesOptions,
                        on_image: Callable[[int], None] | None = None) -> list[pycolmap.Reconstruction]:
    """COLMAP's incremental mapper: every model it made, largest first (``on_image(k)`` after the
    k-th registration)."""
    import pycolmap

    pipeline = pycolmap.IncrementalPipelineOptions()
    pipeline.num_threads = options.num_threads or -1
    pipeline.random_seed = options.seed
    pipeline.min_model_size = MIN_PHOTOS
    pipeline.multiple_models = True
    pipeline.extract_colors = True
    count = [0]

    def next_image() -> None:
        count[0] += 1
        if on_image is not None:
            on_image(count[0])

    output_path.mkdir(parents=True, exist_ok=True)
    try:
        models = pycolmap.incremental_mapping(database_path, image_dir, output_path, options=pipeline,
                                              next_image_callback=next_image)
    except Exception as e:
        raise SceneError(image_dir, f"incremental mapping failed ({type(e).__name__}: {e})") from None
    return sorted(models.values(), key=lambda r: -int(r.num_reg_images()))


def registered_names(reconstruction: pycolmap.Reconstruction) -> list[str]:
    return sorted(img.name for img in reconstruction.images.values() if img.has_pose)


def camera_summary(reconstruction: pycolmap.Reconstruction) -> list[dict[str, object]]:
    """Per camera of the model: model, size, parameters and how many registered photos use it."""
    uses: dict[int, int] = {}
    for img in reconstruction.images.values():
        if img.has_pose:
            uses[int(img.camera_id)] = uses.get(int(img.camera_id), 0) + 1
    return [{"id": int(cid), "model": cam.model.name, "width": int(cam.width), "height": int(cam.height),
             "params": [float(v) for v in cam.params], "images": uses.get(int(cid), 0)}
            for cid, cam in sorted(reconstruction.cameras.items())]
