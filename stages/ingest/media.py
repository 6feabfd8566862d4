"""The ingest stage's media layer: probe a source, choose frames, decode them, hash the content.

A source is a video file (VIDEO_EXTENSIONS, decoded with PyAV) or a folder of images (IMAGE_EXTENSIONS,
decoded with OpenCV; see :mod:`stages.ingest.imagefolder`). Failures raise a subclass of MediaError whose
message is one line for a user. Nothing here logs, prints or caches.

Video frame numbering: the 0-based index of a frame in the order the decoder returns the video stream's
frames (presentation order), counting every frame. ``probe`` decodes the whole stream once to count the
frames exactly, because container frame counts can be missing or wrong.
"""

from __future__ import annotations

from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Literal

import av
import av.error
import numpy as np
from av.stream import Disposition

from stages.ingest.fingerprint import content_hash, quick_fingerprint
from stages.ingest.imagefolder import folder_sizes, list_images, probe_folder, read_folder_frames
from stages.ingest.mediabase import (
    IMAGE_EXTENSIONS,
    VIDEO_EXTENSIONS,
    CorruptMedia,
    EmptyMedia,
    MediaError,
    MediaInfo,
    MediaNotFound,
    UnsupportedMedia,
    check_indices,
    check_path,
    fit_size,
    rotate_frame,
    sample_indices,
    to_display,
)

__all__ = [
    "IMAGE_EXTENSIONS",
    "VIDEO_EXTENSIONS",
    "CorruptMedia",
    "EmptyMedia",
    "MediaError",
    "MediaInfo",
    "MediaNotFound",
    "UnsupportedMedia",
    "content_hash",
    "display_rotation",
    "fit_size",
    "folder_sizes",
    "list_images",
    "probe",
    "quick_fingerprint",
    "read_frames",
    "rotate_frame",
    "sample_indices",
]

# A decoded count this far below the container's claim means the file lost frames (truncated download).
# A little slack: edit lists and decoder delay can legitimately drop a frame or two at the start.
_TRUNCATION_SLACK_FRAMES = 2
_TRUNCATION_SLACK_FRACTION = 0.01


def _looks_like_video(path: Path) -> bool:
    """Does the file start like one of our containers (MP4/MOV, Matroska/WebM, AVI)?"""
    with path.open("rb") as f:
        head = f.read(12)
    return (
        head[4:8] in (b"ftyp", b"moov", b"mdat", b"free", b"wide", b"skip", b"pnot")
        or head[:4] == b"\x1a\x45\xdf\xa3"
        or (head[:4] == b"RIFF" and head[8:12] == b"AVI ")
    )


def _open(path: Path):
    """Open a video container and pick its video stream; map failures to typed errors."""
    try:
        container = av.open(str(path))
    except av.error.FFmpegError as e:
        if _looks_like_video(path):
            raise CorruptMedia(f"truncated or corrupt video container: {e.strerror}", path) from e
        raise UnsupportedMedia("not a video: the file content is not a known video container", path) from e
    except OSError as e:
        raise MediaError(f"cannot read file: {e.strerror}", path) from e
    streams = [s for s in container.streams.video if not s.disposition & Disposition.attached_pic]
    if not streams:
        container.close()
        raise UnsupportedMedia("not a video: the file has no video stream", path)
    stream = streams[0]
    stream.thread_type = "AUTO"
    return container, stream


def display_rotation(frame_rotation: int | float, rotate_tag: str | None = None) -> int:
    """Degrees clockwise (0/90/180/270) that turn a decoded frame to display orientation.

    Args:
        frame_rotation: PyAV's ``VideoFrame.rotation``, the display matrix's counter-clockwise angle in degrees.
        rotate_tag: the legacy ``rotate`` stream metadata tag (clockwise degrees), used only when the frame has
            no display matrix (``frame_rotation == 0``).

    Raises:
        UnsupportedMedia: the angle is not a multiple of 90 degrees.
    """
    cw = -float(frame_rotation)
    if cw == 0 and rotate_tag:
        try:
            cw = float(rotate_tag)
        except ValueError as e:
            raise UnsupportedMedia(f"unreadable rotate tag {rotate_tag!r}") from e
    q = round(cw / 90.0)
    if abs(cw - 90.0 * q) > 1.0:
        raise UnsupportedMedia(f"display rotation of {cw:g} degrees is not a multiple of 90")
    return int(90 * q) % 360


def _rotation(frame_rotation: int, stream, path: Path) -> int:
    try:
        return display_rotation(frame_rotation, stream.metadata.get("rotate"))
    except UnsupportedMedia as e:
        raise UnsupportedMedia(e.reason, path) from e


def _rate(stream) -> float | None:
    rate = stream.average_rate or stream.guessed_rate
    return float(rate) if rate else None


def _duration(stream, container) -> float | None:
    if stream.duration is not None and stream.time_base:
        return float(stream.duration * stream.time_base)
    if container.duration is not None:
        return container.duration / av.time_base
    return None


def _probe_video(path: Path, count: str) -> MediaInfo:
    container, stream = _open(path)
    with container:
        fps, duration = _rate(stream), _duration(stream, container)
        claimed = stream.frames or (round(duration * fps) if duration and fps else 0)
        n = 0
        first = None  # (width, height, display-matrix rotation) of the first decoded frame
        uniform = True  # mid-stream resolution changes exist; only the decode count can see them
        try:
            if count == "packets":
                for packet in container.demux(stream):
                    if not packet.size:
                        continue
                    n += 1
                    if first is None:  # decoders may hold back the first frames: keep feeding until one comes
                        first = next(((f.width, f.height, f.rotation) for f in stream.decode(packet)), None)
                if first is None and n:
                    first = next(((f.width, f.height, f.rotation) for f in stream.decode(None)), None)
            else:
                stream.codec_context.options = {"skip_loop_filter": "all"}  # ~20% faster, counting only
                for frame in container.decode(stream):
                    if frame.is_corrupt:
                        raise CorruptMedia(f"corrupt video: frame {n} is damaged", path)
                    if first is None:
                        first = (frame.width, frame.height, frame.rotation)
                    uniform = uniform and (frame.width, frame.height) == first[:2]
                    n += 1
        except av.error.FFmpegError as e:
            of = f" of {claimed}" if claimed else ""
            raise CorruptMedia(
                f"truncated or corrupt video: decoding failed after {n}{of} frames ({e.strerror})", path
            ) from e
        if n == 0 or first is None:
            raise EmptyMedia("no decodable video frames", path)
        if claimed - n > max(_TRUNCATION_SLACK_FRAMES, _TRUNCATION_SLACK_FRACTION * claimed):
            raise CorruptMedia(f"truncated video: decoded {n} of {claimed} frames", path)
        rotation = _rotation(first[2], stream, path)
        w, h = (first[1], first[0]) if rotation in (90, 270) else (first[0], first[1])
        return MediaInfo(
            kind="video",
            path=str(path),
            n_frames=n,
            fps=fps,
            width=w,
            height=h,
            rotation=rotation,
            duration=duration if duration is not None else (n / fps if fps else None),
            codec=stream.codec_context.name,
            uniform_size=uniform,
        )


def _classify(path: str | Path) -> tuple[Path, str]:
    """Resolve a source path to (absolute path, "video" | "images"), or raise the typed error."""
    p = check_path(path)
    if p.is_dir():
        return p, "images"
    ext = p.suffix.lower()
    if ext in IMAGE_EXTENSIONS:
        raise UnsupportedMedia("a single image is not a clip: give the folder of images instead", path)
    if ext not in VIDEO_EXTENSIONS:
        raise UnsupportedMedia(
            f"unsupported file type {ext or '(no extension)'!r}: expected a video ({', '.join(VIDEO_EXTENSIONS)}) "
            "or a folder of images",
            path,
        )
    if p.stat().st_size == 0:
        raise EmptyMedia("empty file (0 bytes)", path)
    return p, "video"


def probe(path: str | Path, *, count: Literal["decode", "packets"] = "decode") -> MediaInfo:
    """Describe a video file or an image folder, checking that it is whole.

    Videos: ``count="decode"`` (default) decodes every frame once without colour conversion: exact
    ``n_frames``, and a damaged stream fails here. ``count="packets"`` counts the stream's packets and decodes
    only the first frame (~50x faster; equal to the decoded count for the shared test videos, but a damaged
    packet is then found only by :func:`read_frames`). Either way a count well below the container's claim
    raises CorruptMedia ("truncated video: decoded X of Y frames"). Folders decode every image once.

    Raises:
        MediaNotFound, EmptyMedia, CorruptMedia, UnsupportedMedia: see their docstrings; messages name the
        file and the reason.
    """
    if count not in ("decode", "packets"):
        raise ValueError(f"count must be 'decode' or 'packets', got {count!r}")
    p, kind = _classify(path)
    return probe_folder(p) if kind == "images" else _probe_video(p, count)


def _read_video(path: Path, wanted: list[int], max_side: int | None, info: MediaInfo | None):
    container, stream = _open(path)
    with container:
        targets = iter(wanted)
        target = next(targets, None)
        n = 0
        try:
            for frame in container.decode(stream):
                if frame.is_corrupt:
                    raise CorruptMedia(f"corrupt video: frame {n} is damaged", path)
                if n == target:
                    rotation = info.rotation if info is not None else _rotation(frame.rotation, stream, path)
                    yield n, to_display(frame.to_ndarray(format="rgb24"), rotation, max_side)
                    target = next(targets, None)
                    if target is None:
                        return
                n += 1
        except av.error.FFmpegError as e:
            raise CorruptMedia(f"corrupt video: decoding failed after {n} frames ({e.strerror})", path) from e
    if info is not None:
        raise CorruptMedia(f"video ended after {n} frames but was probed with {info.n_frames}", path)
    raise ValueError(f"frame index {target} out of range: the video has {n} frames")


def read_frames(
    path: str | Path, indices: Sequence[int], *, max_side: int | None, info: MediaInfo | None = None
) -> Iterator[tuple[int | str, np.ndarray]]:
    """Decode the frames at ``indices`` and yield ``(key, RGB uint8 array (H, W, 3))`` in the same order.

    Args:
        path: video file or image folder.
        indices: strictly increasing 0-based frame indices (e.g. from :func:`sample_indices`).
        max_side: frames are shrunk with cv2.INTER_AREA so that ``max(H, W) <= max_side`` pixels
            (sizes from :func:`fit_size`); never enlarged. None keeps the source size.
        info: the source's :func:`probe` result, if at hand (it must describe ``path``): video indices are
            checked against its ``n_frames`` before decoding and its ``rotation`` is used.

    Yields:
        Videos: (decoded-frame index, frame in display orientation). Folders: (file name, image).
        Grey images come out with 3 identical channels.

    Path, extension and index checks run at call time; decoding (and its CorruptMedia) when iterated. Videos
    are decoded sequentially from the start and only the requested frames are converted to RGB.
    """
    if max_side is not None and max_side < 1:
        raise ValueError(f"max_side must be >= 1 or None, got {max_side}")
    p, kind = _classify(path)
    if info is not None and (Path(info.path), info.kind) != (p, kind):
        raise ValueError(f"info describes {info.kind} {info.path}, not {p}")
    if kind == "images":
        return read_folder_frames(p, indices, max_side=max_side)
    wanted = [int(i) for i in indices]
    check_indices(wanted, info.n_frames if info is not None else None)
    if not wanted:
        return iter(())
    return _read_video(p, wanted, max_side, info)
