"""Camera calibration that comes with an input: ingest reads it, and sfm takes it as known intrinsics.

Files (:func:`find_calibration`): ``<video>.intrinsics.json`` beside a video or ``intrinsics.json`` inside an
image folder; KITTI's ``calib.txt`` beside its image folder; Middlebury's stereo ``calib.txt`` inside a folder.
K is in pixels with pixel centres at integers (OpenCV's convention). The frames are taken to be undistorted
(rectified) pinhole images with that K. A calibration file that is there but cannot be read is an error (a
``failed`` row), never silently ignored: the clip would otherwise be reconstructed with an estimated focal
length that the user meant to fix.
"""

from __future__ import annotations

import json
import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from stages.base import StageError
from stages.common.calib_files import (
    KITTI_IMAGE_DIRS,
    is_middlebury_calib,
    parse_kitti_projections,
    parse_middlebury_calib,
)
from stages.common.geometry import scale_intrinsics


class CalibrationError(StageError):
    """A calibration file beside the input exists but is malformed or does not fit the images."""

    code = "calibration"


@dataclass(frozen=True)
class Calibration:
    """``k``: (3, 3) pixel intrinsics, pixel centres at integers, for an image of ``size`` = (width, height)
    (None: the source's own size); ``path``: the file it came from."""

    k: np.ndarray
    size: tuple[int, int] | None
    path: Path
    #: per-image K: (regular expression searched in the lower-case file stem, K), first match wins; None: ``k``
    #: for every frame
    by_name: tuple[tuple[str, np.ndarray], ...] | None = None

    def for_frame(
        self, source_size: tuple[int, int], frame_size: tuple[int, int], source_key: str | int | None = None
    ) -> np.ndarray:
        """(3, 3) K for a frame of ``frame_size`` written from a source image of ``source_size``;
        ``source_key``: the frame's source (a folder's file name), which picks the K of a per-image
        calibration."""
        k = self.k
        if self.by_name is not None:
            stem = Path(str(source_key)).stem.lower()
            k = next((kk for pattern, kk in self.by_name if re.search(pattern, stem)), None)
            if k is None:
                patterns = ", ".join(repr(pattern) for pattern, _ in self.by_name)
                raise CalibrationError(f"{self.path}: no camera for {source_key!r} (names must match {patterns})")
        if not all(source_size):
            raise CalibrationError(f"{self.path}: the source's size is unknown; the calibration cannot be scaled")
        ref = self.size or source_size
        if abs((ref[0] / ref[1]) / (source_size[0] / source_size[1]) - 1) > 0.01:
            raise CalibrationError(
                f"{self.path}: calibrated for {ref[0]}x{ref[1]}, but the source is {source_size[0]}x{source_size[1]}"
                " (another aspect ratio)"
            )
        return scale_intrinsics(k, frame_size[0] / ref[0], frame_size[1] / ref[1])


def sidecar_path(source: Path) -> Path:
    """Where the JSON calibration of ``source`` goes (the file need not exist)."""
    return source / "intrinsics.json" if source.is_dir() else source.with_name(source.name + ".intrinsics.json")


def _k(d: dict) -> np.ndarray:
    return np.array([[float(d["fx"]), 0.0, float(d["cx"])], [0.0, float(d["fy"]), float(d["cy"])], [0, 0, 1.0]])


def _read_json(path: Path) -> Calibration:
    """``{"fx", "fy", "cx", "cy", "width", "height"}`` for every frame, or ``{"images": {"<file name>":
    {"fx", "fy", "cx", "cy"}, ...}, "width", "height"}`` for one K per image (a stereo pair whose cameras
    differ)."""
    try:
        d = json.loads(path.read_text())
        per_image = d.get("images")
        if per_image is not None:
            by_name = tuple((f"^{re.escape(Path(name).stem.lower())}$", _k(v)) for name, v in per_image.items())
            if not by_name:
                raise ValueError("'images' is empty")
            k = by_name[0][1]
        else:
            by_name, k = None, _k(d)
        size = (int(d["width"]), int(d["height"])) if "width" in d and "height" in d else None
    except (OSError, ValueError, KeyError, TypeError, AttributeError) as exc:
        raise CalibrationError(f"{path}: cannot read fx, fy, cx, cy: {exc!r}") from None
    ks = [kk for _, kk in by_name] if by_name else [k]
    if not all(kk[0, 0] > 0 and kk[1, 1] > 0 for kk in ks) or (size is not None and min(size) <= 0):
        raise CalibrationError(f"{path}: focal lengths and size must be positive")
    return Calibration(k, size, path, by_name=by_name)


def _read_kitti(path: Path, camera: int) -> Calibration:
    try:
        projections = parse_kitti_projections(path.read_text())
    except (OSError, ValueError) as exc:
        raise CalibrationError(f"{path}: {exc}") from None
    if camera >= len(projections):
        raise CalibrationError(f"{path}: no P{camera} for camera {camera}")
    return Calibration(projections[camera][:, :3].copy(), None, path)


def _read_middlebury(path: Path, text: str) -> Calibration:
    try:
        c = parse_middlebury_calib(text)
    except ValueError as exc:
        raise CalibrationError(f"{path}: {exc}") from None
    if c.size is not None and min(c.size) <= 0:
        raise CalibrationError(f"{path}: width and height must be positive")
    return Calibration(c.cam0, c.size, path, by_name=(("^im0|left", c.cam0), ("^im1|right", c.cam1)))


def find_calibration(source: Path) -> Calibration | None:
    """The calibration that comes with ``source`` (a video file or an image folder), or None. Looked for, in
    this order:

    - ``<video>.intrinsics.json`` beside a video file, or ``intrinsics.json`` inside an image folder:
      ``{"fx": .., "fy": .., "cx": .., "cy": .., "width": W, "height": H}``, pixels of a W x H image (the
      source size when W, H are left out; a video's in display orientation); or, for a folder whose images
      have different cameras, ``{"images": {"<file name>": {"fx", "fy", "cx", "cy"}, ...}, "width": W,
      "height": H}`` with every image named;
    - KITTI's ``calib.txt`` in the parent of an image folder named ``image_0`` / ``image_l`` / ``image_1`` /
      ``image_r`` / ``image_2`` / ``image_3`` (:mod:`stages.common.calib_files`), for the source size;
    - Middlebury's stereo ``calib.txt`` inside an image folder (a file with a ``cam0=`` line): ``cam0`` for
      the left image (name starting with ``im0``, or containing ``left``), ``cam1`` for the right one
      (``im1``, ``im1E``, ``im1L``, or ``right``), for the source size. The two differ in cx, so sfm gives
      such a pair one camera per frame; one K for both would reconstruct a projectively distorted scene that
      fits the matches exactly (a rectified pair cannot tell)."""
    sidecar = sidecar_path(source)
    if sidecar.is_file():
        return _read_json(sidecar)
    if source.is_dir() and source.name in KITTI_IMAGE_DIRS and (source.parent / "calib.txt").is_file():
        return _read_kitti(source.parent / "calib.txt", KITTI_IMAGE_DIRS[source.name])
    inside = source / "calib.txt"
    if source.is_dir() and inside.is_file():
        try:
            text = inside.read_text()
        except (OSError, UnicodeDecodeError) as exc:
            raise CalibrationError(f"{inside}: {exc!r}") from None
        if is_middlebury_calib(text):
            return _read_middlebury(inside, text)
    return None
