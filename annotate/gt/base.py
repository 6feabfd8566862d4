"""Shared pieces of the ground-truth readers: options, errors, image loading, meta notes.

Every reader returns a :class:`stages.common.layout.Scene` whose cameras are camera-from-world
[R | t] in OpenCV axes (x right, y down, z forward) and whose intrinsics are in pixels of the images
it carries, with pixel centres at integer coordinates. Depths are z-depth in the scene's units
(metres where the source is metric), 0 = invalid.
"""

from __future__ import annotations

import logging
import re
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from stages.common.geometry import invert_pose
from stages.common.layout import frame_sizes as layout_frame_sizes
from stages.common.layout import image_size as layout_image_size

logger = logging.getLogger(__name__)

IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".ppm", ".bmp", ".tif", ".tiff")
STRECHA_SOURCES = ("auto", "json", "camera")


class GTError(ValueError):
    """A ground-truth source is missing files, is malformed, or cannot be written where asked."""


@dataclass(frozen=True)
class ReaderOptions:
    """Options shared by the readers; each reader uses the fields that concern it.

    max_frames: keep only the first N frames (in source order); None keeps all.
    load_images: decode images and depth maps; False gives cameras only (fast inspection).
    fx, fy, cx, cy: open3d-log intrinsics in pixels. None: ``camera_intrinsic.json`` in SRC if present,
        else the PrimeSense default (525, 525, 319.5, 239.5).
    depth_scale: open3d-log depth PNG units per metre (1000 = millimetres).
    trajectory: open3d-log ``.log`` file (absolute, or relative to SRC); None: the single/best match in SRC.
    strecha_source: "json" (``gt/cameras.json``), "camera" (original ``.camera`` files, rescaled to the
        images' size) or "auto" (json when present).
    image_dir: colmap image folder (absolute, or relative to SRC); None: searched beside the model.
    """

    max_frames: int | None = None
    load_images: bool = True
    fx: float | None = None
    fy: float | None = None
    cx: float | None = None
    cy: float | None = None
    depth_scale: float = 1000.0
    trajectory: str | None = None
    strecha_source: str = "auto"
    image_dir: str | None = None

    def __post_init__(self) -> None:
        if self.max_frames is not None and self.max_frames < 1:
            raise GTError(f"max_frames must be >= 1, got {self.max_frames}")
        if self.depth_scale <= 0:
            raise GTError(f"depth_scale must be > 0, got {self.depth_scale}")
        if self.strecha_source not in STRECHA_SOURCES:
            raise GTError(f"strecha_source must be one of {STRECHA_SOURCES}, got {self.strecha_source!r}")
        given = [v is not None for v in (self.fx, self.fy, self.cx, self.cy)]
        if any(given) and not all(given):
            raise GTError("give all of fx, fy, cx, cy or none of them")


def natural_key(name: str) -> list[object]:
    """Sort key that orders 'img2' before 'img10'."""
    return [int(tok) if tok.isdigit() else tok.lower() for tok in re.split(r"(\d+)", name)]


def list_images(folder: Path) -> list[Path]:
    """Image files directly inside ``folder``, in natural name order."""
    if not folder.is_dir():
        return []
    files = [p for p in folder.iterdir() if p.is_file() and p.suffix.lower() in IMAGE_SUFFIXES]
    return sorted(files, key=lambda p: natural_key(p.name))


def find_image(folder: Path, stem: str) -> Path | None:
    """The image in ``folder`` whose file stem is ``stem`` (any image suffix), or None."""
    for suffix in IMAGE_SUFFIXES:
        for cand in (folder / f"{stem}{suffix}", folder / f"{stem}{suffix.upper()}"):
            if cand.is_file():
                return cand
    return None


def first_dir(src: Path, names: Sequence[str]) -> Path | None:
    """The first existing sub-folder of ``src`` among ``names``."""
    for name in names:
        if (src / name).is_dir():
            return src / name
    return None


def load_rgb(path: Path) -> np.ndarray:
    """(H, W, 3) uint8 RGB; grey images are replicated to three channels, 16-bit ones reduced to 8."""
    bgr = cv2.imread(str(path), cv2.IMREAD_COLOR)
    if bgr is None:
        raise GTError(f"cannot read image {path}")
    return cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)


def image_size(path: Path) -> tuple[int, int]:
    """(width, height) of an image file from its header, without decoding the pixels."""
    try:
        return layout_image_size(path)
    except OSError as exc:
        raise GTError(f"cannot read image {path} ({exc})") from exc


def frame_sizes(paths: Sequence[Path], images: Sequence[np.ndarray] | None) -> list[tuple[int, int]] | None:
    """:func:`stages.common.layout.frame_sizes` (from ``images`` when loaded, else the files' headers; None
    when some file is missing, as for a model read without its images), with an unreadable image as a
    :class:`GTError`."""
    try:
        return layout_frame_sizes(paths, images)
    except OSError as exc:
        raise GTError(f"cannot read the image sizes of {len(paths)} frames ({exc})") from exc


def load_images(paths: Sequence[Path], options: ReaderOptions) -> list[np.ndarray] | None:
    """Decode ``paths`` as RGB unless ``options.load_images`` is False (then None)."""
    if not options.load_images:
        return None
    return [load_rgb(p) for p in paths]


def limit(n: int, options: ReaderOptions) -> int:
    """How many of ``n`` source frames to keep."""
    return n if options.max_frames is None else min(n, options.max_frames)


def output_names(stems: Sequence[str]) -> list[str]:
    """Unified-layout image names: the original stem + '.png'; must be unique."""
    names = [f"{s}.png" for s in stems]
    if len(set(names)) != len(names):
        dup = sorted({n for n in names if names.count(n) > 1})
        raise GTError(f"several source images map to the same output name: {dup[:5]}")
    return names


def check_image_sizes(images: Sequence[np.ndarray] | None, sizes: Sequence[tuple[int, int]], what: str) -> None:
    """Raise when decoded images disagree with the (width, height) the calibration was made for."""
    if images is None:
        return
    for img, (w, h) in zip(images, sizes, strict=True):
        if img.shape[1] != w or img.shape[0] != h:
            raise GTError(f"{what}: image is {img.shape[1]}x{img.shape[0]}, calibration is for {w}x{h}")


def make_extra(
    fmt: str,
    src: Path,
    *,
    intrinsics: str,
    poses: str,
    depth: str,
    pose_scale: str,
    distortion: object = None,
    images_undistorted: bool = True,
    notes: Sequence[str] = (),
    **more: object,
) -> dict[str, object]:
    """The ``meta.json`` content every reader writes.

    intrinsics / poses / depth: "gt" (independent ground truth), "reference" (another method's
    estimate, e.g. SfM or a reconstruction system), "assumed" (a documented default, e.g. the
    PrimeSense intrinsics), "partial" (GT for some frames only) or "none".
    pose_scale: "metric" or "sim3" (poses are known only up to a similarity of the world).
    """
    extra: dict[str, object] = {
        "gt_format": fmt,
        "source_dir": str(src.resolve()),
        "gt": {"intrinsics": intrinsics, "poses": poses, "depth": depth},
        "pose_scale": pose_scale,
        "pose_reference_only": poses == "reference",
        "distortion": distortion,
        "images_undistorted": images_undistorted,
        "camera_convention": "cam_from_world [R|t], OpenCV axes (x right, y down, z forward); "
        "K in pixels; intrinsics.npy puts pixel centres at +0.5 (pixel_center_offset)",
        "notes": list(notes),
    }
    extra.update(more)
    return extra


def read_numbers(path: Path) -> np.ndarray:
    """All whitespace-separated numbers of a text file, as float64."""
    try:
        return np.array(path.read_text().split(), dtype=np.float64)
    except (OSError, ValueError) as exc:
        raise GTError(f"{path}: not a list of numbers ({exc})") from exc


def rigid_from_c2w(world_from_cam: np.ndarray) -> np.ndarray:
    """(N, 3|4, 4) camera-to-world -> (N, 3, 4) camera-from-world, with a check that R is a rotation."""
    m = np.asarray(world_from_cam, dtype=np.float64)[..., :3, :4]
    r = m[..., :3, :3]
    err = np.abs(np.swapaxes(r, -1, -2) @ r - np.eye(3)).max() if len(m) else 0.0
    if err > 1e-3 or (len(m) and np.any(np.linalg.det(r) < 0)):
        raise GTError(f"pose rotation is not orthonormal (max |R^T R - I| = {err:.2g}) or is a reflection")
    return invert_pose(m)
