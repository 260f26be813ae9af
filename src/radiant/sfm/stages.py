"""The pycolmap stages of a device's SfM with known poses, one function each.

All of them work in one private folder (``root``): the images as PNG (:func:`write_images`), a
COLMAP database with SIFT features and our intrinsics (:func:`extract_features`), a reconstruction
holding our cameras and poses (:func:`known_pose_reconstruction`), matches with verified two-view
geometries (:func:`match`: COLMAP's matcher with RANSAC, or matches guided by the known epipolar
geometry) and the points triangulated with the poses held fixed (:func:`triangulate`). Filtering
and colouring the points is :mod:`radiant.sfm.export`.
"""

from __future__ import annotations

from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
from PIL import Image

from radiant.data import Camera
from radiant.sfm.guided import (
    fundamental_matrix,
    match_pair,
    normalized_descriptors,
    relative_pose,
    select_pairs,
)
from radiant.sfm.options import SfMOptions

if TYPE_CHECKING:  # pycolmap is imported where it is used: importing radiant.sfm stays cheap
    import pycolmap

MIN_PAIR_MATCHES = 15
"""Pose-guided matches a pair needs to count (COLMAP's default minimum of verified inliers)."""


@contextmanager
def quiet_colmap(verbose: bool) -> Iterator[None]:
    """Silence COLMAP's glog lines for the duration (process-global, restored afterwards) unless
    ``verbose``: its INFO lines, and its ERROR ones too, which name failures our callers handle and
    report in their own words (a mapper that made no model is a fallback to random points on a
    device and an error naming the folder in ``scene from-images``; its "Failed to create any sparse
    model" passed ``--quiet`` until session 17)."""
    import pycolmap

    previous = pycolmap.logging.minloglevel
    if not verbose:
        pycolmap.logging.minloglevel = int(pycolmap.logging.FATAL)
    try:
        yield
    finally:
        pycolmap.logging.minloglevel = previous


def _to_uint8(image: np.ndarray) -> np.ndarray:  # [H, W, 3] -> [H, W, 3] uint8
    if image.dtype == np.uint8:
        return np.ascontiguousarray(image)
    return np.clip(np.rint(image.astype(np.float64) * 255.0), 0, 255).astype(np.uint8)


def write_images(image_dir: Path, images: Sequence[np.ndarray]) -> list[str]:
    """Write ``images`` as PNG files ``000000.png``, ... into ``image_dir``; their names."""
    names = [f"{i:06d}.png" for i in range(len(images))]
    image_dir.mkdir(parents=True, exist_ok=True)
    for name, image in zip(names, images, strict=True):
        Image.fromarray(_to_uint8(image)).save(image_dir / name, format="PNG", compress_level=1)
    return names


def extract_features(
    database_path: Path,
    image_dir: Path,
    names: Sequence[str],
    cameras: Sequence[Camera],
    matcher: str,
    options: SfMOptions,
) -> tuple[list[int], list[int], int]:
    """SIFT on the CPU into a new database at ``database_path``, one PINHOLE camera per image set to
    our intrinsics (and, for spatial matching, each image's known centre as its pose prior):
    (database image id, database camera id) of each image, and the number of keypoints."""
    import pycolmap

    reader = pycolmap.ImageReaderOptions()
    reader.camera_model = "PINHOLE"
    extraction = pycolmap.FeatureExtractionOptions()
    extraction.num_threads = options.threads
    extraction.max_image_size = options.max_image_size
    extraction.sift.max_num_features = options.max_features
    extraction.use_gpu = False
    pycolmap.extract_features(
        database_path,
        image_dir,
        image_names=list(names),
        camera_mode=pycolmap.CameraMode.PER_IMAGE,
        reader_options=reader,
        extraction_options=extraction,
        device=pycolmap.Device.cpu,
    )
    image_ids: list[int] = []
    camera_ids: list[int] = []
    n_features = 0
    db = pycolmap.Database.open(database_path)
    try:
        db_images = {img.name: img for img in db.read_all_images()}
        assert set(db_images) == set(names), "pycolmap did not import every image"
        for name, cam in zip(names, cameras, strict=True):
            db_image = db_images[name]
            db_camera = db.read_camera(db_image.camera_id)
            db_camera.params = [cam.K[0, 0], cam.K[1, 1], cam.K[0, 2], cam.K[1, 2]]
            db_camera.has_prior_focal_length = True  # known intrinsics: calibrated two-view geometry
            db.update_camera(db_camera)
            n_features += db.num_keypoints_for_image(db_image.image_id)
            if matcher == "spatial":
                prior = pycolmap.PosePrior(
                    position=cam.center,
                    coordinate_system=pycolmap.PosePriorCoordinateSystem.CARTESIAN,
                    corr_data_id=pycolmap.data_t(
                        pycolmap.sensor_t(pycolmap.SensorType.CAMERA, db_image.camera_id), db_image.image_id
                    ),
                )
                db.write_pose_prior(prior)
            image_ids.append(int(db_image.image_id))
            camera_ids.append(int(db_image.camera_id))
    finally:
        db.close()
    return image_ids, camera_ids, n_features


def known_pose_reconstruction(
    database_path: Path, names: Sequence[str], cameras: Sequence[Camera], image_ids: Sequence[int],
    camera_ids: Sequence[int],
) -> pycolmap.Reconstruction:
    """A reconstruction holding the database's cameras and our poses, with the database's ids."""
    import pycolmap

    reconstruction = pycolmap.Reconstruction()
    db = pycolmap.Database.open(database_path)
    try:
        for name, cam, image_id, camera_id in zip(names, cameras, image_ids, camera_ids, strict=True):
            reconstruction.add_camera_with_trivial_rig(db.read_camera(camera_id))
            colmap_image = pycolmap.Image(name=name, camera_id=camera_id, image_id=image_id)
            reconstruction.add_image_with_trivial_frame(colmap_image, pycolmap.Rigid3d(cam.viewmat[:3, :4]))
    finally:
        db.close()
    return reconstruction


def colmap_match(database_path: Path, n_images: int, matcher: str, options: SfMOptions) -> None:
    """COLMAP's matching (ratio test, cross-check) and RANSAC two-view verification, into the database.

    ``spatial`` pairs each image with its nearest neighbours by the database's CARTESIAN pose
    priors (metres or scene units; also what ``radiant scene from-images`` writes from EXIF GPS)."""
    import pycolmap

    matching = pycolmap.FeatureMatchingOptions()
    matching.num_threads = options.threads
    matching.use_gpu = False
    verification = pycolmap.TwoViewGeometryOptions()
    verification.ransac.random_seed = options.seed
    if matcher == "exhaustive":
        pycolmap.match_exhaustive(
            database_path, matching_options=matching, verification_options=verification, device=pycolmap.Device.cpu
        )
    elif matcher == "spatial":
        pairing = pycolmap.SpatialPairingOptions()
        pairing.ignore_z = False  # our centres are metric 3D positions, not GPS
        pairing.max_num_neighbors = min(options.spatial_neighbors, n_images - 1)
        pairing.max_distance = 1e30  # neighbours by count only; scene units are arbitrary
        pairing.num_threads = options.threads
        pycolmap.match_spatial(
            database_path,
            matching_options=matching,
            pairing_options=pairing,
            verification_options=verification,
            device=pycolmap.Device.cpu,
        )
    else:
        pairing_seq = pycolmap.SequentialPairingOptions()
        pairing_seq.overlap = options.sequential_overlap
        pairing_seq.num_threads = options.threads
        pycolmap.match_sequential(
            database_path,
            matching_options=matching,
            pairing_options=pairing_seq,
            verification_options=verification,
            device=pycolmap.Device.cpu,
        )


def _guided_match(
    database_path: Path,
    cameras: Sequence[Camera],
    image_ids: Sequence[int],  # pycolmap image id of each camera
    matcher: str,
    options: SfMOptions,
) -> None:
    """Pose-guided matches (``radiant.sfm.guided``) written to the database as verified two-view geometries."""
    import pycolmap

    db = pycolmap.Database.open(database_path)
    try:
        keypoints = [np.asarray(db.read_keypoints(image_id))[:, :2].astype(np.float64) for image_id in image_ids]
        descriptors = [normalized_descriptors(np.asarray(db.read_descriptors(image_id).data)) for image_id in image_ids]
        pairs = select_pairs(cameras, matcher, spatial_neighbors=options.spatial_neighbors,
                             sequential_overlap=options.sequential_overlap)
        for i, j in pairs:
            if image_ids[i] > image_ids[j]:  # COLMAP keys pairs by (smaller id, larger id)
                i, j = j, i
            matches = match_pair(
                cameras[i],
                cameras[j],
                keypoints[i],
                keypoints[j],
                descriptors[i],
                descriptors[j],
                max_epipolar_error=options.max_epipolar_error,
            )
            if matches.shape[0] < MIN_PAIR_MATCHES:
                continue
            as_u32 = matches.astype(np.uint32)
            db.write_matches(image_ids[i], image_ids[j], as_u32)
            geometry = pycolmap.TwoViewGeometry()
            geometry.config = pycolmap.TwoViewGeometryConfiguration.CALIBRATED
            geometry.inlier_matches = as_u32
            geometry.F = fundamental_matrix(cameras[i], cameras[j])
            R, t = relative_pose(cameras[i], cameras[j])
            geometry.cam2_from_cam1 = pycolmap.Rigid3d(np.hstack([R, t[:, None]]))
            db.write_two_view_geometry(image_ids[i], image_ids[j], geometry)
    finally:
        db.close()


def match(
    database_path: Path,
    cameras: Sequence[Camera],
    image_ids: Sequence[int],
    matcher: str,
    matching: str,
    options: SfMOptions,
) -> tuple[int, int]:
    """Replace the database's matches by ``matching`` ones (``"colmap"`` or ``"guided"``) over the
    ``matcher``'s pairs: (pairs with a verified two-view geometry, verified matches over them)."""
    import pycolmap

    db = pycolmap.Database.open(database_path)
    try:
        db.clear_two_view_geometries()  # a retry starts from clean matches
        db.clear_matches()
    finally:
        db.close()
    if matching == "guided":
        _guided_match(database_path, cameras, image_ids, matcher, options)
    else:
        colmap_match(database_path, len(cameras), matcher, options)
    return verified_pairs(database_path)


def verified_pairs(database_path: Path) -> tuple[int, int]:
    """(Image pairs with a verified two-view geometry, verified matches over them) in the database."""
    import pycolmap

    n_pairs = n_matches = 0
    db = pycolmap.Database.open(database_path)
    try:
        _, geometries = db.read_two_view_geometries()
        for geometry in geometries:
            n_inliers = len(geometry.inlier_matches)
            if n_inliers > 0:
                n_pairs += 1
                n_matches += n_inliers
    finally:
        db.close()
    return n_pairs, n_matches


def triangulate(
    reconstruction: pycolmap.Reconstruction,  # with our cameras and poses
    database_path: Path,
    image_dir: Path,
    output_path: Path,
    track_length: int,
    options: SfMOptions,
) -> pycolmap.Reconstruction:
    """Points triangulated from the database's verified matches with the poses fixed (pycolmap's
    bundle adjustment here moves only points); two-view tracks are ignored when ``track_length``
    asks for more views."""
    import pycolmap

    pipeline = pycolmap.IncrementalPipelineOptions()
    pipeline.num_threads = options.threads
    pipeline.random_seed = options.seed
    pipeline.extract_colors = False  # we colour from the arrays, averaged over each track
    pipeline.mapper.filter_max_reproj_error = options.max_reproj_error
    pipeline.triangulation.ignore_two_view_tracks = track_length > 2
    pipeline.triangulation.random_seed = options.seed
    return pycolmap.triangulate_points(
        reconstruction, database_path, image_dir, output_path, clear_points=True, options=pipeline
    )
