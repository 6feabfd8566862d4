"""Types, typed errors and pure helpers shared by the ingest media modules.

Import the public API from :mod:`stages.ingest.media`; this module exists so that the video, image-folder
and fingerprint modules can share these pieces without importing each other in a circle.
"""

from __future__ import annotations

import itertools
import math
import re
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from stages.base import StageError

VIDEO_EXTENSIONS = (".mp4", ".mov", ".mkv", ".avi", ".webm")
IMAGE_EXTENSIONS = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff", ".webp")


class MediaError(StageError):
    """Base of every media failure. ``str(err)`` is one line: ``"<reason> (<path>)"``.

    Attributes:
        reason: what is wrong, for a user (one line, no path).
        path: the offending path as given, or None.
    """

    def __init__(self, reason: str, path: str | Path | None = None) -> None:
        self.reason = " ".join(str(reason).split())  # one line, whatever the underlying library said
        self.path = None if path is None else str(path)
        super().__init__(self.reason if self.path is None else f"{self.reason} ({self.path})")

    def __reduce__(self):  # keep reason and path through pickling (process pools, Ray)
        return (type(self), (self.reason, self.path))


class MediaNotFound(MediaError):
    """The path does not exist."""

    code = "media_not_found"


class EmptyMedia(MediaError):
    """Zero-byte file, empty folder, or a video without a single decodable frame."""

    code = "empty_media"


class CorruptMedia(MediaError):
    """Truncated or corrupt video, or an unreadable image inside a folder."""

    code = "corrupt_media"


class UnsupportedMedia(MediaError):
    """Not a video, an unknown extension, or a folder without image files."""

    code = "unsupported_media"


@dataclass(frozen=True)
class MediaInfo:
    """What :func:`stages.ingest.media.probe` found out about one source.

    Attributes:
        kind: ``"video"`` or ``"images"`` (a folder of image files).
        path: absolute path of the file or folder.
        n_frames: frames in the source. Videos: frames actually decoded (or demuxed packets when probed with
            ``count="packets"``), not the container's claim. Folders: number of image files.
        fps: source frame rate in frames per second (average rate of the stream); None for folders.
        width, height: display size in pixels, after ``rotation`` is applied. Folders: the first image's size
            (after its EXIF orientation).
        rotation: degrees clockwise (0, 90, 180 or 270) that decoded frames are turned to reach display
            orientation; :func:`stages.ingest.media.read_frames` applies it. Always 0 for folders (the image
            decoder applies EXIF orientation itself).
        duration: seconds (stream duration, else container duration, else ``n_frames / fps``); None for folders.
        codec: decoder name for videos (``"h264"``, ``"mpeg4"``, ...); for folders the sorted, comma-joined image
            extensions without dots (``"jpg"``, ``"jpg,png"``).
        uniform_size: True when every frame has the same display size (always True for videos).
    """

    kind: str
    path: str
    n_frames: int
    fps: float | None
    width: int
    height: int
    rotation: int
    duration: float | None
    codec: str | None
    uniform_size: bool = True


def check_path(path: str | Path) -> Path:
    """Return ``path`` as an absolute Path; raise MediaNotFound when it does not exist."""
    p = Path(path).expanduser()
    if not p.exists():
        raise MediaNotFound("no such file or folder", path)
    return p.absolute()


def natural_key(name: str) -> tuple:
    """Sort key that orders digit runs by value (``frame2`` < ``frame10``), case-insensitively.

    The raw name is the final tie-breaker so that the order is total and deterministic (``a01`` vs ``a1``).
    """
    parts = re.split(r"(\d+)", name)  # str, digits, str, digits, ...: types line up position by position
    return (tuple(int(p) if i % 2 else p.casefold() for i, p in enumerate(parts)), name)


def sample_indices(
    n_frames: int, fps: float | None, *, target_fps: float | None, stride: int, max_frames: int
) -> list[int]:
    """Choose which source frames to keep. Deterministic, pure.

    Steps, in this order:
      1. ``target_fps``: keep, for each time ``t_k = k / target_fps`` (k = 0, 1, ... while ``t_k`` is within the
         source), the frame nearest to it (frame ``i`` is at ``i / fps`` seconds; ties go to the later frame).
         Skipped when ``target_fps`` is None, ``fps`` is None (image folders) or ``target_fps >= fps``.
         Assumes a constant frame rate.
      2. ``stride``: keep every ``stride``-th of those.
      3. ``max_frames``: if more remain, keep ``max_frames`` of them evenly spaced, positions
         ``np.round(np.linspace(0, len - 1, max_frames))`` (so the first and last are kept).

    Args:
        n_frames: frames in the source, >= 0.
        fps: source frame rate (frames/s), or None when unknown / not a video.
        target_fps: wanted rate (frames/s) > 0, or None for no temporal resampling.
        stride: >= 1.
        max_frames: >= 1.

    Returns:
        Sorted, unique 0-based source frame indices (empty when ``n_frames == 0``).
    """
    if n_frames < 0:
        raise ValueError(f"n_frames must be >= 0, got {n_frames}")
    if stride < 1:
        raise ValueError(f"stride must be >= 1, got {stride}")
    if max_frames < 1:
        raise ValueError(f"max_frames must be >= 1, got {max_frames}")
    if target_fps is not None and not target_fps > 0:
        raise ValueError(f"target_fps must be > 0 or None, got {target_fps}")
    if fps is not None and not fps > 0:
        raise ValueError(f"fps must be > 0 or None, got {fps}")
    if n_frames == 0:
        return []
    if target_fps is None or fps is None or target_fps >= fps:
        idx = list(range(n_frames))
    else:
        ratio = fps / target_fps  # source frames per kept frame, > 1
        n_times = math.floor((n_frames - 1) / ratio + 1e-9) + 1
        picked = (math.floor(k * ratio + 0.5 + 1e-9) for k in range(n_times))
        idx = sorted({i for i in picked if i < n_frames})
    idx = idx[::stride]
    if len(idx) > max_frames:
        pos = np.round(np.linspace(0, len(idx) - 1, max_frames)).astype(int)
        idx = [idx[p] for p in pos]
    return idx


def fit_size(width: int, height: int, max_side: int | None) -> tuple[int, int]:
    """Output (width, height) in pixels so that ``max(w, h) <= max_side``; never upscales.

    ``s = max_side / max(width, height)``; ``new = (round(width * s), round(height * s))``, each at least 1.
    """
    if max_side is None or max(width, height) <= max_side:
        return width, height
    s = max_side / max(width, height)
    return max(1, round(width * s)), max(1, round(height * s))


_ROTATE_CODES = {90: cv2.ROTATE_90_CLOCKWISE, 180: cv2.ROTATE_180, 270: cv2.ROTATE_90_COUNTERCLOCKWISE}


def rotate_frame(image: np.ndarray, rotation: int) -> np.ndarray:
    """Turn an (H, W, C) or (H, W) array ``rotation`` degrees clockwise (0, 90, 180 or 270)."""
    if rotation == 0:
        return image
    if rotation not in _ROTATE_CODES:
        raise ValueError(f"rotation must be 0, 90, 180 or 270, got {rotation}")
    return cv2.rotate(image, _ROTATE_CODES[rotation])


def to_display(image: np.ndarray, rotation: int, max_side: int | None) -> np.ndarray:
    """Resize (cv2.INTER_AREA, never up) then rotate a decoded (H, W, 3) uint8 frame to display orientation.

    The output size is ``fit_size`` of the display size; resizing before rotating is cheaper and gives the
    same shape.
    """
    h, w = image.shape[:2]
    quarter = rotation in (90, 270)
    disp_w, disp_h = (h, w) if quarter else (w, h)
    out_w, out_h = fit_size(disp_w, disp_h, max_side)
    tw, th = (out_h, out_w) if quarter else (out_w, out_h)
    if (tw, th) != (w, h):
        image = cv2.resize(image, (tw, th), interpolation=cv2.INTER_AREA)
    return np.ascontiguousarray(rotate_frame(image, rotation))


def check_indices(indices: list[int], n_frames: int | None) -> None:
    """Raise ValueError unless ``indices`` are strictly increasing, >= 0 and (when known) < ``n_frames``."""
    if any(b <= a for a, b in itertools.pairwise(indices)):
        raise ValueError("indices must be strictly increasing (use sample_indices)")
    if indices and indices[0] < 0:
        raise ValueError(f"frame index {indices[0]} is negative")
    if indices and n_frames is not None and indices[-1] >= n_frames:
        raise ValueError(f"frame index {indices[-1]} out of range: the source has {n_frames} frames")
