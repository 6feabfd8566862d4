"""Two frames: the relative pose from the pair's essential matrix, for clips COLMAP's mappers cannot map.

pycolmap's incremental mapper keeps no model of two images whose initial pair fails its checks (a rectified
stereo pair at 3 deg of parallax: "bad initial pair" at every relaxation), and its global mapper discards
every model with fewer than three frames. A two-frame clip (a stereo pair, two photos) instead gets its
second camera from the verified matches: LO-RANSAC on the essential matrix with the clip's cameras
(pycolmap's ``estimate_relative_pose``, tangent Sampson error, refined over its inliers), then triangulation and bundle adjustment as
for any given poses (:func:`stages.sfm.posed.reconstruct_from_poses`). The scale is arbitrary (unit
baseline before adjustment), as for any monocular reconstruction.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import pycolmap

from stages.matches.io import MatchesData
from stages.sfm.init import Initialisation, InitialiserError


def two_view_initialisation(
    data: MatchesData,
    cameras: Sequence[pycolmap.Camera],
    min_inliers: int = 15,
    max_error_px: float = 2.0,
    seed: int = 0,
) -> Initialisation:
    """Cameras of a two-frame clip: frame 0 at the origin, frame 1 at ``cam1_from_cam0`` with a unit baseline.
    ``cameras``: one shared camera or one per frame (COLMAP convention); with an estimated focal length
    the pose is only as good as its prior, which bundle adjustment then refines. ``max_error_px``: RANSAC
    threshold. Raises :class:`InitialiserError` without a verified pair of ``min_inliers`` inliers."""
    if len(data.frames) != 2:
        raise ValueError(f"two_view_initialisation needs 2 frames, got {len(data.frames)}")
    m = data.matches.get((0, 1))
    if m is None or len(m) < min_inliers:
        raise InitialiserError(f"the two frames share {0 if m is None else len(m)} verified matches (< {min_inliers})")
    cam0, cam1 = (cameras[0], cameras[0]) if len(cameras) == 1 else (cameras[0], cameras[1])
    p0 = data.keypoints[0][m[:, 0]].astype(np.float64)
    p1 = data.keypoints[1][m[:, 1]].astype(np.float64)
    opts = pycolmap.RANSACOptions()
    opts.max_error = max_error_px
    opts.random_seed = seed
    found = pycolmap.estimate_relative_pose(cam0, p0, cam1, p1, opts)
    if found is None or int(np.sum(found["inlier_mask"])) < min_inliers:
        raise InitialiserError("no relative pose explains the two frames' matches")
    inliers = np.asarray(found["inlier_mask"], dtype=bool).reshape(-1, 1)
    refined = pycolmap.refine_relative_pose(found["cam2_from_cam1"], cam0, p0, cam1, p1, inliers)
    pose = (refined or found)["cam2_from_cam1"].matrix()
    pose[:, 3] /= max(np.linalg.norm(pose[:, 3]), 1e-12)
    k = np.stack([cam.calibration_matrix() for cam in (cam0, cam1)])
    k[:, :2, 2] -= 0.5  # COLMAP's pixel convention to ours
    return Initialisation(
        cam_from_worlds=np.stack([np.eye(3, 4), pose]),
        intrinsics=k,
        known=np.ones(2, dtype=bool),
        backend="two-view",
    )
