"""The ``colmap`` MVS backend: pycolmap's ``undistort_images`` + ``patch_match_stereo`` (CUDA only).

The CPU wheel of pycolmap raises ``ValueError`` in ``patch_match_stereo``; ``pycolmap-cuda12`` on a machine
without a GPU imports, claims CUDA, then aborts the whole process. So availability is checked first
(:func:`check_available` raises :class:`ColmapUnavailableError` naming the fix), and the dense
reconstruction always runs in a child process (:func:`run_colmap`), its log in the artifact folder.

COLMAP's depth maps belong to its own undistorted PINHOLE cameras (pixel centres at +0.5); they are
resampled (nearest) onto the pinhole cameras of the sfm ``scene/`` (same centre and rotation, so z-depth
is unchanged; only the pixel grid differs).
"""

from __future__ import annotations

import logging
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from stages.base import StageError
from stages.common.colmap_logs import child_env
from stages.common.layout import Scene

log = logging.getLogger(__name__)

_FIX = "install pycolmap-cuda12 (instead of pycolmap) on a machine with a CUDA GPU, or use backend='patchmatch'"


class ColmapUnavailableError(StageError):
    """pycolmap here cannot run dense stereo (no CUDA build, or no GPU)."""

    code = "colmap_unavailable"


class ColmapRunError(StageError):
    """COLMAP's undistortion or PatchMatch stereo failed or produced no depth maps."""


@dataclass(frozen=True)
class ColmapOptions:
    """What we set on ``pycolmap.PatchMatchOptions``; everything else stays at COLMAP's defaults."""

    geom_consistency: bool = True  #: COLMAP's geometric-consistency pass
    window_radius: int = 5  #: patch half size, pixels
    num_iterations: int = 5  #: PatchMatch sweeps
    max_image_size: int = -1  #: COLMAP resizes larger images (-1 = no limit)
    timeout_s: float = 3600.0  #: the child process is killed after this


def check_available() -> None:
    """Raise :class:`ColmapUnavailableError` unless pycolmap has CUDA and a GPU is visible."""
    import pycolmap

    if not getattr(pycolmap, "has_cuda", False):
        raise ColmapUnavailableError(f"pycolmap {pycolmap.__version__} is built without CUDA: {_FIX}")
    try:
        out = subprocess.run(["nvidia-smi", "-L"], capture_output=True, text=True, timeout=30, check=False)
    except (OSError, subprocess.TimeoutExpired) as exc:
        raise ColmapUnavailableError(f"pycolmap has CUDA but no GPU answers ({exc}): {_FIX}") from exc
    if out.returncode != 0 or "GPU" not in out.stdout:
        raise ColmapUnavailableError(f"pycolmap has CUDA but no GPU is visible: {_FIX}")


_CHILD = """
import sys, pycolmap
sparse, images, work, geom, radius, iters, max_size = sys.argv[1:8]
pycolmap.undistort_images(output_path=work, input_path=sparse, image_path=images, output_type="COLMAP")
opts = pycolmap.PatchMatchOptions()
opts.geom_consistency = geom == "1"
opts.window_radius = int(radius)
opts.num_iterations = int(iters)
opts.max_image_size = int(max_size)
pycolmap.patch_match_stereo(workspace_path=work, workspace_format="COLMAP", options=opts)
"""


def read_colmap_array(path: Path) -> np.ndarray:
    """A COLMAP dense ``.bin`` map ("W&H&C&" header, then float32 planes, one row-major plane per channel) as
    (H, W) or (H, W, C)."""
    with open(path, "rb") as fh:
        header = b""
        while header.count(b"&") < 3:
            ch = fh.read(1)
            if not ch:
                raise ColmapRunError(f"{path}: truncated header")
            header += ch
        w, h, c = (int(x) for x in header.decode().split("&")[:3])
        data = np.fromfile(fh, dtype=np.float32)
    if data.size != w * h * c:
        raise ColmapRunError(f"{path}: {data.size} values for {w}x{h}x{c}")
    arr = data.reshape((w, h, c), order="F").transpose(1, 0, 2)
    return arr[..., 0] if c == 1 else arr


def _resample(depth: np.ndarray, k_colmap_ours: np.ndarray, k_scene: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    """Nearest-neighbour resampling of a depth map from one pinhole grid to another (same centre and R)."""
    h, w = size
    v, u = np.mgrid[0:h, 0:w].astype(np.float64)
    m = k_colmap_ours @ np.linalg.inv(k_scene)
    mx = (m[0, 0] * u + m[0, 1] * v + m[0, 2]).astype(np.float32)
    my = (m[1, 1] * v + m[1, 2]).astype(np.float32)
    return cv2.remap(depth.astype(np.float32), mx, my, cv2.INTER_NEAREST, borderMode=cv2.BORDER_CONSTANT, borderValue=0)


def run_colmap(scene: Scene, sparse_dir: Path, images_dir: Path, work: Path, opts: ColmapOptions) -> np.ndarray:
    """Dense z-depth (N, H, W) float32 on the scene's cameras (0 = invalid), from COLMAP in a child process."""
    import pycolmap

    check_available()
    work.mkdir(parents=True, exist_ok=True)
    args = [sys.executable, "-c", _CHILD, str(sparse_dir), str(images_dir), str(work)]
    args += ["1" if opts.geom_consistency else "0", str(opts.window_radius), str(opts.num_iterations)]
    args += [str(opts.max_image_size)]
    with open(work / "colmap.log", "w") as logf:
        try:
            proc = subprocess.run(
                args, stdout=logf, stderr=subprocess.STDOUT, env=child_env(), timeout=opts.timeout_s, check=False
            )
        except subprocess.TimeoutExpired as exc:
            raise ColmapRunError(f"COLMAP PatchMatch stereo ran past {opts.timeout_s} s") from exc
    if proc.returncode != 0:
        raise ColmapRunError(f"COLMAP PatchMatch stereo exited with {proc.returncode}; see {work / 'colmap.log'}")
    rec = pycolmap.Reconstruction(str(work / "sparse"))
    by_name = {im.name: im for im in rec.images.values()}
    kind = "geometric" if opts.geom_consistency else "photometric"
    h, w = scene.images[0].shape[:2] if scene.images else (0, 0)
    out = np.zeros((len(scene), h, w), dtype=np.float32)
    for i, name in enumerate(scene.image_names):
        path = work / "stereo" / "depth_maps" / f"{name}.{kind}.bin"
        if name not in by_name or not path.exists():
            log.warning("COLMAP produced no depth map for %s", name)
            continue
        cam = rec.cameras[by_name[name].camera_id]
        fx, fy, cx, cy = cam.params[:4]
        k_ours = np.array([[fx, 0, cx - 0.5], [0, fy, cy - 0.5], [0, 0, 1.0]])
        out[i] = _resample(read_colmap_array(path), k_ours, scene.intrinsics[i], (h, w))
    if not out.any():
        raise ColmapRunError("COLMAP produced no usable depth map")
    return out
