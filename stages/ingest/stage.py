"""The ``ingest`` stage: a video file or an image folder to sampled, resized, lossless frames.

Artifacts (in the stage's artifact directory)::

    frames/00000.png ...   RGB frames in display orientation, max side <= ``max_side``
    frames.json            [{"name": "00000.png", "source": <decoded-frame index | file name>,
                             "width": w, "height": h, "scale": s, "source_width": W, "source_height": H,
                             "intrinsics": [[fx, 0, cx], [0, fy, cy], [0, 0, 1]] (only with a calibration)},
                            ...]

``scale`` is written-size / source-size per frame; an intrinsics matrix of the source maps to the
written frame with c' = (c + 0.5) s - 0.5, f' = f s. ``intrinsics``: the calibration that came with the
input (:mod:`stages.ingest.calibration`), at the written frame's size, pixel centres at integers.
"""

from __future__ import annotations

import json
import logging
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import cv2

from stages.base import ClipInput, Resources, Stage, StageConfig, StageContext, StageError, StageResult
from stages.ingest.calibration import find_calibration
from stages.ingest.media import MediaInfo, content_hash, folder_sizes, probe, read_frames, sample_indices
from stages.ingest.schema import INGEST
from stages.registry import register

log = logging.getLogger(__name__)


class IngestError(StageError):
    """Frames of a readable source could not be decoded or written."""

    code = "frame_io"


@dataclass(frozen=True)
class Config(StageConfig):
    """Frame sampling. Videos: ``target_fps`` first (raised when that would give fewer than
    ``min_frames``), then ``stride``, then at most ``max_frames`` evenly spaced. Image folders: every
    ``stride``-th image, then at most ``max_frames`` evenly spaced."""

    target_fps: float | None = 6.0  #: frames per second kept from a video; None keeps every frame
    stride: int = 1  #: keep every stride-th frame after fps sampling
    max_frames: int = 64  #: cap per clip, so BA and MVS stay minutes on a CPU
    min_frames: int = 2  #: fewer usable frames than this rejects the clip
    dense_min_frames: int = 24  #: a video that target_fps would sample below this gets this many frames, evenly
    max_side: int = 640  #: longest side of written frames, pixels (never upscaled)
    png_compression: int = 1  #: 0-9; lossless either way, 1 is fast
    calibration: bool = True  #: read a calibration file that comes with the input (stages.ingest.calibration)

    def __post_init__(self) -> None:
        if self.target_fps is not None and self.target_fps <= 0:
            raise ValueError("ingest.target_fps must be positive or None")
        if self.stride < 1 or self.max_frames < 1 or self.min_frames < 1 or self.max_side < 16:
            raise ValueError("ingest: stride, max_frames, min_frames must be >= 1 and max_side >= 16")


#: What each rejection code means.
REASON_CODES = {
    "ingest.duplicate": "the input list names this source on an earlier line",
    "ingest.too_few_frames": "fewer frames in the source, or sampled from it, than min_frames",
}


@register
class IngestStage(Stage):
    name = "ingest"
    version = 3
    requires = ()
    Config = Config
    resources = Resources(cpus=1, memory_mb=2048)
    schema = INGEST
    reason_codes = REASON_CODES

    def _indices(self, n_frames: int, fps: float | None) -> tuple[list[int], float | None]:
        cfg = self.config
        target, cap = cfg.target_fps, cfg.max_frames
        if fps and target and n_frames / fps * target < cfg.dense_min_frames:
            # A short video: fps sampling would leave too few views; take dense_min_frames evenly instead.
            target, cap = None, min(cap, cfg.dense_min_frames)
        idx = sample_indices(n_frames, fps, target_fps=target, stride=cfg.stride, max_frames=cap)
        eff = None
        if fps and len(idx) > 1:
            eff = (len(idx) - 1) / ((idx[-1] - idx[0]) / fps)
        return idx, eff

    def process(self, clip: ClipInput, upstream: Mapping[str, Mapping[str, Any]], ctx: StageContext) -> StageResult:
        cfg = self.config
        if clip.duplicate_of is not None:
            return StageResult.rejected(
                f"duplicate of line {clip.duplicate_of} of {clip.list_file}", reason_code="ingest.duplicate"
            )
        info = probe(clip.source)  # MediaError subclasses name the problem; the runner records them
        columns: dict[str, Any] = {
            "source_kind": info.kind,
            "fps": info.fps,
            "duration": info.duration,
            "codec": info.codec,
            "rotation": info.rotation,
            "n_source_frames": info.n_frames,
            "source_width": info.width,
            "source_height": info.height,
            "uniform_size": info.uniform_size,
        }
        if info.n_frames < cfg.min_frames:
            return StageResult.rejected(
                f"{info.n_frames} frame(s) in the source; at least {cfg.min_frames} needed",
                reason_code="ingest.too_few_frames",
                **columns,
            )
        indices, eff_fps = self._indices(info.n_frames, info.fps)
        frames_dir = ctx.artifact_dir / "frames"
        frames_dir.mkdir()
        entries = []
        for i, (key, rgb) in enumerate(read_frames(clip.source, indices, max_side=cfg.max_side, info=info)):
            name = f"{i:05d}.png"
            bgr = cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR)
            if not cv2.imwrite(str(frames_dir / name), bgr, [cv2.IMWRITE_PNG_COMPRESSION, cfg.png_compression]):
                raise IngestError(f"could not write frame {name}")
            entries.append({"name": name, "source": key, "width": rgb.shape[1], "height": rgb.shape[0]})
        columns["content_hash"] = content_hash(clip.source)
        if len(entries) != len(indices):
            raise IngestError(f"decoded {len(entries)} of {len(indices)} requested frames")
        src_sizes = _source_sizes(info, entries)
        cal = find_calibration(Path(clip.source)) if cfg.calibration else None
        for e, (sw, sh) in zip(entries, src_sizes, strict=True):
            e["scale"] = e["width"] / sw if sw else 1.0
            e["source_width"], e["source_height"] = sw, sh
            if cal is not None:
                e["intrinsics"] = cal.for_frame((sw, sh), (e["width"], e["height"]), e["source"]).tolist()
        columns["calibration"] = str(cal.path) if cal is not None else None
        (ctx.artifact_dir / "frames.json").write_text(json.dumps(entries, indent=0))
        columns.update(
            n_frames=len(entries),
            sample_fps=eff_fps,
            width=entries[0]["width"],
            height=entries[0]["height"],
            scale=entries[0]["scale"],
        )
        if len(entries) < cfg.min_frames:
            return StageResult.rejected(
                f"only {len(entries)} frames sampled; at least {cfg.min_frames} needed",
                reason_code="ingest.too_few_frames",
                **columns,
            )
        return StageResult(columns=columns)


def _source_sizes(info: MediaInfo, entries: list[dict[str, Any]]) -> list[tuple[int, int]]:
    """Source (display) size of each written frame: the probed size for videos; per file for folders."""
    if info.kind == "video" or info.uniform_size:
        return [(info.width, info.height)] * len(entries)
    sizes = {name: (w, h) for name, w, h in folder_sizes(info.path)}
    return [sizes[e["source"]] for e in entries]
