"""A workdir's clips as a Rerun recording (https://rerun.io), for the viewer or an ``.rrd`` file. Entities, per clip ``clips/<name>`` (every entity static)::

    status                          markdown: source, verdict, the stage that stopped it and why
    world/cameras/<frame>           camera-from-world transform and pinhole (the frustum), per frame
    world/cameras/<frame>/image     the frame (JPEG)
    world/cameras/<frame>/depth     z-depth in scene units (when mvs ran)
    world/cameras/<frame>/valid     valid-pixel mask, 1 = valid (when the scene has masks)
    world/sparse                    the COLMAP points, coloured
    world/fused                     the fused point cloud (fused.ply), coloured
    frames/<frame>                  ingest's frames, for a clip that stopped before sfm

``world`` is the scene's frame (camera-from-world poses, OpenCV camera axes) in the scene's scale.
Intrinsics are given to Rerun with pixel centres at +0.5, its convention (and COLMAP's).
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from annotate.visual.clips import ClipView
from stages.common.geometry import camera_centers
from stages.common.layout import FILE_PIXEL_CENTER, Scene, shift_principal_point

if TYPE_CHECKING:  # rerun loads only when a recording is made
    import rerun as rr
    import rerun.blueprint as rrb

APPLICATION_ID = "annotate"
#: Frustum depth as a share of the median distance between consecutive camera centres (min: 1 % of
#: the sparse cloud's extent), so frusta neither overlap much nor vanish.
FRUSTUM_SHARE = 0.8


def _status_markdown(clip: ClipView) -> str:
    o = clip.outcome
    lines = [f"# {clip.name}", "", f"- clip id: `{clip.clip_id}`", f"- source: `{o.source}`"]
    if clip.accepted:
        lines.append(f"- **accepted** (last stage: {o.stage})")
    else:
        code = f" (`{clip.reason_code}`)" if clip.reason_code else ""
        lines.append(f"- **stopped at {o.stage}**{code}: {o.reason or 'no reason given'}")
    if clip.scene is not None:
        lines.append(f"- geometry from: {clip.scene_stage}, {len(clip.scene)} frames")
    return "\n".join(lines) + "\n"


def _size(scene: Scene, i: int, k: np.ndarray) -> list[int]:
    """[width, height] of frame ``i``: its image's, else its recorded size, else twice the principal point."""
    if scene.images is not None:
        return [scene.images[i].shape[1], scene.images[i].shape[0]]
    if scene.image_sizes is not None:
        return list(scene.image_sizes[i])
    return [round(2 * k[0, 2]), round(2 * k[1, 2])]


def _frustum_depth(scene: Scene, sparse_xyz: np.ndarray | None) -> float:
    c = camera_centers(scene.cam_from_worlds)
    step = float(np.median(np.linalg.norm(np.diff(c, axis=0), axis=1))) if len(c) > 1 else 0.0
    floor = 0.0
    if sparse_xyz is not None and len(sparse_xyz) > 1:
        floor = 0.01 * float(np.linalg.norm(np.ptp(sparse_xyz, axis=0)))
    return max(FRUSTUM_SHARE * step, floor, 1e-3)


def log_clip(rec: rr.RecordingStream, clip: ClipView, jpeg_quality: int = 85) -> None:
    """Log one clip under ``clips/<name>`` (see the module docstring)."""
    import rerun as rr

    root = f"clips/{clip.name}"
    rec.log(f"{root}/status", rr.TextDocument(_status_markdown(clip), media_type=rr.MediaType.MARKDOWN), static=True)
    scene = clip.scene
    if scene is None:
        for name, image in zip(clip.frame_names, clip.frames, strict=True):
            rec.log(f"{root}/frames/{Path(name).stem}", rr.Image(image).compress(jpeg_quality), static=True)
        return
    world = f"{root}/world"
    rec.log(world, rr.ViewCoordinates.RIGHT_HAND_Y_DOWN, static=True)
    rec.log(
        f"{world}/cameras",
        rr.AnnotationContext([(0, "invalid", (0, 0, 0, 0)), (1, "valid", (40, 200, 60, 110))]),
        static=True,
    )
    distance = _frustum_depth(scene, clip.sparse_xyz)
    ks = shift_principal_point(scene.intrinsics, FILE_PIXEL_CENTER)
    for i, name in enumerate(scene.image_names):
        cam = f"{world}/cameras/{Path(name).stem}"
        pose = scene.cam_from_worlds[i]
        rec.log(
            cam,
            rr.Transform3D(translation=pose[:, 3], mat3x3=pose[:, :3], relation=rr.TransformRelation.ChildFromParent),
            static=True,
        )
        rec.log(
            cam,
            rr.Pinhole(image_from_camera=ks[i], resolution=_size(scene, i, ks[i]), camera_xyz=rr.ViewCoordinates.RDF,
                       image_plane_distance=distance),
            static=True,
        )  # fmt: skip
        if scene.images is not None:
            rec.log(f"{cam}/image", rr.Image(scene.images[i]).compress(jpeg_quality), static=True)
        if scene.depths is not None:
            depth = np.where(np.isfinite(scene.depths[i]), scene.depths[i], 0).astype(np.float32)
            rec.log(f"{cam}/depth", rr.DepthImage(depth, meter=1.0), static=True)
        if scene.masks is not None:
            rec.log(f"{cam}/valid", rr.SegmentationImage(scene.masks[i].astype(np.uint8)), static=True)
    if clip.sparse_xyz is not None:
        rec.log(f"{world}/sparse", rr.Points3D(clip.sparse_xyz, colors=clip.sparse_rgb, radii=rr.Radius.ui_points(2.0)),
                static=True)  # fmt: skip
    if clip.fused_xyz is not None:
        rgb = np.round(np.clip(clip.fused_rgb, 0, 1) * 255).astype(np.uint8) if clip.fused_rgb is not None else None
        rec.log(f"{world}/fused", rr.Points3D(clip.fused_xyz, colors=rgb, radii=rr.Radius.ui_points(1.5)), static=True)


def blueprint(clips: Sequence[ClipView]) -> rrb.Blueprint:
    """One tab per clip: the 3D scene (or its frames) beside its status, and the middle frame's image,
    depth and valid mask."""
    import rerun.blueprint as rrb

    tabs = []
    for clip in clips:
        root = f"clips/{clip.name}"
        status = rrb.TextDocumentView(origin=f"{root}/status", name="status")
        if clip.scene is None:
            tabs.append(rrb.Horizontal(rrb.Spatial2DView(origin=f"{root}/frames", name="frames"), status,
                                       column_shares=[3, 1], name=clip.name))  # fmt: skip
            continue
        mid = f"{root}/world/cameras/{Path(clip.scene.image_names[len(clip.scene) // 2]).stem}"
        tabs.append(
            rrb.Horizontal(
                rrb.Spatial3DView(origin=f"{root}/world", name="3D"),
                rrb.Vertical(status, rrb.Spatial2DView(origin=mid, name="middle frame"), row_shares=[1, 2]),
                column_shares=[3, 1],
                name=clip.name,
            )
        )
    return rrb.Blueprint(rrb.Tabs(*tabs), collapse_panels=False)


def build_recording(clips: Sequence[ClipView], save: str | Path | None = None) -> None:
    """Log ``clips`` to a Rerun recording written to ``save`` (an ``.rrd`` file, complete when this returns),
    or, when ``save`` is None, streamed to a Rerun viewer started here (it needs a display)."""
    import rerun as rr

    rec = rr.RecordingStream(APPLICATION_ID)
    bp = blueprint(clips)
    if save is not None:
        rec.save(str(save), default_blueprint=bp)
    else:
        rec.spawn(default_blueprint=bp)
    for clip in clips:
        log_clip(rec, clip)
    rec.flush()
    rec.disconnect()
