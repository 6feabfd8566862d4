"""The vggt-omega unified scene layout: read and write one scene directory (:class:`Scene`).

Pixel centres: in every file, ``intrinsics.npy`` follows vggt-omega (and COLMAP, nerfstudio): the centre of
pixel (col, row) is at (col + 0.5, row + 0.5), so a centred 320-wide camera has cx = 160. In memory
(:class:`Scene` and all our geometry code) the centre of pixel (col, row) is at (col, row), cx = 159.5.
:func:`write_scene` adds 0.5 to cx and cy, :func:`read_scene` subtracts it. ``meta.json`` records the file's
convention (``pixel_center_offset``: 0.5); a ``meta.json`` without the key means offset 0 (integer centres);
a scene without ``meta.json`` comes from another producer of the vggt-omega layout and has offset 0.5.

Files of a scene of N frames: ``images/``, ``depths/`` (float32 z-depth EXR, 0 = invalid), ``masks/`` (255 =
valid), ``dynamic_masks/`` (255 = moving; synthetic GT), ``image_names.json`` (the order of every per-frame
array), ``cam_from_worlds.npy`` (N, 3, 4) camera-from-world in OpenCV axes and ``intrinsics.npy`` (N, 3, 3)
(float64; float32 in exports), ``ranking.npy``, ``sources.json``, ``meta.json``. Depths, masks, dynamic
masks, ranking and sources are optional. Depth and translations share one scale.
"""

from __future__ import annotations

import json
import os
import shutil
import uuid
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np

from stages.common.exr import read_depth_exr, write_depth_exr
from stages.common.threads import thread_map

SEQUENCE_LIST_FILE = "sequence_list.txt"
META_FILE = "meta.json"
#: ``meta.json`` key: where a file's intrinsics put the centre of pixel (0, 0), in pixels (0.5 or 0).
PIXEL_CENTER_KEY = "pixel_center_offset"
#: The offset every scene is written with: vggt-omega's loader, COLMAP and nerfstudio use it.
FILE_PIXEL_CENTER = 0.5


def shift_principal_point(intrinsics: np.ndarray, offset: float | np.ndarray) -> np.ndarray:
    """(..., 3, 3) pinhole K (bottom row [0, 0, 1]) with ``offset`` pixels (a scalar, or one per leading
    index) added to cx and cy, float64: +0.5 turns our in-memory convention into the files' one, -0.5
    the reverse."""
    k = np.array(intrinsics, dtype=np.float64)
    k[..., 0, 2] += offset
    k[..., 1, 2] += offset
    return k


def file_pixel_center(meta: dict | None) -> float:
    """The pixel-centre offset of a scene's ``intrinsics.npy`` given its parsed ``meta.json`` (None when
    the scene has none); see the module docstring."""
    if meta is None:
        return FILE_PIXEL_CENTER
    return float(meta.get(PIXEL_CENTER_KEY, 0.0))


class LayoutError(ValueError):
    """A scene directory is missing files or its arrays disagree in shape."""


@dataclass
class Scene:
    """One clip's frames and labels, in memory.

    ``images``: list of (H, W, 3) uint8 RGB. ``depths``: (N, H, W) float32 or None.
    ``cam_from_worlds``: (N, 3, 4). ``intrinsics``: (N, 3, 3). Masks: (N, H, W) bool or None.
    ``sources``: per frame a source file name (str) or source frame index (int), or None.
    ``image_sizes``: per frame the image's (width, height) in pixels, the size its intrinsics are in; None
    when unknown (read without images and no image file to read a header from).
    """

    image_names: list[str]
    cam_from_worlds: np.ndarray
    intrinsics: np.ndarray
    images: list[np.ndarray] | None = None
    depths: np.ndarray | None = None
    masks: np.ndarray | None = None
    dynamic_masks: np.ndarray | None = None
    sources: list[str | int] | None = None
    ranking: np.ndarray | None = None
    extra: dict[str, object] = field(default_factory=dict)
    image_sizes: list[tuple[int, int]] | None = None

    def __len__(self) -> int:
        return len(self.image_names)

    def validate(self) -> None:
        n = len(self.image_names)
        if self.cam_from_worlds.shape != (n, 3, 4):
            raise LayoutError(f"cam_from_worlds has shape {self.cam_from_worlds.shape}, expected ({n}, 3, 4)")
        if self.intrinsics.shape != (n, 3, 3):
            raise LayoutError(f"intrinsics has shape {self.intrinsics.shape}, expected ({n}, 3, 3)")
        for name in ("images", "depths", "masks", "dynamic_masks", "sources", "image_sizes"):
            value = getattr(self, name)
            if value is not None and len(value) != n:
                raise LayoutError(f"{name} has {len(value)} entries for {n} frames")


def image_size(path: str | Path) -> tuple[int, int]:
    """(width, height) of an image file from its header, without decoding the pixels. Raises OSError when
    the file cannot be read as an image."""
    from PIL import Image  # a dependency of scikit-image; only the header is read

    with Image.open(path) as im:
        return int(im.width), int(im.height)


def frame_sizes(
    paths: Sequence[str | Path], images: Sequence[np.ndarray] | None = None
) -> list[tuple[int, int]] | None:
    """Per frame the (width, height) of its image: from the decoded (H, W, 3) ``images`` when given, else from
    the headers of the files ``paths``; None when some file is missing. Raises OSError for a file that
    cannot be read as an image."""
    if images is not None:
        return [(int(im.shape[1]), int(im.shape[0])) for im in images]
    if not all(Path(q).is_file() for q in paths):
        return None
    return [image_size(q) for q in paths]


def _atomic_dir(target: Path) -> Path:
    tmp = target.parent / f".{target.name}.tmp-{uuid.uuid4().hex[:8]}"
    tmp.mkdir(parents=True)
    return tmp


def commit_dir(tmp: Path, target: Path) -> None:
    """Move a finished temporary directory into place, replacing an existing ``target`` (the old one is
    renamed to ``.trash-<name>-*`` first, so a crash leaves either the old or the new, never a mix)."""
    if target.exists():
        old = target.parent / f".trash-{target.name}-{uuid.uuid4().hex[:8]}"
        os.replace(target, old)
        os.replace(tmp, target)
        shutil.rmtree(old, ignore_errors=True)
    else:
        os.replace(tmp, target)


def _write_mask_dir(d: Path, names: Sequence[str], masks: np.ndarray, threads: int = 1) -> None:
    d.mkdir()

    def one(k: int) -> None:
        cv2.imwrite(str(d / (Path(names[k]).stem + ".png")), np.where(masks[k], 255, 0).astype(np.uint8))

    thread_map(one, range(len(names)), threads)


def write_scene(
    target: str | Path, scene: Scene, threads: int = 2, camera_dtype: type[np.floating] = np.float64
) -> Path:
    """Write ``scene`` to ``target`` atomically (a temp dir renamed into place); per-frame files are encoded
    on ``threads`` threads (OpenCV's codecs release the GIL). ``cam_from_worlds.npy`` and ``intrinsics.npy``
    are stored as ``camera_dtype`` (float64 between stages; exports use float32 as upstream prefers), the
    intrinsics with pixel centres at +0.5."""
    scene.validate()
    target = Path(target)
    target.parent.mkdir(parents=True, exist_ok=True)
    tmp = _atomic_dir(target)
    try:
        names = list(scene.image_names)
        if scene.images is not None:
            (tmp / "images").mkdir()
            images = scene.images

            def write_image(k: int) -> None:
                bgr = cv2.cvtColor(np.asarray(images[k], dtype=np.uint8), cv2.COLOR_RGB2BGR)
                if not cv2.imwrite(str(tmp / "images" / names[k]), bgr):
                    raise LayoutError(f"could not write image {names[k]}")

            thread_map(write_image, range(len(names)), threads)
        if scene.depths is not None:
            (tmp / "depths").mkdir()
            depths = scene.depths

            def write_depth(k: int) -> None:
                d = np.where(np.isfinite(depths[k]) & (depths[k] > 0), depths[k], 0).astype(np.float32)
                write_depth_exr(tmp / "depths" / (Path(names[k]).stem + ".exr"), d)

            thread_map(write_depth, range(len(names)), threads)
        if scene.masks is not None:
            _write_mask_dir(tmp / "masks", names, scene.masks, threads)
        if scene.dynamic_masks is not None:
            _write_mask_dir(tmp / "dynamic_masks", names, scene.dynamic_masks, threads)
        (tmp / "image_names.json").write_text(json.dumps(names))
        np.save(tmp / "cam_from_worlds.npy", np.asarray(scene.cam_from_worlds, dtype=camera_dtype))
        np.save(tmp / "intrinsics.npy", shift_principal_point(scene.intrinsics, FILE_PIXEL_CENTER).astype(camera_dtype))
        if scene.ranking is not None:
            np.save(tmp / "ranking.npy", np.asarray(scene.ranking))
        if scene.sources is not None:
            (tmp / "sources.json").write_text(json.dumps(list(scene.sources)))
        meta = {**scene.extra, PIXEL_CENTER_KEY: FILE_PIXEL_CENTER}
        (tmp / META_FILE).write_text(json.dumps(meta, indent=1, sort_keys=True))
        commit_dir(tmp, target)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return target


def _read_mask_dir(d: Path, names: Sequence[str]) -> np.ndarray | None:
    if not d.is_dir():
        return None
    out = []
    for name in names:
        m = cv2.imread(str(d / (Path(name).stem + ".png")), cv2.IMREAD_GRAYSCALE)
        if m is None:
            raise LayoutError(f"{d}: missing mask for {name}")
        out.append(m > 127)
    return np.stack(out)


def read_scene(root: str | Path, *, load_images: bool = True, load_depths: bool = True) -> Scene:
    """Read a scene directory written by :func:`write_scene` (or by any producer of the layout). Cameras
    come back as float64, intrinsics in the in-memory convention (pixel centres at integers)."""
    root = Path(root)
    try:
        names = json.loads((root / "image_names.json").read_text())
        cam_from_worlds = np.load(root / "cam_from_worlds.npy")
        intrinsics = np.load(root / "intrinsics.npy")
    except FileNotFoundError as exc:
        raise LayoutError(f"{root} is not a unified-layout scene: {exc.filename} is missing") from exc
    images = None
    if load_images and (root / "images").is_dir():
        images = []
        for name in names:
            bgr = cv2.imread(str(root / "images" / name), cv2.IMREAD_COLOR)
            if bgr is None:
                raise LayoutError(f"{root}: cannot read image {name}")
            images.append(cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB))
    depths = None
    if load_depths and (root / "depths").is_dir():
        depths = np.stack([read_depth_exr(root / "depths" / (Path(n).stem + ".exr")) for n in names])
    try:
        sizes = frame_sizes([root / "images" / name for name in names], images)
    except OSError:
        sizes = None
    sources = json.loads((root / "sources.json").read_text()) if (root / "sources.json").exists() else None
    ranking = np.load(root / "ranking.npy") if (root / "ranking.npy").exists() else None
    meta = json.loads((root / META_FILE).read_text()) if (root / META_FILE).exists() else None
    intrinsics = shift_principal_point(intrinsics, -file_pixel_center(meta))
    extra = {k: v for k, v in (meta or {}).items() if k != PIXEL_CENTER_KEY}
    scene = Scene(
        image_names=list(names),
        cam_from_worlds=np.asarray(cam_from_worlds, dtype=np.float64),
        intrinsics=intrinsics,
        images=images,
        depths=depths,
        masks=_read_mask_dir(root / "masks", names),
        dynamic_masks=_read_mask_dir(root / "dynamic_masks", names),
        sources=sources,
        ranking=ranking,
        extra=extra,
        image_sizes=sizes,
    )
    scene.validate()
    return scene


def is_scene_dir(path: str | Path) -> bool:
    p = Path(path)
    return (p / "image_names.json").is_file() and (p / "cam_from_worlds.npy").is_file()


def write_sequence_list(root: str | Path, scene_names: Sequence[str]) -> Path:
    """Write the allowlist of scene directories under an export root, atomically."""
    root = Path(root)
    path = root / SEQUENCE_LIST_FILE
    tmp = root / f".{SEQUENCE_LIST_FILE}.tmp"
    tmp.write_text("".join(f"{n}\n" for n in scene_names))
    os.replace(tmp, path)
    return path
