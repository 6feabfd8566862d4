"""vggt-omega's 38 curation features (``*_value``, schema version 1) of one scene.

:func:`curation_features` takes a scene as vggt-omega's curation reads it: RGB frames, float32 z-depth
(0 = invalid, the mask already applied), camera-from-world poses (OpenCV axes) and intrinsics whose
pixel centres are at +0.5 (the files' convention, not our in-memory one). Depth samples are drawn with
``numpy.random.default_rng(seed)`` in upstream's order, so the same inputs and seed give upstream's
values. The cloud is centred on its centroid and divided by its mean radius before the shape features.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from scipy.spatial import cKDTree
from scipy.spatial.transform import Rotation

from classifiers import curation_shape as shape

__all__ = ["CURATION_FEATURE_NAMES", "CURATION_SCHEMA_VERSION", "CurationInputError", "curation_features"]

CURATION_SCHEMA_VERSION = 1

#: The 38 feature names in upstream's order.
CURATION_FEATURE_NAMES = (
    "Camera_UpVector_Consistency_value",
    "Convex_Hull_Volume_Ratio_value",
    "Depth_Map_Coeff_of_Variation_value",
    "Depth_Map_Completeness_Minimum_value",
    "Depth_Map_Completeness_value",
    "Dominant_Plane_Coverage_value",
    "Dominant_Plane_TopK_Coverage_value",
    "Focal_Length_Statistics_value",
    "Frame_Dimension_Statistics_value",
    "Free_Space_Violation_Score_value",
    "Local_Curvature_Distribution_value",
    "Mean_Point_Distance_Before_Normalization_value",
    "Multiscale_Roughness_Scale_Consistency_value",
    "Multiscale_Surface_Roughness_value",
    "Normalization_Scale_Factor_value",
    "Parallax_Angle_Analysis_value",
    "Point_Cloud_Color_Diversity_value",
    "Point_Cloud_Connectivity_value",
    "Point_Cloud_Density_Uniformity_value",
    "Point_Cloud_Depth_Standard_Deviation_value",
    "Point_Cloud_Noise_Level_value",
    "Point_Cloud_PCA_Shape_Analysis_value",
    "Point_Cloud_Planarity_value",
    "Point_Cloud_Spectral_Analysis_value",
    "Surface_Local_Structure_Score_value",
    "Surface_Normal_Consistency_value",
    "Total_Rotational_Motion_value",
    "Trajectory_Aspect_Ratio_value",
    "Trajectory_Baseline_value",
    "Trajectory_Consistency_value",
    "Trajectory_Jerk_value",
    "Trajectory_Rotational_Acceleration_Max_value",
    "Trajectory_Rotational_Jerk_Max_value",
    "Trajectory_Translational_Acceleration_Max_value",
    "Trajectory_Translational_Jerk_Max_value",
    "UpVector_Angular_Velocity_Max_value",
    "UpVector_Angular_Velocity_Mean_value",
    "View_Overlap__Covisibility_Score_value",
)

#: Depth values at or above this (scene units) are invalid, as upstream's reader treats them.
MAX_DEPTH = 1e6


class CurationInputError(ValueError):
    """The scene cannot give the 38 features (too few frames or depth samples, a degenerate cloud)."""


def _valid(depth: np.ndarray) -> np.ndarray:
    return (depth > 0) & (depth < MAX_DEPTH) & np.isfinite(depth)


def _backproject(depth: np.ndarray, k: np.ndarray, cam: np.ndarray, flat: np.ndarray) -> np.ndarray:
    """World points (M, 3) of the pixels ``flat`` (flat indices) of a frame; ``k`` has centres at +0.5."""
    rows, cols = np.unravel_index(flat, depth.shape)
    z = depth[rows, cols].astype(np.float64)
    x = (cols.astype(np.float64) + 0.5 - k[0, 2]) * z / k[0, 0]
    y = (rows.astype(np.float64) + 0.5 - k[1, 2]) * z / k[1, 1]
    return (np.column_stack((x, y, z)) - cam[:, 3]) @ cam[:, :3]


def _point_cloud(images, depths, cams, ks, max_points: int, rng: np.random.Generator):
    """(points (M, 3) world, colours (M, 3) uint8): every frame gives a share of ``max_points`` in
    proportion to its valid pixels, then the union is cut to ``max_points``."""
    counts = [int(np.count_nonzero(_valid(d))) for d in depths]
    total = sum(counts)
    points, colors = [], []
    for image, depth, cam, k, count in zip(images, depths, cams, ks, counts, strict=True):
        flat = np.flatnonzero(_valid(depth))
        limit = max(1, int(np.ceil(max_points * count / total))) if total > max_points else count
        if len(flat) > limit:
            flat = np.sort(rng.choice(flat, limit, replace=False))
        if len(flat):
            points.append(_backproject(depth, k, cam, flat))
            colors.append(image.reshape(-1, 3)[flat])
    if not points:
        return np.empty((0, 3)), np.empty((0, 3), np.uint8)
    pts, cols = np.concatenate(points), np.concatenate(colors)
    if len(pts) > max_points:
        keep = np.sort(rng.choice(len(pts), max_points, replace=False))
        pts, cols = pts[keep], cols[keep]
    return pts, cols


def _depth_statistics(depths: Sequence[np.ndarray]) -> tuple[float, float, float]:
    """(mean per-frame CV of valid depth within its 1st-99th percentiles, mean and min valid share)."""
    cvs, complete = [], []
    for depth in depths:
        valid = depth[_valid(depth)]
        complete.append(len(valid) / depth.size)
        if len(valid) >= 10:
            lo, hi = np.percentile(valid, [1, 99])
            cvs.append(shape.coefficient_of_variation(valid[(valid >= lo) & (valid <= hi)]))
    if not cvs:
        raise CurationInputError("no frame has 10 valid depth values")
    return float(np.mean(cvs)), float(np.mean(complete)), float(np.min(complete))


def _trajectory(centers: np.ndarray, rotations: np.ndarray) -> dict[str, float]:
    """Second and third differences of the (normalised) centres and of the per-step rotation vectors of
    ``rotations`` (N, 3, 3) camera-from-world; mean step rotation in degrees."""
    acc, jerk = np.diff(centers, n=2, axis=0), np.diff(centers, n=3, axis=0)
    steps = (Rotation.from_matrix(rotations[1:]) * Rotation.from_matrix(rotations[:-1]).inv()).as_rotvec()
    racc, rjerk = np.diff(steps, axis=0), np.diff(steps, n=2, axis=0)
    sq = {name: np.sum(v**2, axis=1) for name, v in (("a", acc), ("j", jerk), ("ra", racc), ("rj", rjerk))}
    return {
        "acceleration": float(np.mean(sq["a"]) + np.mean(sq["ra"])),
        "jerk": float(np.mean(sq["j"]) + np.mean(sq["rj"])),
        "translation_acceleration_max": float(np.max(sq["a"])),
        "translation_jerk_max": float(np.max(sq["j"])),
        "rotation_acceleration_max": float(np.max(sq["ra"])),
        "rotation_jerk_max": float(np.max(sq["rj"])),
        "rotation_mean": float(np.degrees(np.mean(np.linalg.norm(steps, axis=1)))),
    }


def _angles_deg(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    cos = np.sum(a * b, axis=1) / np.maximum(np.linalg.norm(a, axis=1) * np.linalg.norm(b, axis=1), 1e-12)
    return np.degrees(np.arccos(np.clip(cos, -1.0, 1.0)))


def _free_space(points, depths, cams, ks, centroid, scale, rng) -> float:
    """Share of up to 100 depth pixels in each of the first 10 frames whose camera-to-point segment
    passes through the cloud (a point within 0.01 of one of 18 samples along it, between 0.1 and 90 %)."""
    tree = cKDTree(points)
    hits: list[bool] = []
    along_t = np.linspace(0.05, 0.9, 18)
    for depth, cam, k in zip(depths[:10], cams[:10], ks[:10], strict=False):
        flat = np.flatnonzero(_valid(depth))
        if not len(flat):
            continue
        chosen = rng.choice(flat, min(100, len(flat)), replace=False)
        center = (-cam[:, :3].T @ cam[:, 3] - centroid) * scale
        targets = (_backproject(depth, k, cam, chosen) - centroid) * scale
        for target in targets:
            segment = target - center
            length = float(np.linalg.norm(segment))
            if length <= 1e-12:
                continue
            near = tree.query_ball_point(center + along_t[:, None] * segment, r=0.01)
            cand = np.unique(np.concatenate([np.asarray(c, dtype=np.int64) for c in near]))
            along = (points[cand] - center) @ (segment / length)
            hits.append(bool(np.any((along > 0.1) & (along < 0.9 * length))))
    return float(np.mean(hits)) if hits else 0.0


def _parallax(raw_points, images, cams, ks, centers, rng) -> float:
    """Median over up to 500 sampled (unnormalised) points of the angle, degrees, that the two most
    distant cameras seeing the point (in front, projecting inside the image) subtend at it."""
    pts = shape.sample_rows(raw_points, 500, rng)
    cam_pts = np.einsum("nij,mj->mni", cams[:, :, :3], pts) + cams[None, :, :, 3]
    proj = np.einsum("nij,mnj->mni", ks, cam_pts)
    z = cam_pts[..., 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        col, row = proj[..., 0] / proj[..., 2], proj[..., 1] / proj[..., 2]
    wh = np.array([(im.shape[1], im.shape[0]) for im in images], dtype=np.float64)
    seen = (z > 0) & (col >= 0) & (col < wh[:, 0]) & (row >= 0) & (row < wh[:, 1])
    angles = []
    for point, vis in zip(pts, seen, strict=True):
        c = centers[vis]
        if len(c) < 2:
            continue
        pair = np.linalg.norm(c[:, None] - c[None, :], axis=2)
        i, j = np.unravel_index(np.argmax(pair), pair.shape)
        a, b = point - c[i], point - c[j]
        cos = shape.safe_ratio(float(a @ b), float(np.linalg.norm(a) * np.linalg.norm(b)))
        angles.append(float(np.degrees(np.arccos(np.clip(cos, -1.0, 1.0)))))
    return float(np.median(angles)) if angles else 0.0


def _pose_overlap(centers: np.ndarray, world_from_cam_rot: np.ndarray) -> float:
    """Mean share of other cameras within a quarter of the centres' bounding-box diagonal whose optical
    axes are within 45 degrees."""
    limit = 0.25 * float(np.linalg.norm(np.ptp(centers, axis=0)))
    limit = limit if limit > 1e-12 else 1.0
    forward = world_from_cam_rot[:, :, 2]
    near = np.linalg.norm(centers[:, None] - centers[None, :], axis=2) <= limit
    aligned = forward @ forward.T >= np.cos(np.radians(45.0))
    return float(np.mean(((near & aligned).sum(axis=1) - 1) / (len(centers) - 1)))


def _trajectory_aspect(centers: np.ndarray) -> float:
    ev = np.sort(np.linalg.eigvalsh(np.cov(centers, rowvar=False)))[::-1]
    return min(1e9, shape.safe_ratio(ev[0], ev[1], 1e9))


def curation_features(
    images: Sequence[np.ndarray],
    depths: Sequence[np.ndarray],
    cam_from_worlds: np.ndarray,
    intrinsics: np.ndarray,
    *,
    seed: int = 42,
    max_points: int = 100_000,
) -> dict[str, float]:
    """The 38 features of one scene, ``{name: finite float}`` in :data:`CURATION_FEATURE_NAMES` order.

    ``images``: N (H, W, 3) uint8 RGB; ``depths``: N (H, W) float32 z-depth, 0 = invalid;
    ``cam_from_worlds``: (N, 3, 4) OpenCV camera-from-world; ``intrinsics``: (N, 3, 3) pixels, pixel
    centres at +0.5. Raises :class:`CurationInputError` for fewer than 4 frames, fewer than 50 valid
    depth samples, a cloud of zero extent or a non-finite feature.
    """
    n = len(images)
    if n < 4:
        raise CurationInputError(f"{n} frame(s); the 38 features need at least 4")
    if max_points < 100:
        raise CurationInputError("max_points must be at least 100")
    cams = np.asarray(cam_from_worlds, dtype=np.float64)
    ks = np.asarray(intrinsics, dtype=np.float64)
    rng = np.random.default_rng(seed)
    raw, colors = _point_cloud(images, depths, cams, ks, max_points, rng)
    if len(raw) < 50:
        raise CurationInputError(f"{len(raw)} valid depth sample(s); at least 50 needed")
    radii = np.linalg.norm(raw - raw.mean(axis=0), axis=1)
    keep = radii <= np.percentile(radii, 95)
    raw, colors = raw[keep], colors[keep]
    centroid = raw.mean(axis=0)
    mean_radius = float(np.mean(np.linalg.norm(raw - centroid, axis=1)))
    if not np.isfinite(mean_radius) or mean_radius <= 1e-12:
        raise CurationInputError("the point cloud has zero extent")
    scale = 1.0 / mean_radius
    points = (raw - centroid) * scale

    rot_w = np.transpose(cams[:, :, :3], (0, 2, 1))  # world-from-camera rotations
    centers = -np.einsum("nij,nj->ni", rot_w, cams[:, :, 3])
    norm_centers = (centers - centroid) * scale
    depth_cv, complete, complete_min = _depth_statistics(depths)
    traj = _trajectory(norm_centers, cams[:, :, :3])
    eig, normals, local_pts = shape.local_geometry(points, rng)
    plane_max, plane_sum = shape.dominant_planes(points, rng)
    roughness, roughness_consistency = shape.multiscale_roughness(points, rng)

    global_ev = np.sort(np.linalg.eigvalsh(np.cov(points, rowvar=False)))[::-1]
    desc = eig[:, ::-1]
    planarity = shape.safe_columns(desc[:, 1] - desc[:, 2], desc[:, 0])
    linearity = shape.safe_columns(desc[:, 0] - desc[:, 1], desc[:, 0])
    scattering = shape.safe_columns(desc[:, 2], desc[:, 0])
    planar_or_linear = ((planarity > 0.7) & (linearity < 0.3)) | ((linearity > 0.7) & (planarity < 0.3))
    structured = planar_or_linear & (scattering <= 0.25)

    up = np.einsum("nij,j->ni", rot_w, np.array([0.0, -1.0, 0.0]))
    mean_up = up.mean(axis=0)
    if np.linalg.norm(mean_up) <= 1e-12:
        up_consistency = 180.0
    else:
        mean_up = mean_up / np.linalg.norm(mean_up)
        up_consistency = float(np.std(np.degrees(np.arccos(np.clip(up @ mean_up, -1.0, 1.0)))))
    up_velocity = _angles_deg(up[:-1], up[1:])
    sizes = [(im.shape[1], im.shape[0]) for im in images]
    focal = [(k[0, 0] + k[1, 1]) / (2 * max(w, h)) for k, (w, h) in zip(ks, sizes, strict=True)]

    # Evaluated in upstream's order: the RNG-drawing features (free space, parallax, colour, density,
    # noise, spectral) must draw in this sequence to reproduce upstream's samples.
    free_space = _free_space(points, depths, cams, ks, centroid, scale, rng)
    parallax = _parallax(raw, images, cams, ks, centers, rng)
    color = shape.color_diversity(colors, rng)
    connected = shape.connectivity(points)
    density = shape.density_uniformity(points, rng)
    noise = shape.noise_ratio(points, rng)
    spectral = shape.spectral_ratio(points, rng)
    values = {
        "Camera_UpVector_Consistency_value": up_consistency,
        "Convex_Hull_Volume_Ratio_value": shape.convex_hull_ratio(points),
        "Depth_Map_Coeff_of_Variation_value": depth_cv,
        "Depth_Map_Completeness_Minimum_value": complete_min,
        "Depth_Map_Completeness_value": complete,
        "Dominant_Plane_Coverage_value": plane_max,
        "Dominant_Plane_TopK_Coverage_value": plane_sum,
        "Focal_Length_Statistics_value": float(np.mean(focal)),
        "Frame_Dimension_Statistics_value": float(np.median([w for w, _ in sizes])),
        "Free_Space_Violation_Score_value": free_space,
        "Local_Curvature_Distribution_value": shape.curvature_entropy(eig),
        "Mean_Point_Distance_Before_Normalization_value": mean_radius,
        "Multiscale_Roughness_Scale_Consistency_value": roughness_consistency,
        "Multiscale_Surface_Roughness_value": roughness,
        "Normalization_Scale_Factor_value": scale,
        "Parallax_Angle_Analysis_value": parallax,
        "Point_Cloud_Color_Diversity_value": color,
        "Point_Cloud_Connectivity_value": connected,
        "Point_Cloud_Density_Uniformity_value": density,
        "Point_Cloud_Depth_Standard_Deviation_value": shape.coefficient_of_variation(
            np.linalg.norm(points - norm_centers.mean(axis=0), axis=1)
        ),
        "Point_Cloud_Noise_Level_value": noise,
        "Point_Cloud_PCA_Shape_Analysis_value": shape.safe_ratio(global_ev[0] - global_ev[1], global_ev[0]),
        "Point_Cloud_Planarity_value": float(np.mean(planarity)),
        "Point_Cloud_Spectral_Analysis_value": spectral,
        "Surface_Local_Structure_Score_value": float(np.mean(structured)),
        "Surface_Normal_Consistency_value": shape.normal_consistency(local_pts, normals),
        "Total_Rotational_Motion_value": traj["rotation_mean"],
        "Trajectory_Aspect_Ratio_value": _trajectory_aspect(norm_centers),
        "Trajectory_Baseline_value": float(np.median(np.linalg.norm(np.diff(norm_centers, axis=0), axis=1))),
        "Trajectory_Consistency_value": traj["acceleration"],
        "Trajectory_Jerk_value": traj["jerk"],
        "Trajectory_Rotational_Acceleration_Max_value": traj["rotation_acceleration_max"],
        "Trajectory_Rotational_Jerk_Max_value": traj["rotation_jerk_max"],
        "Trajectory_Translational_Acceleration_Max_value": traj["translation_acceleration_max"],
        "Trajectory_Translational_Jerk_Max_value": traj["translation_jerk_max"],
        "UpVector_Angular_Velocity_Max_value": float(np.max(up_velocity)),
        "UpVector_Angular_Velocity_Mean_value": float(np.mean(up_velocity)),
        "View_Overlap__Covisibility_Score_value": _pose_overlap(norm_centers, rot_w),
    }
    bad = [k for k, v in values.items() if not np.isfinite(v)]
    if bad:
        raise CurationInputError(f"non-finite feature(s): {bad}")
    return {name: float(values[name]) for name in CURATION_FEATURE_NAMES}
