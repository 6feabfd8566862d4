"""Label-quality evaluation against ground truth: camera AUC (VGGT protocol) and depth δ<1.25 / AbsRel."""

from annotate.evaluation.evaluate import CLIP_METRIC_KEYS, ClipMetrics, evaluate_scene
from annotate.evaluation.matching import MatchError, discover_scenes, match_frames, match_scenes
from annotate.evaluation.metrics import CameraMetrics, DepthMetrics, auc, camera_metrics, depth_metrics, pair_errors
from annotate.evaluation.report import json_lines, table

__all__ = [
    "CLIP_METRIC_KEYS",
    "CameraMetrics",
    "ClipMetrics",
    "DepthMetrics",
    "MatchError",
    "auc",
    "camera_metrics",
    "depth_metrics",
    "discover_scenes",
    "evaluate_scene",
    "json_lines",
    "match_frames",
    "match_scenes",
    "pair_errors",
    "table",
]
