"""The ``export`` stage: an accepted clip's labels to the outputs the trainer reads.

Under the export root (``export_dir``, default ``<workdir>/export``) it writes ``scenes/<scene>/`` (the
vggt-omega unified layout: images, float32 z-depth EXRs, valid masks, camera-from-world poses in OpenCV axes,
intrinsics with pixel centres at +0.5, ``ranking.npy``, ``sources.json``, nerfstudio's ``transforms.json``, a
``curation.json`` record, a COLMAP ``sparse/`` model, the fused coloured point cloud ``fused.ply``, ``meta.json``
and the ``export.json`` completion marker),
``shards/<scene>-NNNNNN.tar`` (WebDataset), and the root's ``sequence_list.txt``, ``metrics.jsonl`` and
``vggt_omega_dataset.yaml`` (docs/outputs.md lists every file). ``scenes/`` holds scenes only.

Depth and translations share one scale (the upstream scene's). The scene is built in a hidden staging
directory on the same file system and renamed into place under the export root's lock, which also rebuilds
the sequence list from the completion markers, so parallel workers keep it consistent. ``export.json`` is
also copied into the task's artifact directory.
"""

from __future__ import annotations

import json
import logging
import os
import shutil
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

import numpy as np

from stages.base import ClipInput, Resources, Stage, StageConfig, StageContext, StageResult
from stages.common.colmap_logs import route_colmap_logs
from stages.common.layout import SEQUENCE_LIST_FILE, Scene, write_scene
from stages.export.assemble import Assembled, assemble
from stages.export.colmap_export import SparseExport, build_sparse, find_model_dir, write_sparse
from stages.export.curation import FeatureConfig, rebuild_metrics, scene_record
from stages.export.fused import FUSED_FILE, fuse_scene, write_fused
from stages.export.layout_export import (
    MARKER_FILE,
    SHARD_DIR,
    base_scene_name,
    claim_scene_name,
    commit_scene,
    export_lock,
    listed_scenes,
    read_marker,
    rebuild_sequence_list,
    scene_root,
    staging_dir,
    sweep_stale,
    withdraw_scenes,
)
from stages.export.nerfstudio import write_transforms
from stages.export.ranking import covisibility, covisibility_ranking
from stages.export.schema import EXPORT
from stages.export.shards import shard_regex, write_scene_shards
from stages.export.upstream_config import write_dataset_entry
from stages.registry import register

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class Config(StageConfig):
    """Where and what to export."""

    export_dir: str | None = None  #: export root; None -> <workdir>/export; relative paths are relative to the workdir
    write_shards: bool = True  #: also write WebDataset tar shards under <export_dir>/shards/
    shard_max_mb: float = 1024.0  #: a scene's samples roll over to a new shard once one reaches this size (MB)
    shard_depth_format: Literal["exr", "npy"] = "exr"  #: depth member of a sample: depth.exr or depth.npy
    image_format: Literal["png", "jpg"] = "png"  #: png is lossless (exact round trip); jpg is smaller
    write_sparse: bool = True  #: write <scene>/sparse/ (COLMAP) when the sfm stage left a model
    write_ranking: bool = True  #: write <scene>/ranking.npy from covisibility of the sparse points
    min_frames: int = 1  #: fewer exported frames than this rejects the clip
    write_transforms: bool = True  #: write <scene>/transforms.json for nerfstudio
    write_curation: bool = True  #: compute vggt-omega's 38 curation features into <export_dir>/metrics.jsonl
    curation_seed: int = 42  #: seed of the curation features' depth sampling (upstream's default)
    curation_max_points: int = 100_000  #: depth samples per scene for the curation features (upstream's default)
    write_fused: bool = True  #: write <scene>/fused.ply, the coloured point cloud of the valid depth (needs mvs)
    #: fused.ply's voxel edge as a share of the scene's median valid depth (scene units are SfM's arbitrary ones)
    fused_voxel: float = 0.004

    def __post_init__(self) -> None:
        if self.shard_max_mb <= 0 or self.min_frames < 1:
            raise ValueError("export.shard_max_mb must be positive and export.min_frames >= 1")
        if self.fused_voxel < 0:
            raise ValueError("export.fused_voxel must be >= 0 (0: no downsampling)")
        if self.curation_max_points < 100:
            raise ValueError("export.curation_max_points must be at least 100 (upstream's minimum)")

    def feature_config(self) -> FeatureConfig:
        return FeatureConfig(seed=self.curation_seed, max_points=self.curation_max_points)


#: What each rejection code means.
REASON_CODES = {"export.too_few_frames": "fewer frames to export than min_frames"}


@register
class ExportStage(Stage):
    name = "export"
    version = 3
    requires = ("sfm",)
    optional = ("mvs", "consistency", "quality", "masks")
    Config = Config
    resources = Resources(cpus=1, memory_mb=2048)
    schema = EXPORT
    reason_codes = REASON_CODES

    def export_root(self, workdir: Path) -> Path:
        d = self.config.export_dir
        if d is None:
            return (workdir / "export").resolve()
        p = Path(d).expanduser()
        return (p if p.is_absolute() else workdir / p).resolve()

    def process(self, clip: ClipInput, upstream: Mapping[str, Mapping[str, Any]], ctx: StageContext) -> StageResult:
        cfg = self.config
        route_colmap_logs()
        ext = cfg.image_format
        got = assemble(ctx, ext)  # ExportInputError (a StageError) when upstream scenes are unusable
        scene = got.scene
        if len(scene) < cfg.min_frames:
            return StageResult.rejected(
                f"{len(scene)} frame(s) to export; at least {cfg.min_frames} needed",
                reason_code="export.too_few_frames",
            )
        root = self.export_root(ctx.workdir)
        with export_lock(root):
            name = claim_scene_name(root, base_scene_name(clip.source), clip.clip_id)
        staged = staging_dir(root)
        try:
            return self._write(clip, ctx, root, name, staged, got)
        finally:
            shutil.rmtree(staged, ignore_errors=True)

    def outputs_present(self, workdir: Path, row: Mapping[str, Any]) -> bool:
        """The exported scene of an ``ok`` row is still complete in the export root and is this clip's."""
        path = row.get("export_path")
        marker = read_marker(Path(path)) if path else None
        return marker is not None and marker.get("clip_id") == row["clip_id"]

    def finalize(self, workdir: Path, current: Mapping[str, Mapping[str, Any] | None]) -> None:
        """Withdraw the exported scenes of this run's clips that have no ``ok`` export row for the
        current config (rejected or stopped upstream since, or failed): the export root and its sequence
        list only ever hold scenes the current settings accept. Scenes of clips outside this run (e.g.
        other workdirs sharing the root) are left alone."""
        root = self.export_root(workdir)
        stale = {c for c, row in current.items() if row is None or row["status"] != "ok"}
        if not stale or not root.is_dir():
            return
        with export_lock(root):
            removed = withdraw_scenes(root, stale)
            if removed:
                self._refresh_root(root)
        for name in removed:
            log.info("withdrew exported scene %s: its clip is not accepted under the current settings", name)

    def _write(
        self, clip: ClipInput, ctx: StageContext, root: Path, name: str, staged: Path, got: Assembled
    ) -> StageResult:
        cfg = self.config
        scene = got.scene
        sizes = [(im.shape[1], im.shape[0]) for im in scene.images]
        rec, sparse_info = self._sparse(clip, ctx, got, sizes)
        scene.extra = {
            "clip_id": clip.clip_id,
            "source": clip.source,
            "geometry_stage": got.geometry_stage,
            "upstream_frame_names": got.upstream_names,
            "masks_from": got.masks_from,
            "sparse_points": None if sparse_info is None else sparse_info.n_points,
            "sparse_reprojection_px": None if sparse_info is None else sparse_info.mean_reprojection_px,
            "conventions": "cam_from_worlds: OpenCV camera-from-world; intrinsics.npy: pixels, pixel centres at "
            "+0.5; depth: z-depth in the scale of the translations, 0 = invalid",
        }
        scene_dir = write_scene(staged / "scene", scene, camera_dtype=np.float32)
        fused_points, staged_shards = self._write_beside(scene_dir, staged, name, scene, rec, sizes)
        shard_dir = root / SHARD_DIR
        final_shards = [shard_dir / p.name for p in staged_shards]
        marker = {
            "clip_id": clip.clip_id,
            "source": clip.source,
            "scene_name": name,
            "frames": len(scene),
            "has_depth": scene.depths is not None,
            "has_masks": scene.masks is not None,
            "has_sparse": rec is not None and cfg.write_sparse,
            "geometry_stage": got.geometry_stage,
            "fused_points": fused_points,
            "shards": [f"{SHARD_DIR}/{p.name}" for p in staged_shards],
        }
        (scene_dir / MARKER_FILE).write_text(json.dumps(marker, indent=1))
        with export_lock(root):
            target = commit_scene(scene_dir, root, name)
            _commit_shards(shard_dir, name, staged_shards)
            self._refresh_root(root)
            sweep_stale(root)
        (ctx.artifact_dir / MARKER_FILE).write_text(json.dumps(marker, indent=1))
        log.info("exported %s: %d frames -> %s (%d shard(s))", name, len(scene), target, len(final_shards))
        return StageResult(
            columns={
                "scene_name": name,
                "export_path": str(target),
                "shard_paths": [str(p) for p in final_shards],
                "frames_written": len(scene),
                "has_depth": marker["has_depth"],
                "has_masks": marker["has_masks"],
                "has_sparse": marker["has_sparse"],
                "geometry_stage": got.geometry_stage,
            }
        )

    def _sparse(
        self, clip: ClipInput, ctx: StageContext, got: Assembled, sizes: list[tuple[int, int]]
    ) -> tuple[Any, SparseExport | None]:
        """The exported scene's COLMAP model (:func:`build_sparse`) and what it holds, when the settings want
        it or the ranking and sfm has a model (None, None otherwise); sets the scene's covisibility ranking."""
        cfg = self.config
        scene = got.scene
        if not (cfg.write_sparse or cfg.write_ranking):
            return None, None
        model = find_model_dir(ctx.upstream_dir("sfm") / "sparse")
        if model is None:
            log.info("%s: no COLMAP model from sfm; exporting without sparse/ and ranking.npy", clip.clip_id[:8])
            return None, None
        rec, sparse_info = build_sparse(
            model, got.upstream_names, scene.image_names, scene.intrinsics, scene.cam_from_worlds, sizes
        )
        if cfg.write_ranking:
            scene.ranking = covisibility_ranking(covisibility(sparse_info.tracks, len(scene)))
        return rec, sparse_info

    def _write_beside(
        self, scene_dir: Path, staged: Path, name: str, scene: Scene, rec: Any, sizes: list[tuple[int, int]]
    ) -> tuple[int | None, list[Path]]:
        """What the settings add to the written scene: ``sparse/``, ``transforms.json``, the fused point cloud,
        the curation record, and the shards under ``staged/shards``. Returns the fused cloud's points (None
        without one) and the staged shards."""
        cfg = self.config
        if rec is not None and cfg.write_sparse:
            write_sparse(rec, scene_dir / "sparse")
        if cfg.write_transforms:
            write_transforms(scene_dir, scene.image_names, sizes)
        fused_points = None
        if cfg.write_fused and scene.depths is not None:
            cloud = fuse_scene(scene, cfg.fused_voxel)
            write_fused(scene_dir / FUSED_FILE, cloud)
            fused_points = len(cloud)
        if cfg.write_curation:
            status = scene_record(scene_dir, name, cfg.feature_config())["status"]
            log.debug("%s: curation record %s", name, status)
        staged_shards: list[Path] = []
        if cfg.write_shards:
            staged_shards = write_scene_shards(
                scene_dir,
                scene,
                name,
                staged / "shards",
                max_bytes=cfg.shard_max_mb * 1e6,
                depth_format=cfg.shard_depth_format,
            )
        return fused_points, staged_shards

    def _refresh_root(self, root: Path) -> None:
        """Rewrite the root's sequence list, metrics.jsonl and dataset entry. Call under the export lock."""
        rebuild_sequence_list(root)
        if not scene_root(root).is_dir():
            return  # a root written before scenes/ existed: its legacy files stay as they were
        if self.config.write_curation:
            rebuild_metrics(root, scene_root(root), listed_scenes(root), self.config.feature_config())
        write_dataset_entry(root, scene_root(root), root / SEQUENCE_LIST_FILE)


def _commit_shards(shard_dir: Path, scene_name: str, staged: list[Path]) -> None:
    """Move a scene's new shards into place and delete its older shards that the new export does not
    overwrite (an earlier export with more shards). Call under the export lock."""
    shard_dir.mkdir(parents=True, exist_ok=True)
    keep = {p.name for p in staged}
    pattern = shard_regex(scene_name)
    for old in shard_dir.iterdir():
        if pattern.fullmatch(old.name) and old.name not in keep:
            old.unlink()
    for p in staged:
        os.replace(p, shard_dir / p.name)
