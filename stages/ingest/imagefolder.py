"""Image folders as clips: listing, probing and decoding with OpenCV.

A folder clip is the image files directly inside one folder (no recursion), in natural name order. Hidden
files and files with other extensions (READMEs, JSON) are ignored. Images are decoded with
``cv2.imdecode`` (EXIF orientation applied, grey and 16-bit images become 8-bit 3-channel, alpha dropped).
"""

from __future__ import annotations

from collections.abc import Iterator, Sequence
from pathlib import Path

import cv2
import numpy as np

from stages.ingest.mediabase import (
    IMAGE_EXTENSIONS,
    CorruptMedia,
    EmptyMedia,
    MediaInfo,
    UnsupportedMedia,
    check_indices,
    check_path,
    natural_key,
    to_display,
)


def list_images(folder: str | Path) -> list[Path]:
    """Image files directly in ``folder`` (extension in IMAGE_EXTENSIONS, any case), natural name order.

    Hidden files (name starting with ".") and sub-folders are ignored.

    Raises:
        MediaNotFound: the folder does not exist.
        UnsupportedMedia: ``folder`` is a file.
    """
    root = check_path(folder)
    if not root.is_dir():
        raise UnsupportedMedia("not a folder", folder)
    files = [
        p for p in root.iterdir() if not p.name.startswith(".") and p.suffix.lower() in IMAGE_EXTENSIONS and p.is_file()
    ]
    return sorted(files, key=lambda p: natural_key(p.name))


def _clip_images(folder: str | Path) -> list[Path]:
    """list_images, but an empty or image-less folder is an error."""
    files = list_images(folder)
    if files:
        return files
    others = [p for p in Path(folder).iterdir() if not p.name.startswith(".")]
    if not others:
        raise EmptyMedia("empty folder", folder)
    raise UnsupportedMedia(
        f"not a folder of images: none of its {len(others)} entries has an image extension "
        f"({', '.join(IMAGE_EXTENSIONS)})",
        folder,
    )


def jpeg_is_complete(data: bytes) -> bool:
    """True when JPEG ``data`` reaches its end-of-image marker.

    Walks the marker segments (skipping their payloads, so an EXIF thumbnail's marker does not count) and
    the entropy-coded scans (where 0xFF is always followed by 0x00 or a restart marker). OpenCV decodes a
    truncated JPEG without an error (it fills the rest grey), so this is what catches one. Bytes after the
    end-of-image marker (phone trailers) are allowed.
    """
    n = len(data)
    if n < 4 or data[:2] != b"\xff\xd8":
        return False
    i = 2
    while True:
        j = data.find(b"\xff", i)
        if j < 0 or j + 1 >= n:
            return False
        m = data[j + 1]
        if m == 0xD9:
            return True
        if m == 0xFF:  # fill byte before a marker
            i = j + 1
        elif m in (0x00, 0x01, 0xD8) or 0xD0 <= m <= 0xD7:  # stuffed byte, TEM, SOI, restart: no length
            i = j + 2
        else:
            if j + 4 > n:
                return False
            i = j + 2 + int.from_bytes(data[j + 2 : j + 4], "big")
            if i > n:
                return False


def decode_image(file: Path, folder: str | Path) -> np.ndarray:
    """Decode one image file to RGB uint8 (H, W, 3), EXIF orientation applied.

    Raises:
        CorruptMedia: empty, truncated or undecodable file (the message names the file).
    """
    try:
        data = file.read_bytes()
    except OSError as e:
        raise CorruptMedia(f"cannot read image {file.name}: {e.strerror}", folder) from e
    if not data:
        raise CorruptMedia(f"empty image file {file.name} (0 bytes)", folder)
    if data[:2] == b"\xff\xd8" and not jpeg_is_complete(data):
        raise CorruptMedia(f"truncated JPEG image {file.name}", folder)
    image = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR_RGB)
    if image is None or image.size == 0:
        raise CorruptMedia(f"cannot decode image {file.name}", folder)
    return image


def folder_sizes(folder: str | Path) -> list[tuple[str, int, int]]:
    """(file name, width, height) in pixels of every image of a folder clip, in clip order.

    Decodes every image (this is also the integrity check). Raises like :func:`probe_folder`.
    """
    return _sizes(_clip_images(folder), folder)


def _sizes(files: list[Path], folder: str | Path) -> list[tuple[str, int, int]]:
    sizes = []
    for f in files:
        h, w = decode_image(f, folder).shape[:2]
        sizes.append((f.name, w, h))
    return sizes


def probe_folder(folder: str | Path) -> MediaInfo:
    """MediaInfo of a folder clip. Decodes every image once, so a corrupt one fails here, not mid-pipeline.

    Raises:
        EmptyMedia: the folder has no entries (hidden files aside).
        UnsupportedMedia: it has entries but no image files.
        CorruptMedia: an image is empty, truncated or undecodable (named in the message).
    """
    root = check_path(folder)
    files = _clip_images(root)
    sizes = _sizes(files, root)
    _, w, h = sizes[0]
    return MediaInfo(
        kind="images",
        path=str(root),
        n_frames=len(files),
        fps=None,
        width=w,
        height=h,
        rotation=0,
        duration=None,
        codec=",".join(sorted({f.suffix.lower().lstrip(".") for f in files})),
        uniform_size=all((sw, sh) == (w, h) for _, sw, sh in sizes),
    )


def read_folder_frames(
    folder: str | Path, indices: Sequence[int], *, max_side: int | None
) -> Iterator[tuple[str, np.ndarray]]:
    """Yield (file name, RGB uint8 (H, W, 3)) for the images at ``indices`` (positions in list_images order).

    Validates eagerly (before the first frame): the folder, and that indices are increasing and in range.
    """
    files = _clip_images(folder)
    wanted = [int(i) for i in indices]
    check_indices(wanted, len(files))

    def frames() -> Iterator[tuple[str, np.ndarray]]:
        for i in wanted:
            yield files[i].name, to_display(decode_image(files[i], folder), 0, max_side)

    return frames()
