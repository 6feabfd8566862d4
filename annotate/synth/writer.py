"""Write synthetic clips to disk: the video, the lossless frames and the ground-truth scene.

For a clip NAME under OUT::

    OUT/videos/NAME.mp4      the frames as H.264 (decoded frame i = frames/NAME/{i:05d}.png)
    OUT/frames/NAME/         00000.png ... lossless RGB frames
    OUT/gt/NAME/             unified-layout scene (stages.common.layout) with meta.json
    OUT/videos.txt           one ``videos/NAME.mp4`` per complete clip (the pipeline's input list)
    OUT/frames.txt           one ``frames/NAME`` per complete clip

A clip is rendered into a hidden staging folder under OUT and then renamed into place, the video
last: a clip counts as complete when its video exists, so a killed run never leaves a half clip
that looks whole. Rerunning skips complete clips rendered with the same parameters.
"""

from __future__ import annotations

import json
import logging
import os
import shutil
import time
import uuid
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from annotate.synth.clip import DEFAULT_SIZE, SYNTH_VERSION, SynthClip, render_preset
from annotate.synth.presets import PRESET_NAMES, get_preset
from annotate.synth.video import encode_png_dir
from stages.common.layout import write_scene

logger = logging.getLogger(__name__)
_PARAM_KEYS = ("generator_version", "preset", "seed", "size", "n_frames", "supersample")


@dataclass(frozen=True)
class ClipPaths:
    """Where one clip lives under OUT, and how long it took (0 when it was already there)."""

    name: str
    video: Path
    frames: Path
    gt: Path
    seconds: float = 0.0
    rendered: bool = True


def clip_paths(out: str | Path, name: str) -> ClipPaths:
    out = Path(out)
    return ClipPaths(name, out / "videos" / f"{name}.mp4", out / "frames" / name, out / "gt" / name)


def is_complete(out: str | Path, name: str) -> bool:
    p = clip_paths(out, name)
    return p.video.is_file() and p.frames.is_dir() and (p.gt / "meta.json").is_file()


def _replace_dir(src: Path, dst: Path, trash: Path) -> None:
    dst.parent.mkdir(parents=True, exist_ok=True)
    if dst.exists():
        os.replace(dst, trash / f"old-{dst.name}-{uuid.uuid4().hex[:6]}")
    os.replace(src, dst)


def write_clip(out: str | Path, clip: SynthClip) -> ClipPaths:
    """Write ``clip`` under ``out`` (layout in the module docstring), replacing an existing clip of
    the same name. Returns its paths."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    paths = clip_paths(out, clip.name)
    for stale in out.glob(f".synth-tmp-{clip.name}-*"):  # left by a killed run
        shutil.rmtree(stale, ignore_errors=True)
    stage = out / f".synth-tmp-{clip.name}-{uuid.uuid4().hex[:8]}"
    stage.mkdir()
    try:
        frames = stage / "frames"
        frames.mkdir()
        for fname, img in zip(clip.image_names, clip.images, strict=True):
            if not cv2.imwrite(str(frames / fname), cv2.cvtColor(img, cv2.COLOR_RGB2BGR)):
                raise OSError(f"could not write {frames / fname}")
        write_scene(stage / "gt", clip.to_scene())
        codec = encode_png_dir(frames, stage / "video.mp4", clip.fps)
        logger.debug("%s: encoded %d frames with %s", clip.name, len(clip), codec)
        # Commit: drop the old video first (the clip is incomplete from here), the video last.
        paths.video.unlink(missing_ok=True)
        _replace_dir(frames, paths.frames, stage)
        _replace_dir(stage / "gt", paths.gt, stage)
        paths.video.parent.mkdir(parents=True, exist_ok=True)
        os.replace(stage / "video.mp4", paths.video)
    finally:
        shutil.rmtree(stage, ignore_errors=True)
    return paths


def _same_params(out: Path, name: str, wanted: dict) -> bool:
    if not is_complete(out, name):
        return False
    try:
        meta = json.loads((clip_paths(out, name).gt / "meta.json").read_text())
    except (OSError, ValueError):
        return False
    return all(meta.get(k) == wanted[k] for k in _PARAM_KEYS)


def synth_clip(
    out: str | Path,
    preset: str,
    *,
    seed: int = 0,
    n_frames: int | None = None,
    size: tuple[int, int] = DEFAULT_SIZE,
    name: str | None = None,
    overwrite: bool = False,
    supersample: int = 2,
) -> ClipPaths:
    """Render preset ``preset`` and write it under ``out`` as clip ``name`` (default: the preset
    name). A complete clip with the same parameters is kept unless ``overwrite``."""
    out = Path(out)
    name = name or preset
    n = get_preset(preset).n_frames if n_frames is None else n_frames
    wanted = {
        "generator_version": SYNTH_VERSION,
        "preset": preset,
        "seed": int(seed),
        "size": [int(size[0]), int(size[1])],
        "n_frames": int(n),
        "supersample": int(supersample),
    }
    if not overwrite and _same_params(out, name, wanted):
        logger.info("%s: already complete with the same parameters, skipped", name)
        p = clip_paths(out, name)
        return ClipPaths(p.name, p.video, p.frames, p.gt, 0.0, rendered=False)
    t0 = time.perf_counter()
    clip = render_preset(preset, seed=seed, n_frames=n, size=size, supersample=supersample, name=name)
    p = write_clip(out, clip)
    dt = time.perf_counter() - t0
    logger.info("%s: %d frames %dx%d in %.1f s", name, len(clip), size[0], size[1], dt)
    return ClipPaths(p.name, p.video, p.frames, p.gt, dt, rendered=True)


def _atomic_text(path: Path, text: str) -> None:
    tmp = path.with_name(f".{path.name}.tmp-{uuid.uuid4().hex[:6]}")
    tmp.write_text(text)
    os.replace(tmp, path)


def write_lists(out: str | Path) -> tuple[Path, Path]:
    """(Re)write OUT/videos.txt and OUT/frames.txt listing every complete clip under OUT, presets in
    suite order first, then other clip names alphabetically."""
    out = Path(out)
    gt = out / "gt"
    names = [d.name for d in gt.iterdir() if d.is_dir() and is_complete(out, d.name)] if gt.is_dir() else []
    order = {n: i for i, n in enumerate(PRESET_NAMES)}
    names.sort(key=lambda n: (order.get(n, len(order)), n))
    header = "# synthetic clips with exact ground truth in gt/<name>/ (written by `annotate synth`)\n"
    videos, frames = out / "videos.txt", out / "frames.txt"
    _atomic_text(
        videos, header + "# one video per line, relative to this file\n" + "".join(f"videos/{n}.mp4\n" for n in names)
    )
    _atomic_text(
        frames,
        header + "# one frame folder per line, relative to this file\n" + "".join(f"frames/{n}\n" for n in names),
    )
    return videos, frames


def write_suite(
    out: str | Path,
    *,
    seed: int = 0,
    size: tuple[int, int] = DEFAULT_SIZE,
    n_frames: int | None = None,
    presets: Sequence[str] = PRESET_NAMES,
    overwrite: bool = False,
) -> list[ClipPaths]:
    """Render every preset in ``presets`` under ``out`` (one clip per preset, named after it) and
    write videos.txt / frames.txt. ``n_frames`` None keeps each preset's default."""
    done = [synth_clip(out, p, seed=seed, n_frames=n_frames, size=size, overwrite=overwrite) for p in presets]
    write_lists(out)
    return done


def load_frames(frames_dir: str | Path) -> np.ndarray:
    """(N, H, W, 3) uint8 RGB from a frames/NAME folder, in file-name order."""
    files = sorted(Path(frames_dir).glob("*.png"))
    return np.stack([cv2.cvtColor(cv2.imread(str(f), cv2.IMREAD_COLOR), cv2.COLOR_BGR2RGB) for f in files])
