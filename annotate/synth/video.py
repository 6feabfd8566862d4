"""Encode frames to an mp4 with PyAV (H.264 via libx264 when this build has it, else MPEG-4 part 2).

The default is lossless H.264 (``crf=0``: exact in YUV 4:2:0; RGB differs from the PNG frames only by
the chroma subsampling). Lossy libx264 output was not reproducible here: the same PNG frames gave
different bytes, and decoded frames up to 38 grey levels apart, depending on the process's CPU affinity
and what it had loaded before (Open3D's ray caster, OpenCV's bundled FFmpeg), even at ``threads=1``;
borderline test figures moved with it. A lossless stream decodes to the same frames whatever bitstream
the encoder chose, so every render of a preset feeds the pipeline identical pixels. :func:`encode_png_dir`
still encodes in a fresh interpreter, which keeps the bytes (and so the content-hashed clip ids) stable
in the common case.
"""

from __future__ import annotations

import argparse
import logging
import os
import subprocess
import sys
from collections.abc import Iterable, Sequence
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


def encode_mp4(path: str | Path, frames: Iterable[np.ndarray], fps: float, crf: int = 0, speed: str = "medium") -> str:
    """Write (H, W, 3) uint8 RGB frames (even H and W) to ``path`` as yuv420p at ``fps``. Every frame
    becomes exactly one decoded frame, in order. ``crf``: libx264 quality, 0 = lossless (the MPEG-4
    fallback is always lossy); ``speed``: libx264 preset (``ultrafast`` ... ``veryslow``; a lossless
    stream decodes to the same frames whatever the preset). Returns the codec used. Not atomic: write to
    a temp path and rename."""
    codec = pick_codec()
    rate = Fraction(fps).limit_denominator(1001)
    with av.open(str(path), mode="w") as container:
        stream = container.add_stream(codec, rate=rate)
        stream.pix_fmt = "yuv420p"
        if codec == "libx264":
            stream.options = {"crf": str(crf), "preset": speed, "threads": "1"}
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


def encode_image_folder(
    folder: str | Path, path: str | Path, *, fps: float, max_side: int, speed: str = "ultrafast"
) -> str:
    """Encode the images of ``folder`` (``.png`` / ``.jpg`` / ``.jpeg``, file-name order; grey ones as RGB)
    to ``path`` as a lossless ``fps`` video, each shrunk (INTER_AREA) to at most ``max_side`` pixels on its
    longest side and to even width and height. Returns the codec used."""
    import cv2

    files = sorted(f for f in Path(folder).iterdir() if f.suffix.lower() in (".png", ".jpg", ".jpeg"))
    if not files:
        raise ValueError(f"no images in {folder}")

    def frames() -> Iterable[np.ndarray]:
        for f in files:
            rgb = cv2.cvtColor(cv2.imread(str(f), cv2.IMREAD_COLOR), cv2.COLOR_BGR2RGB)
            s = min(1.0, max_side / max(rgb.shape[:2]))
            w, h = 2 * max(1, round(rgb.shape[1] * s / 2)), 2 * max(1, round(rgb.shape[0] * s / 2))
            yield cv2.resize(rgb, (w, h), interpolation=cv2.INTER_AREA)

    return encode_mp4(path, frames(), fps, speed=speed)


def encode_png_dir(frames_dir: str | Path, path: str | Path, fps: float, crf: int = 0) -> str:
    """Encode the ``*.png`` frames of ``frames_dir`` (file-name order) to ``path`` in a fresh Python
    process (see the module docstring). Returns the codec used; RuntimeError if encoding failed."""
    root = Path(__file__).resolve().parents[2]
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join(p for p in (str(root), env.get("PYTHONPATH", "")) if p)
    cmd = [
        sys.executable,
        "-m",
        "annotate.synth.video",
        str(frames_dir),
        str(path),
        "--fps",
        repr(float(fps)),
        "--crf",
        str(crf),
    ]
    proc = subprocess.run(cmd, capture_output=True, text=True, env=env, check=False)
    if proc.returncode != 0:
        raise RuntimeError(f"encoding {frames_dir} -> {path} failed: {proc.stderr.strip()[-2000:]}")
    return proc.stdout.strip()


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m annotate.synth.video FRAMES_DIR OUT.mp4 --fps F``: the worker of :func:`encode_png_dir`."""
    import cv2

    ap = argparse.ArgumentParser(prog="python -m annotate.synth.video", description="encode a PNG folder to mp4")
    ap.add_argument("frames_dir", type=Path)
    ap.add_argument("out", type=Path)
    ap.add_argument("--fps", type=float, required=True)
    ap.add_argument("--crf", type=int, default=0)
    args = ap.parse_args(argv)
    files = sorted(args.frames_dir.glob("*.png"))
    if not files:
        ap.error(f"no PNG frames in {args.frames_dir}")
    frames = (cv2.cvtColor(cv2.imread(str(f), cv2.IMREAD_COLOR), cv2.COLOR_BGR2RGB) for f in files)
    print(encode_mp4(args.out, frames, args.fps, args.crf))
    return 0


if __name__ == "__main__":
    sys.exit(main())
