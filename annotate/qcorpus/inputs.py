"""Put a corpus item on disk as a pipeline input with its ground truth beside it.

Under the corpus folder ``OUT``::

    OUT/videos/NAME.mp4        synthetic clip (lossless, or libx264 at the item's crf)
    OUT/frames/NAME/           its lossless frames
    OUT/gt/NAME/               its GT scene (unified layout); for a real case a link to OUT/gt-real/CASE
    OUT/real/NAME/<folder>/    a real case's kept images (links), with the calibration file the case has
    OUT/gt-real/CASE/          the case's GT converted once (annotate.gt)

Materialising is idempotent: a complete item is kept.
"""

from __future__ import annotations

import json
import logging
import os
import uuid
from pathlib import Path

from annotate.qcorpus.plan import REAL_CASES, CorpusItem, corpus_presets, varied_preset
from annotate.synth.clip import render_preset
from annotate.synth.video import encode_mp4
from annotate.synth.writer import clip_paths, is_complete, load_frames, write_clip

log = logging.getLogger(__name__)

__all__ = ["input_path", "materialise"]

#: real case -> calibration file inside the case that ingest reads beside the image folder (KITTI), or a
#: JSON calibration turned into the Middlebury calib.txt ingest reads inside the folder
_KITTI_CALIB = {"kitti_odometry_seq_a": "calib.txt"}
_MIDDLEBURY_JSON = {"middlebury2014_motorcycle_stereo": "gt/calib.json"}


def input_path(out: Path, item: CorpusItem) -> Path:
    """The pipeline input of ``item``: its video, or its image folder."""
    if item.real:
        return out / "real" / item.name / REAL_CASES[item.source][0]
    return clip_paths(out, item.name).video


def _render(out: Path, item: CorpusItem) -> None:
    if is_complete(out, item.name):
        return
    preset = varied_preset(corpus_presets()[item.source], item.seed, item.n_frames)
    clip = render_preset(preset, seed=item.seed, n_frames=item.n_frames, size=item.size, name=item.name)
    clip.meta.update(corpus_item=item.name, crf=item.crf)
    paths = write_clip(out, clip)
    if item.crf > 0:  # replace the lossless video with a lossy encode of the same frames
        tmp = paths.video.with_name(f".{item.name}-{uuid.uuid4().hex[:6]}.mp4")
        encode_mp4(tmp, load_frames(paths.frames), clip.fps, crf=item.crf, speed="veryfast")
        os.replace(tmp, paths.video)


def _real_gt(out: Path, case: str, shared: Path) -> Path:
    target = out / "gt-real" / case
    if not (target / "cam_from_worlds.npy").is_file():
        from annotate.gt import ReaderOptions, convert

        convert(shared / case, target, "auto", ReaderOptions())
    return target


def _link(src: Path, dst: Path) -> None:
    if not dst.exists() and not dst.is_symlink():
        dst.symlink_to(src.resolve())


def _real(out: Path, item: CorpusItem, shared: Path) -> None:
    case = item.source
    folder_name = REAL_CASES[case][0]
    gt = _real_gt(out, case, shared)
    folder = input_path(out, item)
    done = folder.parent / ".complete"
    if not done.is_file():
        folder.mkdir(parents=True, exist_ok=True)
        src = shared / case / folder_name
        images = sorted(p for p in src.iterdir() if p.suffix.lower() in (".png", ".jpg", ".jpeg"))
        for k in item.frames:
            _link(images[k], folder / images[k].name)
        if case in _KITTI_CALIB:
            _link(shared / case / _KITTI_CALIB[case], folder.parent / _KITTI_CALIB[case])
        if case in _MIDDLEBURY_JSON:
            from stages.common.calib_files import format_middlebury_calib, middlebury_calib_from_json

            c = middlebury_calib_from_json(json.loads((shared / case / _MIDDLEBURY_JSON[case]).read_text()))
            (folder / "calib.txt").write_text(format_middlebury_calib(c))
        done.write_text(json.dumps(list(item.frames)))
    (out / "gt").mkdir(parents=True, exist_ok=True)
    _link(gt, out / "gt" / item.name)


def materialise(out: str | Path, item: CorpusItem, shared: str | Path) -> Path:
    """Render or link ``item`` under ``out`` (layout in the module docstring); returns its input path.
    ``shared`` is the folder holding the real cases."""
    out = Path(out)
    if item.real:
        _real(out, item, Path(shared))
    else:
        _render(out, item)
    return input_path(out, item)
