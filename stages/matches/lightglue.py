"""Learned matcher slot: kornia's LightGlue on DISK or SIFT features, weights from local files only.

Real use needs the trained checkpoints (e.g. ``disk_lightglue.pth`` from cvg/LightGlue and DISK's
``depth-save.pth`` from cvlab-epfl/disk, converted to kornia state dicts); nothing is downloaded. With
``features="sift"`` the detector is this package's OpenCV SIFT and only ``sift_lightglue.pth`` is needed.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from stages.base import StageError
from stages.matches.features import BackendOutput, Pair, mask_keep
from stages.matches.sift import detect as sift_detect


class MissingWeightsError(StageError):
    """A learned backend was selected but its local weight file is not configured or not found."""

    code = "missing_weights"


@dataclass(frozen=True)
class LightGlueParams:
    """``features``: "disk" or "sift"; ``weights``: path of the LightGlue state dict; ``detector_weights``: path of
    the DISK state dict (features="disk" only); ``max_keypoints`` per frame; ``filter_threshold`` on match scores."""

    features: str = "disk"
    weights: str | None = None
    detector_weights: str | None = None
    max_keypoints: int = 2048
    filter_threshold: float = 0.1


def _check_path(path: str | None, key: str) -> Path:
    if not path:
        raise MissingWeightsError(f"matches.{key} is not set: the lightglue backend needs a local weight file")
    p = Path(path).expanduser()
    if not p.is_file():
        raise MissingWeightsError(f"matches.{key} = {path!r}: file not found")
    return p


def _load_state(path: Path) -> dict[str, Any]:
    import torch

    state = torch.load(str(path), map_location="cpu", weights_only=True)
    return state.get("state_dict", state) if isinstance(state, dict) else state


class LightGlueBackend:
    """Holds the networks (built in :meth:`load`, once per worker)."""

    def __init__(self, params: LightGlueParams) -> None:
        self.params = params
        self.matcher: Any = None
        self.detector: Any = None

    def load(self) -> None:
        import kornia.feature as KF

        p = self.params
        lg_path = _check_path(p.weights, "lightglue_weights")
        dims = {"disk": {"input_dim": 128}, "sift": {"input_dim": 128, "add_scale_ori": True}}
        if p.features not in dims:
            raise MissingWeightsError(f"matches.lightglue_features = {p.features!r}: expected one of {sorted(dims)}")
        matcher = KF.LightGlue(None, filter_threshold=p.filter_threshold, **dims[p.features])
        try:
            missing = matcher.load_state_dict(_load_state(lg_path), strict=False).missing_keys
        except RuntimeError as exc:  # shape mismatch: weights of another feature type
            raise MissingWeightsError(
                f"matches.lightglue_weights = {str(lg_path)!r} does not fit features={p.features!r}: {exc}"
            ) from exc
        learned = {n for n, _ in matcher.named_parameters()}
        if any(k in learned for k in missing):
            raise MissingWeightsError(f"matches.lightglue_weights = {str(lg_path)!r} lacks parameters {missing[:3]}…")
        self.matcher = matcher.eval()
        if p.features == "disk":
            det_path = _check_path(p.detector_weights, "lightglue_detector_weights")
            disk = KF.DISK(desc_dim=128)
            disk.load_state_dict(_load_state(det_path))
            self.detector = disk.eval()

    def _features(self, rgb: np.ndarray, mask: np.ndarray | None) -> dict[str, np.ndarray]:
        import torch

        p = self.params
        if p.features == "sift":
            gray = (rgb @ np.array([0.299, 0.587, 0.114])).astype(np.uint8) if rgb.ndim == 3 else rgb
            f = sift_detect(gray, p.max_keypoints, mask)
            desc = f.descriptors
            return {"kp": f.keypoints, "desc": desc, "scales": f.scales, "oris": np.radians(f.oris)}
        h, w = rgb.shape[:2]
        img = torch.from_numpy(rgb).float().permute(2, 0, 1)[None] / 255.0
        with torch.inference_mode():
            out = self.detector(img, n=p.max_keypoints, pad_if_not_divisible=True)[0]
        kp = out.keypoints.numpy().astype(np.float32) + 0.5
        keep = mask_keep(kp, mask) & (kp[:, 0] < w) & (kp[:, 1] < h)
        return {"kp": kp[keep], "desc": out.descriptors.numpy()[keep]}

    def run(
        self, rgbs: Sequence[np.ndarray], pairs: Sequence[Pair], masks: Sequence[np.ndarray | None] | None = None
    ) -> BackendOutput:
        """Features per (H, W, 3) uint8 RGB frame, then LightGlue on every pair."""
        import torch

        if self.matcher is None:
            self.load()
        masks = list(masks) if masks is not None else [None] * len(rgbs)
        feats = [self._features(im, m) for im, m in zip(rgbs, masks, strict=True)]
        matches: dict[Pair, np.ndarray] = {}
        for i, j in pairs:
            data = {}
            for key, f, im in (("image0", feats[i], rgbs[i]), ("image1", feats[j], rgbs[j])):
                d = {
                    "keypoints": torch.from_numpy(f["kp"] - 0.5)[None],
                    "descriptors": torch.from_numpy(np.ascontiguousarray(f["desc"], np.float32))[None],
                    "image_size": torch.tensor([[im.shape[1], im.shape[0]]], dtype=torch.float32),
                }
                if "scales" in f:
                    d["scales"] = torch.from_numpy(f["scales"].astype(np.float32))[None]
                    d["oris"] = torch.from_numpy(f["oris"].astype(np.float32))[None]
                data[key] = d
            if len(feats[i]["kp"]) < 2 or len(feats[j]["kp"]) < 2:
                matches[(i, j)] = np.zeros((0, 2), np.int32)
                continue
            with torch.inference_mode():
                out = self.matcher(data)
            matches[(i, j)] = out["matches"][0].numpy().astype(np.int32).reshape(-1, 2)
        return BackendOutput("lightglue", [f["kp"] for f in feats], matches)
