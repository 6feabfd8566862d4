"""Encode frames to an mp4 with PyAV (H.264 via libx264 when this build has it, else MPEG-4 part 2)."""

from __future__ import annotations

import logging
from collections.abc import Iterable
from fractions import Fraction
from pathlib import Path

import av
import numpy as np

logger = logging.getLogger(__name__)


def pick_codec() -> str:
    """'libx264' if PyAV can encode with it here, else 'mpeg4'."""
    try:
        av.codec.Codec("libx264", "w")
        return "libx264"
    except Exception:  # PyAV raises its own UnknownCodecError subclasses, which vary by version
        logger.warning("libx264 encoder not available in this PyAV build; writing MPEG-4 part 2")
        return "mpeg4"


def encode_mp4(path: str | Path, frames: Iterable[np.ndarray], fps: float, crf: int = 12) -> str:
    """Write (H, W, 3) uint8 RGB frames (even H and W) to ``path`` as yuv420p at ``fps``. Every frame
    becomes exactly one decoded frame, in order. Returns the codec used. Not atomic: write to a temp
    path and rename."""
    codec = pick_codec()
    rate = Fraction(fps).limit_denominator(1001)
    with av.open(str(path), mode="w") as container:
        stream = container.add_stream(codec, rate=rate)
        stream.pix_fmt = "yuv420p"
        if codec == "libx264":
            stream.options = {"crf": str(crf), "preset": "medium", "threads": "1"}
        else:
            stream.bit_rate = 20_000_000
            stream.options = {"qscale": "2"}
        first = True
        for img in frames:
            if first:
                h, w = img.shape[:2]
                if h % 2 or w % 2:
                    raise ValueError(f"yuv420p needs even width and height, got {w}x{h}")
                stream.width, stream.height = w, h
                first = False
            frame = av.VideoFrame.from_ndarray(np.ascontiguousarray(img, dtype=np.uint8), format="rgb24")
            for packet in stream.encode(frame):
                container.mux(packet)
        for packet in stream.encode():
            container.mux(packet)
    return codec


def decode_frames(path: str | Path) -> np.ndarray:
    """All frames of the first video stream as (N, H, W, 3) uint8 RGB."""
    with av.open(str(path)) as container:
        return np.stack([f.to_ndarray(format="rgb24") for f in container.decode(video=0)])
