"""WebDataset tar shards of an exported scene, written with ``webdataset.ShardWriter``.

One sample per frame, in frame order; a scene's samples go to ``<scene>-000000.tar``, ``<scene>-000001.tar``
... (a new shard starts once ``max_bytes`` is reached), so every shard holds one scene only. Keys of a
sample (the bytes are those of the layout's files, so both formats agree exactly): ``__key__``
(``<scene>/<frame stem>``; WebDataset splits the member name ``fountain/00003.png`` at the first dot of its
base name); ``png`` or ``jpg``; ``depth.exr`` (float32 z-depth, one channel ``Y``) or ``depth.npy``, 0 =
invalid, absent without depth; ``mask.png`` (uint8, 255 = valid), absent without masks; ``json``
(``scene``, ``index``, ``name``, ``source``, ``n_frames``, ``K`` (3 x 3 pixels), ``pixel_center_offset``
0.5 (as intrinsics.npy), ``cam_from_world`` (3 x 4, OpenCV), ``ranking`` (row i of ranking.npy or null)).
K and cam_from_world are the scene's ``.npy`` values at full (repr) precision, so they read back bit-exactly.
"""

from __future__ import annotations

import io
import json
import logging
import re
from pathlib import Path
from typing import Literal

import numpy as np

from stages.common.exr import read_depth_exr
from stages.common.layout import FILE_PIXEL_CENTER, PIXEL_CENTER_KEY, Scene

log = logging.getLogger(__name__)

SHARD_PATTERN = "{scene}-%06d.tar"


def shard_regex(scene: str) -> re.Pattern[str]:
    """Matches exactly the shard file names of ``scene`` (not those of ``scene-abcd1234``)."""
    return re.compile(re.escape(scene) + r"-\d{6}\.tar")


def frame_meta(scene: Scene, scene_name: str, i: int, file_k: np.ndarray, file_cam: np.ndarray) -> dict:
    """The ``json`` member of frame ``i`` (see the module docstring); ``file_k`` (3, 3) and ``file_cam``
    (3, 4) are row ``i`` of the scene's ``intrinsics.npy`` and ``cam_from_worlds.npy``."""
    return {
        "scene": scene_name,
        "index": i,
        "name": scene.image_names[i],
        "source": None if scene.sources is None else scene.sources[i],
        "n_frames": len(scene),
        "K": np.asarray(file_k, dtype=np.float64).tolist(),
        PIXEL_CENTER_KEY: FILE_PIXEL_CENTER,
        "cam_from_world": np.asarray(file_cam, dtype=np.float64).tolist(),
        "ranking": None if scene.ranking is None else np.asarray(scene.ranking[i]).tolist(),
    }


def write_scene_shards(
    scene_dir: Path,
    scene: Scene,
    scene_name: str,
    out_dir: Path,
    *,
    max_bytes: float,
    depth_format: Literal["exr", "npy"] = "exr",
) -> list[Path]:
    """Write the shards of the exported scene at ``scene_dir`` (already written; ``scene`` holds its
    names, cameras and sources) into ``out_dir``. Returns the shard paths in order."""
    import webdataset as wds

    out_dir.mkdir(parents=True, exist_ok=True)
    pattern = str(out_dir / SHARD_PATTERN.format(scene=scene_name.replace("%", "%%")))
    written: list[str] = []
    has_depth = (scene_dir / "depths").is_dir()
    has_masks = (scene_dir / "masks").is_dir()
    file_ks, file_cams = np.load(scene_dir / "intrinsics.npy"), np.load(scene_dir / "cam_from_worlds.npy")
    # mtime 0: identical content gives identical tar bytes on every rerun.
    with wds.ShardWriter(pattern, maxsize=max_bytes, verbose=0, post=written.append, mtime=0.0) as sink:
        for i, name in enumerate(scene.image_names):
            stem, ext = Path(name).stem, Path(name).suffix.lstrip(".")
            meta = frame_meta(scene, scene_name, i, file_ks[i], file_cams[i])
            image_bytes = (scene_dir / "images" / name).read_bytes()
            sample: dict[str, object] = {"__key__": f"{scene_name}/{stem}", ext: image_bytes}
            if has_depth:
                depth_path = scene_dir / "depths" / f"{stem}.exr"
                if depth_format == "exr":
                    sample["depth.exr"] = depth_path.read_bytes()
                else:
                    buf = io.BytesIO()
                    np.save(buf, read_depth_exr(depth_path))
                    sample["depth.npy"] = buf.getvalue()
            if has_masks:
                sample["mask.png"] = (scene_dir / "masks" / f"{stem}.png").read_bytes()
            sample["json"] = json.dumps(meta).encode()
            sink.write(sample)
    paths = [Path(p) for p in written]
    log.debug("%s: %d frame(s) in %d shard(s)", scene_name, len(scene), len(paths))
    return paths
