"""What a workdir holds for each clip, gathered for looking at: where the clip stopped and why, every stage's
current row, and the deepest geometry it reached (frames, cameras, sparse points, depth, valid masks, the
fused point cloud).

A clip's scene is its exported scene when export ran, else the ``scene/`` of the deepest geometry stage
(consistency, mvs, sfm); images missing from that scene come from another stage's scene of the same
frames or from ingest's frames. A clip that stopped before sfm has frames only. Cameras are
camera-from-world (OpenCV axes); points are in the scene's world frame and scale.
"""

from __future__ import annotations

import json
import logging
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from annotate.evaluation.workdir import PREDICTION_STAGES, ClipOutcome, clip_outcomes, stage_order, stop_point
from manifests.inspect import current_rows
from stages.common.layout import LayoutError, Scene, is_scene_dir, read_scene
from stages.export.colmap_export import find_model_dir
from stages.export.fused import FUSED_FILE, fuse_scene, read_fused
from stages.export.layout_export import base_scene_name
from stages.export.stage import Config as ExportConfig

log = logging.getLogger(__name__)


@dataclass
class ClipView:
    """One clip as the viewer and the report show it.

    ``rows``: {stage: current manifest row} of every stage that has one. ``frames``: RGB uint8 (H, W, 3)
    frames (the scene's when there is one, else ingest's), ``frame_names`` beside them. ``scene``: the
    deepest scene (None before sfm). ``sparse_xyz`` (P, 3) float64 and ``sparse_rgb`` (P, 3) uint8: the
    COLMAP points in the scene's world. ``fused_xyz`` (M, 3) and ``fused_rgb`` (M, 3) float64 in [0, 1]:
    the exported fused.ply when there is one. ``scene_stage``: the stage that wrote ``scene``.
    """

    outcome: ClipOutcome
    name: str
    rows: dict[str, dict[str, Any]] = field(default_factory=dict)
    frames: list[np.ndarray] = field(default_factory=list)
    frame_names: list[str] = field(default_factory=list)
    scene: Scene | None = None
    scene_stage: str | None = None
    sparse_xyz: np.ndarray | None = None
    sparse_rgb: np.ndarray | None = None
    fused_xyz: np.ndarray | None = None
    fused_rgb: np.ndarray | None = None

    def release(self) -> None:
        """Drop the frames and the geometry (rows, outcome and name stay): a report holds one clip's arrays
        at a time."""
        self.frames, self.scene, self.sparse_xyz, self.sparse_rgb, self.fused_xyz, self.fused_rgb = (
            [], None, None, None, None, None
        )  # fmt: skip

    @property
    def clip_id(self) -> str:
        return self.outcome.clip_id

    @property
    def accepted(self) -> bool:
        return self.outcome.accepted

    @property
    def reason_code(self) -> str | None:
        """The stopping row's ``reason_code`` where its stage writes one, else None."""
        row = self.rows.get(self.outcome.stage) or {}
        return None if self.accepted else row.get("reason_code")


def _ingest_frames(workdir: Path, row: dict[str, Any] | None) -> tuple[list[str], Path] | None:
    if not row or row["status"] != "ok" or not row["artifact_dir"]:
        return None
    art = workdir / row["artifact_dir"]
    try:
        entries = json.loads((art / "frames.json").read_text())
    except (OSError, json.JSONDecodeError):
        return None
    return [e["name"] for e in entries], art / "frames"


def _read_rgb(path: Path) -> np.ndarray | None:
    bgr = cv2.imread(str(path), cv2.IMREAD_COLOR)
    return None if bgr is None else cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)


def _scene_images(workdir: Path, clip_id: str, scene: Scene, ingest: tuple[list[str], Path] | None) -> None:
    """Fill ``scene.images`` from a sibling stage's scene of the same frames, or from ingest's frames."""
    for other in sorted((workdir / "clips" / clip_id).glob("*/scene")):
        if is_scene_dir(other) and (other / "images").is_dir():
            try:
                sib = read_scene(other, load_depths=False)
            except LayoutError:
                continue
            if sib.images is not None and sib.image_names == scene.image_names:
                scene.images = sib.images
                return
    if ingest is not None:
        images = [_read_rgb(ingest[1] / n) for n in scene.image_names]
        if all(im is not None for im in images):
            scene.images = images  # type: ignore[assignment]


def _sparse(model_dir: Path | None) -> tuple[np.ndarray, np.ndarray] | None:
    if model_dir is None:
        return None
    import pycolmap

    rec = pycolmap.Reconstruction(str(model_dir))
    pts = list(rec.points3D.values())
    if not pts:
        return None
    return np.array([p.xyz for p in pts], dtype=np.float64), np.array([p.color for p in pts], dtype=np.uint8)


def _names(outcomes: list[ClipOutcome]) -> dict[str, str]:
    """A readable, unique name per clip: its source's scene name, with an id prefix where names clash."""
    base = {o.clip_id: base_scene_name(o.source) for o in outcomes}
    counts: dict[str, int] = {}
    for b in base.values():
        counts[b] = counts.get(b, 0) + 1
    return {c: (b if counts[b] == 1 else f"{b}-{c[:8]}") for c, b in base.items()}


def select_clips(outcomes: list[ClipOutcome], wanted: list[str] | None) -> list[ClipOutcome]:
    """The outcomes whose clip id starts with, or whose name or source stem equals, one of ``wanted``
    (all of them when ``wanted`` is empty); KeyError naming what matched nothing."""
    if not wanted:
        return outcomes
    names = _names(outcomes)
    out, missing = [], []
    for w in wanted:
        hit = [o for o in outcomes if o.clip_id.startswith(w) or names[o.clip_id] == w or Path(o.source).stem == w]
        if not hit:
            missing.append(w)
        out.extend(o for o in hit if o not in out)
    if missing:
        raise KeyError(f"no clip matches {', '.join(missing)}")
    return out


def _outcome_without_ingest(
    workdir: Path, clip_id: str, rows: dict[str, dict[str, Any]], order: list[str]
) -> ClipOutcome:
    """Where a clip that has rows but no ingest row got to (a workdir assembled by hand or by a test)."""
    stage, accepted, reason = stop_point(rows, order, order[0])
    prediction = None
    export = rows.get("export")
    if export and export["status"] == "ok" and export.get("export_path") and Path(export["export_path"]).is_dir():
        prediction = Path(export["export_path"])
    quality = rows.get("quality") or {}
    if prediction is None and quality.get("scene_dir") and is_scene_dir(workdir / quality["scene_dir"]):
        prediction = workdir / quality["scene_dir"]
    for s in PREDICTION_STAGES if prediction is None else ():
        row = rows.get(s)
        if row and row["artifact_dir"] and is_scene_dir(workdir / row["artifact_dir"] / "scene"):
            prediction = workdir / row["artifact_dir"] / "scene"
            break
    source = next(r["source"] for r in rows.values())
    return ClipOutcome(clip_id, source, accepted, stage, reason, prediction, None)


def all_outcomes(workdir: str | Path) -> list[ClipOutcome]:
    """Every clip of ``workdir``: those with an ingest row (:func:`clip_outcomes`), then any others."""
    workdir = Path(workdir)
    order = stage_order(workdir)
    outcomes = clip_outcomes(workdir)
    seen = {o.clip_id for o in outcomes}
    rows = {s: {r["clip_id"]: r for r in current_rows(workdir, s).to_pylist()} for s in order}
    others = sorted({c for r in rows.values() for c in r} - seen)
    extra = [_outcome_without_ingest(workdir, c, {s: r[c] for s, r in rows.items() if c in r}, order) for c in others]
    return outcomes + sorted(extra, key=lambda o: o.source)


def load_clips(workdir: str | Path, wanted: list[str] | None = None, max_frames: int | None = None) -> list[ClipView]:
    """:func:`iter_clips` as a list."""
    return list(iter_clips(workdir, wanted, max_frames))


def iter_clips(
    workdir: str | Path, wanted: list[str] | None = None, max_frames: int | None = None, limit: int | None = None
) -> Iterator[ClipView]:
    """Every clip of ``workdir`` (or those ``wanted``, see :func:`select_clips`; at most ``limit``), in
    source order, each read when it is asked for. Clips without a scene keep at most ``max_frames`` of
    ingest's frames, evenly spread (all when None)."""
    workdir = Path(workdir)
    every = all_outcomes(workdir)
    outcomes = select_clips(every, wanted)[:limit]
    names = _names(every)
    rows = {s: {r["clip_id"]: r for r in current_rows(workdir, s).to_pylist()} for s in stage_order(workdir)}
    for o in outcomes:
        v = ClipView(o, names[o.clip_id], {s: r[o.clip_id] for s, r in rows.items() if o.clip_id in r})
        ingest = _ingest_frames(workdir, v.rows.get("ingest"))
        if o.prediction is not None:
            _load_geometry(workdir, v, o.prediction, ingest)
        if v.scene is None and ingest is not None:
            names_i, folder = ingest
            pick = list(range(len(names_i)))
            if max_frames is not None and len(names_i) > max_frames:
                pick = np.linspace(0, len(names_i) - 1, max_frames).round().astype(int).tolist()
            for i in pick:
                im = _read_rgb(folder / names_i[i])
                if im is not None:
                    v.frames.append(im)
                    v.frame_names.append(names_i[i])
        yield v


def _load_geometry(workdir: Path, v: ClipView, pred: Path, ingest: tuple[list[str], Path] | None) -> None:
    """Scene, sparse points and fused cloud of a clip whose deepest scene is ``pred``. A scene with depth
    but no fused.ply (a clip that stopped after mvs) is fused here, with the export stage's default voxel."""
    try:
        scene = read_scene(pred)
    except LayoutError as exc:
        log.warning("%s: cannot read %s: %s", v.clip_id[:8], pred, exc)
        return
    exported = (pred / "export.json").is_file()
    v.scene, v.scene_stage = scene, "export" if exported else pred.parent.name.split("-")[0]
    if scene.images is None:
        _scene_images(workdir, v.clip_id, scene, ingest)
    v.frames, v.frame_names = list(scene.images or []), list(scene.image_names)
    model = find_model_dir(pred / "sparse") if exported else None
    sfm = v.rows.get("sfm")
    if model is None and sfm and sfm["artifact_dir"]:
        model = find_model_dir(workdir / sfm["artifact_dir"] / "sparse")
    sparse = _sparse(model)
    if sparse is not None:
        v.sparse_xyz, v.sparse_rgb = sparse
    if (pred / FUSED_FILE).is_file():
        cloud = read_fused(pred / FUSED_FILE)
    elif scene.depths is not None and scene.images is not None:
        cloud = fuse_scene(scene, ExportConfig().fused_voxel)
    else:
        return
    v.fused_xyz, v.fused_rgb = cloud.points, cloud.colors
