"""Evaluate one predicted scene against one GT scene: camera AUC (VGGT protocol) and depth accuracy."""

from __future__ import annotations

import logging
from collections.abc import Sequence
from dataclasses import asdict, dataclass

import cv2
import numpy as np

from annotate.evaluation.matching import SourceKey, match_frames, universe_indices
from annotate.evaluation.metrics import camera_metrics, depth_metrics, focal_error_pct
from stages.common.layout import Scene

logger = logging.getLogger(__name__)

#: The keys of one JSON line of ``annotate eval --json``, in order.
CLIP_METRIC_KEYS = (
    "clip_id",
    "accepted",
    "stage",
    "auc3",
    "auc5",
    "auc30",
    "rra5",
    "rta5",
    "focal_error_pct",
    "registered_fraction",
    "delta125",
    "absrel",
    "valid_fraction",
)


@dataclass(frozen=True)
class ClipMetrics:
    """One clip's scores. Camera scores (auc*, rra5, rta5) and delta125 are percentages (0..100);
    focal_error_pct is the median relative focal-length error of the frames in common, percent (None
    where either side's image sizes are unknown); absrel is a plain ratio; registered_fraction (universe
    frames the prediction has) and valid_fraction (pixels of the evaluated frames where the predicted depth
    is valid) are fractions (0..1). None = not applicable (fewer than 2 universe frames; no GT depth, no
    predicted depth, or no frame in common). ``stage`` names where the prediction came from ("pred" for a
    scene given directly) or the stage that rejected the clip."""

    clip_id: str
    accepted: bool
    stage: str
    auc3: float | None
    auc5: float | None
    auc30: float | None
    rra5: float | None
    rta5: float | None
    focal_error_pct: float | None
    registered_fraction: float | None
    delta125: float | None
    absrel: float | None
    valid_fraction: float | None

    def to_json_dict(self) -> dict[str, object]:
        """Exactly :data:`CLIP_METRIC_KEYS`, JSON-ready."""
        return asdict(self)


def _resize_nearest(a: np.ndarray, shape: tuple[int, int]) -> np.ndarray:
    if a.shape == shape:
        return a
    return cv2.resize(np.asarray(a, dtype=np.float32), (shape[1], shape[0]), interpolation=cv2.INTER_NEAREST)


def _depth_inputs(
    pred: Scene, gt: Scene, pairs: Sequence[tuple[int, int]]
) -> tuple[list[np.ndarray], list[np.ndarray], list[np.ndarray | None], list[np.ndarray | None]]:
    """Per evaluated frame: predicted depth and mask at GT resolution (nearest neighbour), GT depth and mask."""
    assert pred.depths is not None and gt.depths is not None
    p_d, g_d, p_m, g_m = [], [], [], []
    for g, p in pairs:
        shape = gt.depths[g].shape
        p_d.append(_resize_nearest(pred.depths[p], shape))
        p_m.append(None if pred.masks is None else _resize_nearest(pred.masks[p].astype(np.float32), shape) > 0.5)
        g_d.append(gt.depths[g])
        g_m.append(None if gt.masks is None else gt.masks[g])
    return p_d, g_d, p_m, g_m


def evaluate_scene(
    pred: Scene | None,
    gt: Scene,
    universe: Sequence[SourceKey] | None = None,
    *,
    clip_id: str = "",
    accepted: bool = True,
    stage: str = "pred",
) -> ClipMetrics:
    """Score ``pred`` (None = the clip produced nothing) against ``gt``.

    universe: source keys (file names or frame indices, see :mod:`annotate.evaluation.matching`) of the GT
    frames that count; None = all GT frames. Universe frames the prediction lacks are failures: every pair
    touching one gets 180°. Depth is scored on universe frames present in both, with one median scale per
    clip, after resizing the prediction to GT resolution (nearest neighbour). Cameras of both scenes are
    camera-from-world, OpenCV axes; any similarity between their worlds is irrelevant to the metrics.
    """
    uni = universe_indices(gt, universe)
    to_pred = match_frames(pred, gt) if pred is not None else np.full(len(gt), -1, dtype=np.int64)
    pred_idx = to_pred[uni]
    present = pred_idx >= 0
    registered = float(present.mean()) if len(uni) else None
    pred_cams = np.zeros((len(uni), 3, 4))
    if pred is not None and present.any():
        pred_cams[present] = pred.cam_from_worlds[pred_idx[present]]
    cam = camera_metrics(gt.cam_from_worlds[uni], pred_cams, present)
    if cam is None:
        logger.warning("%s: fewer than 2 universe frames; no camera metrics", clip_id or "clip")

    delta = absrel = valid = focal = None
    pairs = [(int(g), int(p)) for g, p in zip(uni, pred_idx, strict=True) if p >= 0]
    if pred is not None and pairs and gt.image_sizes is not None and pred.image_sizes is not None:
        g_idx, p_idx = [g for g, _ in pairs], [p for _, p in pairs]
        focal = focal_error_pct(
            gt.intrinsics[g_idx],
            [gt.image_sizes[g] for g in g_idx],
            pred.intrinsics[p_idx],
            [pred.image_sizes[p] for p in p_idx],
        )
    if pred is not None and pairs and gt.depths is not None:
        if pred.depths is None:
            logger.warning("%s: GT has depth but the prediction has none; depth metrics left empty", clip_id)
        else:
            d = depth_metrics(*_depth_inputs(pred, gt, pairs))
            delta, absrel, valid = d.delta125, d.absrel, d.valid_fraction
            logger.debug("%s: depth scale %s over %d pixels", clip_id, d.scale, d.n_pixels)
    return ClipMetrics(
        clip_id=clip_id,
        accepted=accepted,
        stage=stage,
        auc3=None if cam is None else cam.auc3,
        auc5=None if cam is None else cam.auc5,
        auc30=None if cam is None else cam.auc30,
        rra5=None if cam is None else cam.rra5,
        rta5=None if cam is None else cam.rta5,
        focal_error_pct=focal,
        registered_fraction=registered,
        delta125=delta,
        absrel=absrel,
        valid_fraction=valid,
    )
