"""The trainer's data source: exported scenes, from the unified layout or from WebDataset shards.

Both formats yield the same scene dicts (numpy arrays, N frames of one scene): ``scene`` (the directory
name), ``names`` (N frame file names), ``images`` ((N, H, W, 3) uint8 RGB; a list when sizes differ),
``depths`` ((N, H, W) float32 z-depth, 0 = invalid, or None), ``masks`` ((N, H, W) bool, True = valid, or
None), ``cam_from_worlds`` ((N, 3, 4) float64 camera-from-world, OpenCV axes), ``intrinsics`` ((N, 3, 3)
float64 pixels, pixel centres at integers: the files' +0.5 convention converted, see stages.common.layout),
``sources`` (per frame the source file name or frame index) and ``ranking`` ((N, N) int32, or None).

The layout is read through the export root's ``sequence_list.txt`` (the allowlist), its scenes from
``<root>/scenes/`` (or from the root itself when the root has no ``scenes/``); shards are
``<root>/shards/<scene>-NNNNNN.tar``, restricted to the same allowlist when the root has one.
``SceneSource(root).scenes()`` picks whichever format is there (the layout first).
"""

from __future__ import annotations

import io
import json
import logging
import random
import re
from collections.abc import Iterator, Mapping, Sequence
from pathlib import Path
from typing import Any, Literal

import cv2
import numpy as np
import OpenEXR

from stages.common.layout import PIXEL_CENTER_KEY, SEQUENCE_LIST_FILE, read_scene, shift_principal_point
from stages.export.layout_export import SCENE_DIR

log = logging.getLogger(__name__)

SceneDict = dict[str, Any]
_SHARD_NAME = re.compile(r"(?P<scene>.+)-(?P<index>\d{6})\.tar")


class TrainerDataError(ValueError):
    """An export root has neither a sequence list nor shards, or a scene's samples are inconsistent."""


def read_sequence_list(root: str | Path) -> list[str] | None:
    """Scene names of the allowlist under ``root``, in order; None when there is no list."""
    path = Path(root) / SEQUENCE_LIST_FILE
    if not path.is_file():
        return None
    return [line.strip() for line in path.read_text().splitlines() if line.strip() and not line.startswith("#")]


def scene_dir_of(root: str | Path) -> Path:
    """The directory holding an export root's scenes: ``<root>/scenes``, or ``root`` for an older root."""
    root = Path(root)
    return root / SCENE_DIR if (root / SCENE_DIR).is_dir() else root


def _stack(arrays: Sequence[np.ndarray]) -> np.ndarray | list[np.ndarray]:
    return np.stack(arrays) if len({a.shape for a in arrays}) == 1 else list(arrays)


class LayoutSource:
    """Scenes of the unified layout under an export root, in allowlist order."""

    def __init__(self, root: str | Path, scenes: Sequence[str] | None = None) -> None:
        self.root = Path(root)
        names = list(scenes) if scenes is not None else read_sequence_list(self.root)
        if names is None:
            raise TrainerDataError(f"{self.root}: no {SEQUENCE_LIST_FILE}")
        self.names = names
        self.scene_dir = scene_dir_of(self.root)

    def scene_names(self) -> list[str]:
        return list(self.names)

    def load(self, name: str) -> SceneDict:
        sc = read_scene(self.scene_dir / name)
        images = sc.images if sc.images is not None else []
        return {
            "scene": name,
            "names": list(sc.image_names),
            "images": _stack(images),
            "depths": None if sc.depths is None else np.asarray(sc.depths, dtype=np.float32),
            "masks": sc.masks,
            "cam_from_worlds": np.asarray(sc.cam_from_worlds, dtype=np.float64),
            "intrinsics": np.asarray(sc.intrinsics, dtype=np.float64),
            "sources": list(sc.sources) if sc.sources is not None else list(sc.image_names),
            "ranking": None if sc.ranking is None else np.asarray(sc.ranking, dtype=np.int32),
        }

    def scenes(self, names: Sequence[str] | None = None) -> Iterator[SceneDict]:
        for name in self.names if names is None else names:
            yield self.load(name)


def _decode_png(data: bytes, flags: int) -> np.ndarray:
    arr = cv2.imdecode(np.frombuffer(data, np.uint8), flags)
    if arr is None:
        raise TrainerDataError("undecodable image in a shard sample")
    return arr


def decode_exr(data: bytes) -> np.ndarray:
    """(H, W) float32 from the bytes of a one-channel EXR file."""
    with OpenEXR.File(io.BytesIO(data), separate_channels=True) as f:
        channels = f.channels()
        ch = channels["Y"] if "Y" in channels else next(iter(channels.values()))
        return np.asarray(ch.pixels, dtype=np.float32)


def decode_sample(sample: Mapping[str, Any]) -> dict[str, Any]:
    """One raw WebDataset sample (bytes per key) to a frame dict (image, depth, mask, meta)."""
    meta = json.loads(sample["json"])
    img_key = "png" if "png" in sample else "jpg"
    out: dict[str, Any] = {
        "meta": meta,
        "image": cv2.cvtColor(_decode_png(sample[img_key], cv2.IMREAD_COLOR), cv2.COLOR_BGR2RGB),
        "depth": None,
        "mask": None,
    }
    if "depth.exr" in sample:
        out["depth"] = decode_exr(sample["depth.exr"])
    elif "depth.npy" in sample:
        out["depth"] = np.load(io.BytesIO(sample["depth.npy"])).astype(np.float32, copy=False)
    if "mask.png" in sample:
        out["mask"] = _decode_png(sample["mask.png"], cv2.IMREAD_GRAYSCALE) > 127
    return out


def _frames_to_scene(frames: list[dict[str, Any]]) -> SceneDict:
    metas = [f["meta"] for f in frames]
    name = metas[0]["scene"]
    if [m["index"] for m in metas] != list(range(len(metas))) or metas[0]["n_frames"] != len(metas):
        raise TrainerDataError(f"scene {name!r}: shard samples are incomplete or out of order")
    has_depth = all(f["depth"] is not None for f in frames)
    has_mask = all(f["mask"] is not None for f in frames)
    rows = [m.get("ranking") for m in metas]
    return {
        "scene": name,
        "names": [m["name"] for m in metas],
        "images": _stack([f["image"] for f in frames]),
        "depths": np.stack([f["depth"] for f in frames]) if has_depth else None,
        "masks": np.stack([f["mask"] for f in frames]) if has_mask else None,
        "cam_from_worlds": np.array([m["cam_from_world"] for m in metas], dtype=np.float64),
        "intrinsics": shift_principal_point(
            [m["K"] for m in metas], -np.array([m.get(PIXEL_CENTER_KEY, 0.0) for m in metas])
        ),
        "sources": [m["source"] for m in metas],
        "ranking": np.array(rows, dtype=np.int32) if all(r is not None for r in rows) else None,
    }


class ShardSource:
    """Scenes of the WebDataset shards under ``<root>/shards`` (each shard holds one scene's frames)."""

    def __init__(self, root: str | Path, scenes: Sequence[str] | None = None) -> None:
        self.root = Path(root)
        shard_dir = self.root / "shards"
        by_scene: dict[str, list[Path]] = {}
        for p in sorted(shard_dir.glob("*.tar")) if shard_dir.is_dir() else []:
            m = _SHARD_NAME.fullmatch(p.name)
            if m:
                by_scene.setdefault(m["scene"], []).append(p)
        allow = list(scenes) if scenes is not None else read_sequence_list(self.root)
        if allow is None:
            allow = sorted(by_scene)
        missing = [n for n in allow if n not in by_scene]
        if missing:
            log.warning("%s: %d allowlisted scene(s) have no shards, e.g. %s", self.root, len(missing), missing[0])
        self.shards = {n: by_scene[n] for n in allow if n in by_scene}
        if not self.shards:
            raise TrainerDataError(f"{shard_dir}: no shards of any allowlisted scene")

    def scene_names(self) -> list[str]:
        return list(self.shards)

    def urls(self, name: str) -> list[str]:
        return [str(p) for p in self.shards[name]]

    def load(self, name: str) -> SceneDict:
        import webdataset as wds

        # Splitting by node / worker happens per scene (SceneDataset), never inside one.
        ds = wds.WebDataset(self.urls(name), shardshuffle=False, nodesplitter=None, workersplitter=None)
        return _frames_to_scene([decode_sample(s) for s in ds])

    def scenes(self, names: Sequence[str] | None = None) -> Iterator[SceneDict]:
        for name in self.shards if names is None else names:
            yield self.load(name)


class SceneSource:
    """One interface over an export root: ``format`` "layout", "shards" or "auto" (the layout when the
    root has a sequence list, else the shards)."""

    def __init__(
        self,
        root: str | Path,
        format: Literal["auto", "layout", "shards"] = "auto",
        scenes: Sequence[str] | None = None,
    ) -> None:
        root = Path(root)
        if format == "auto":
            format = "layout" if (root / SEQUENCE_LIST_FILE).is_file() else "shards"
        self.format = format
        self._impl: LayoutSource | ShardSource = (LayoutSource if format == "layout" else ShardSource)(root, scenes)

    def scene_names(self) -> list[str]:
        return self._impl.scene_names()

    def load(self, name: str) -> SceneDict:
        return self._impl.load(name)

    def scenes(self, names: Sequence[str] | None = None) -> Iterator[SceneDict]:
        return self._impl.scenes(names)

    def __iter__(self) -> Iterator[SceneDict]:
        return self.scenes()

    def __len__(self) -> int:
        return len(self.scene_names())


def sample_views(n_frames: int, n_views: int, rng: random.Random, window: int | None = None) -> list[int]:
    """Sorted frame indices of one training sample: ``n_views`` distinct frames (all of them when the
    scene has fewer) from a local temporal window of ``window`` frames around a random anchor (the
    paper samples video frames from a local window rather than by covisibility)."""
    k = min(n_views, n_frames)
    w = n_frames if window is None else max(k, min(window, n_frames))
    start = rng.randrange(0, n_frames - w + 1)
    return sorted(rng.sample(range(start, start + w), k))


def select_views(scene: SceneDict, idx: Sequence[int]) -> SceneDict:
    """The scene dict restricted to frames ``idx`` (ranking is dropped: it indexes the full scene)."""
    idx = list(idx)
    out = dict(scene)
    for key in ("images", "depths", "masks", "cam_from_worlds", "intrinsics"):
        v = scene[key]
        if v is None:
            continue
        out[key] = v[idx] if isinstance(v, np.ndarray) else [v[i] for i in idx]
    out["names"] = [scene["names"][i] for i in idx]
    out["sources"] = [scene["sources"][i] for i in idx]
    out["ranking"] = None
    return out


def torch_dataset(
    source: SceneSource, *, n_views: int | None = None, window: int | None = None, seed: int = 0, epochs: int = 1
):
    """A ``torch.utils.data.IterableDataset`` over ``source``: each item is one scene dict (all frames,
    or ``n_views`` frames from a local ``window`` when given). Scenes are split between DataLoader
    workers by index, so every scene is read by exactly one worker per epoch. Use
    ``DataLoader(ds, batch_size=None)``: frame counts and sizes differ between scenes."""
    import torch.utils.data as tud

    class _SceneIterable(tud.IterableDataset):
        def __iter__(self) -> Iterator[SceneDict]:
            info = tud.get_worker_info()
            wid, nw = (0, 1) if info is None else (info.id, info.num_workers)
            names = source.scene_names()
            for epoch in range(epochs):
                rng = random.Random(seed * 1_000_003 + epoch * 7919 + wid)
                for i, name in enumerate(names):
                    if i % nw != wid:
                        continue
                    scene = source.load(name)
                    if n_views is not None:
                        n = len(scene["names"])
                        scene = select_views(scene, sample_views(n, n_views, rng, window))
                    yield scene

        def __len__(self) -> int:
            return len(source) * epochs

    return _SceneIterable()
