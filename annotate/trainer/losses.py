"""The paper's training losses: camera L1, depth with confidence, point (through unprojection of the
predicted depth with the predicted cameras) and token matching.

Targets come from ``geometry.normalise_targets`` (frame 0's camera frame, unit mean point distance); the
predictions are not normalised. Invalid pixels (depth 0, masks, patch masking) never contribute. Shapes as in
``geometry``; the model's outputs as in ``model.vggt_omega``.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import torch
import torch.nn.functional as F
from torch import Tensor

from annotate.trainer.geometry import NormalisedTargets, unproject
from annotate.trainer.matching import MatchConfig, sample_pairs
from annotate.trainer.model import pose_encoding


@dataclass(frozen=True)
class LossConfig:
    """Weights and constants of the training objective."""

    camera: float = 5.0
    """λ_cam: weight of the camera L1."""
    depth: float = 1.0
    """λ_depth: weight of the depth loss."""
    point: float = 0.5
    """λ_point: weight of the point loss."""
    match: float = 0.1
    """λ_match: weight of the matching loss (0 skips the pair sampling)."""
    alpha: float = 0.2
    """Weight of the -log(confidence) term (the released training code's 0.2)."""
    gradient: float = 1.0
    """Weight of the confidence-weighted gradient term of the depth and point losses."""
    matching: MatchConfig = field(default_factory=MatchConfig)
    """Pair sampling of the matching loss."""


def camera_loss(pred: Tensor, target: Tensor) -> Tensor:
    """Mean L1 of translation, quaternion and FoV (each averaged over frames and components), summed."""
    parts = (slice(0, 3), slice(3, 7), slice(7, 9))
    return sum((pred[..., p] - target[..., p]).abs().mean() for p in parts)


def _gradients(e: Tensor, conf: Tensor, valid: Tensor) -> tuple[Tensor, Tensor]:
    """L1 finite differences of ``e`` ``[B, S, H, W, C]`` along x and y where both pixels are valid, and the
    smaller confidence of each pair, flattened."""
    dx = (e[:, :, :, 1:] - e[:, :, :, :-1]).abs().sum(-1)
    dy = (e[:, :, 1:] - e[:, :, :-1]).abs().sum(-1)
    vx = valid[:, :, :, 1:] & valid[:, :, :, :-1]
    vy = valid[:, :, 1:] & valid[:, :, :-1]
    cx = torch.minimum(conf[:, :, :, 1:], conf[:, :, :, :-1])
    cy = torch.minimum(conf[:, :, 1:], conf[:, :, :-1])
    return torch.cat([dx[vx], dy[vy]]), torch.cat([cx[vx], cy[vy]])


def confident_regression(
    residual: Tensor, conf: Tensor, gt_depth: Tensor, valid: Tensor, alpha: float, gradient: float
) -> Tensor:
    """``mean(c (1 + 1/D) |e|) + gradient · mean(c |∇e|) - α mean(log c)`` over valid pixels.

    ``residual`` ``[B, S, H, W, C]``, ``conf`` and ``gt_depth`` ``[B, S, H, W]``; ``|·|`` is the L1 norm over C.
    """
    if not bool(valid.any()):
        return residual.sum() * 0.0 + conf.sum() * 0.0
    weight = 1.0 + 1.0 / gt_depth[valid].clamp(min=1e-6)
    c = conf[valid]
    loss = (c * weight * residual[valid].abs().sum(-1)).mean() - alpha * torch.log(c).mean()
    if gradient > 0:
        grads, cg = _gradients(residual, conf, valid)
        if grads.numel():
            loss = loss + gradient * (cg * grads).mean()
    return loss


def training_loss(
    out: dict, targets: NormalisedTargets, intrinsics: Tensor, images: Tensor, cfg: LossConfig, patch_size: int = 16
) -> dict[str, Tensor]:
    """Weighted sum ``loss`` and its parts (``camera``, ``depth``, ``point``, ``match``), each a scalar.

    ``out``: the model's outputs (with ``tokens`` and ``patch_start`` for the matching loss); ``intrinsics``
    ``[B, S, 3, 3]`` of the input frames (normalisation leaves them unchanged); ``images`` ``[B, S, 3, H, W]``.
    """
    h, w = targets.depth.shape[-2:]
    gt_enc = pose_encoding.encode(targets.extrinsics, intrinsics, (h, w))
    parts: dict[str, Tensor] = {"camera": camera_loss(out["pose_enc"], gt_enc)}
    depth = out["depth"][..., 0]
    conf = out["depth_conf"]
    valid = targets.valid
    parts["depth"] = confident_regression(
        (depth - targets.depth)[..., None], conf, targets.depth, valid, cfg.alpha, cfg.gradient
    )
    pred_extrinsics, pred_intrinsics = pose_encoding.decode(out["pose_enc"], (h, w))
    points = unproject(depth, pred_extrinsics, pred_intrinsics)
    parts["point"] = confident_regression(points - targets.points, conf, targets.depth, valid, cfg.alpha, cfg.gradient)
    if cfg.match > 0 and "tokens" in out:
        parts["match"] = matching_loss(out, targets, intrinsics, images, cfg.matching, patch_size)
    else:
        parts["match"] = depth.sum() * 0.0
    weights = {"camera": cfg.camera, "depth": cfg.depth, "point": cfg.point, "match": cfg.match}
    parts["loss"] = sum(weights[k] * parts[k] for k in weights)
    with torch.no_grad():  # confidence-free errors, for monitoring: the objective itself can go below zero
        if bool(valid.any()):
            parts["depth_abs_rel"] = ((depth - targets.depth).abs()[valid] / targets.depth[valid]).mean()
            parts["point_l1"] = (points - targets.points).abs().sum(-1)[valid].mean()
    return parts


def matching_loss(
    out: dict, targets: NormalisedTargets, intrinsics: Tensor, images: Tensor, cfg: MatchConfig, patch_size: int
) -> Tensor:
    """Binary cross-entropy on the cosine similarity of last-layer patch tokens of positive and negative pairs.

    The last attention layer is the inter-frame half of the last aggregator output.
    """
    last = out["tokens"][-1]
    width = last.shape[-1] // 2
    tokens = F.normalize(last[:, :, out["patch_start"] :, width:].float(), dim=-1)  # [B, S, h*w, C]
    pairs = sample_pairs(targets, intrinsics, images, patch_size, cfg)
    if pairs is None:
        return tokens.sum() * 0.0
    b, i, qp, j, tp, positive = pairs
    sim = (tokens[b, i, qp] * tokens[b, j, tp]).sum(-1)
    pos = -F.logsigmoid(sim[positive]).mean() if bool(positive.any()) else sim.sum() * 0.0
    neg = -F.logsigmoid(-sim[~positive]).mean() if bool((~positive).any()) else sim.sum() * 0.0
    return pos + neg
