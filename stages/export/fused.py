"""The scene's fused, coloured point cloud (``fused.ply``): every frame's valid depth back-projected to the
world frame, coloured by its image, merged and voxel-downsampled with Open3D.

Points are world coordinates in the scene's frame and scale (the frame of its camera-from-world poses, the
scale of its depth and translations); colours are the frames' RGB. A pixel takes part when its depth is
finite and positive and, where the scene has valid masks, its mask is set.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from stages.common.geometry import unproject_depth
from stages.common.layout import Scene

FUSED_FILE = "fused.ply"


@dataclass(frozen=True)
class FusedCloud:
    """(M, 3) float64 world points, (M, 3) float64 RGB in [0, 1], and the voxel edge used (scene units)."""

    points: np.ndarray
    colors: np.ndarray
    voxel: float

    def __len__(self) -> int:
        return len(self.points)


def valid_pixels(depth: np.ndarray, mask: np.ndarray | None = None) -> np.ndarray:
    """(H, W) bool: pixels of the (H, W) z-depth map with finite positive depth that the (H, W) bool valid
    ``mask`` keeps (all of them when there is no mask)."""
    ok = np.isfinite(depth) & (depth > 0)
    return ok & mask if mask is not None else ok


def fuse_scene(scene: Scene, voxel_fraction: float) -> FusedCloud:
    """Back-project the valid depth of every frame of ``scene`` (it needs depth and images) and downsample on
    a voxel grid whose edge is ``voxel_fraction`` of the median valid depth (the scene's scale is arbitrary
    after structure from motion, so a fixed edge would mean a different resolution per scene); each voxel
    keeps the mean position and colour of its points. No valid pixel: an empty cloud."""
    import open3d as o3d

    if scene.depths is None or scene.images is None:
        raise ValueError("fusing a scene needs its depth maps and images")
    pts, cols, depths = [], [], []
    for i in range(len(scene)):
        ok = valid_pixels(scene.depths[i], None if scene.masks is None else scene.masks[i])
        if not ok.any():
            continue
        world = unproject_depth(scene.intrinsics[i], scene.cam_from_worlds[i], scene.depths[i].astype(np.float64))
        pts.append(world[ok])
        cols.append(np.asarray(scene.images[i])[ok].astype(np.float64) / 255.0)
        depths.append(scene.depths[i][ok])
    if not pts:
        return FusedCloud(np.zeros((0, 3)), np.zeros((0, 3)), 0.0)
    voxel = float(voxel_fraction * np.median(np.concatenate(depths)))
    pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.concatenate(pts)))
    pcd.colors = o3d.utility.Vector3dVector(np.concatenate(cols))
    if voxel > 0:
        pcd = pcd.voxel_down_sample(voxel)
    return FusedCloud(np.asarray(pcd.points), np.asarray(pcd.colors), voxel)


def write_fused(path: str | Path, cloud: FusedCloud) -> Path:
    """Write ``cloud`` as a binary PLY (float positions, 8-bit colours) with Open3D."""
    import open3d as o3d

    pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(cloud.points))
    pcd.colors = o3d.utility.Vector3dVector(cloud.colors)
    path = Path(path)
    if not o3d.io.write_point_cloud(str(path), pcd, write_ascii=False, compressed=False):
        raise OSError(f"open3d could not write {path}")
    return path


def read_fused(path: str | Path) -> FusedCloud:
    """Read a ``fused.ply`` back: (M, 3) points and (M, 3) colours in [0, 1] (voxel unknown: 0)."""
    import open3d as o3d

    pcd = o3d.io.read_point_cloud(str(path))
    return FusedCloud(np.asarray(pcd.points, dtype=np.float64), np.asarray(pcd.colors, dtype=np.float64), 0.0)
