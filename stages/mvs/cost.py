"""Photometric and geometric matching cost of plane hypotheses (Schönberger et al. 2016, sec. 4).

A hypothesis at reference pixel ``p`` is a plane: z-depth ``d`` along the optical axis and a unit normal
``n`` in the reference camera frame (OpenCV axes), facing the camera (``n · ray < 0``). The plane induces a
homography from the reference into each source view,

    x_s ~ K_s (R_s + t_s n^T / c) K_r^-1 x_r,    c = n · (d K_r^-1 p)  (< 0),

where ``[R_s | t_s]`` is source-camera-from-reference-camera. Patch samples (a ``(2r/step + 1)^2`` grid
of integer offsets around ``p``) are warped with it and read with ``grid_sample``. The cost per source
view is ``1 - NCC`` with bilateral weights computed on the reference patch (colour and spatial Gaussians),
in [0, 2]; a sample outside the source image, behind it, or an edge-on plane costs :data:`MAX_COST`.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
import torch.nn.functional as F

#: Cost of an invalid hypothesis (NCC = -1).
MAX_COST = 2.0


@dataclass(frozen=True)
class CostOptions:
    """Patch and cost parameters."""

    window_radius: int = 4  #: half size of the patch window, pixels
    window_step: int = 2  #: pixel stride between patch samples (sparse patch, Gipuma-style)
    sigma_spatial: float = 4.0  #: bilateral spatial sigma, pixels
    sigma_color: float = 0.08  #: bilateral colour sigma, intensity units in [0, 1] (COLMAP: 0.2; lower keeps edges)
    ncc_eps: float = 1e-5  #: variance floor of the NCC denominator
    geom_weight: float = 0.3  #: weight of the forward-backward reprojection error (COLMAP default)
    geom_max_error: float = 3.0  #: reprojection error clamp, pixels


def patch_offsets(opts: CostOptions, device: torch.device) -> torch.Tensor:
    """Integer patch offsets, (P, 2) as (dx, dy) pixels."""
    r = torch.arange(-opts.window_radius, opts.window_radius + 1, opts.window_step, device=device)
    dy, dx = torch.meshgrid(r, r, indexing="ij")
    return torch.stack([dx.reshape(-1), dy.reshape(-1)], dim=-1).float()


@dataclass
class RefPatches:
    """Reference-patch statistics of a set of pixels (precomputed once per image and pixel set).

    ``pix``: (M,) flat pixel indices; ``xy``: (M, 2) pixel coordinates; ``w``: (M, P) normalised bilateral
    weights; ``wa``: (M, P) weights times the centred reference samples; ``var``: (M,) weighted variance.
    """

    pix: torch.Tensor
    xy: torch.Tensor
    w: torch.Tensor
    wa: torch.Tensor
    var: torch.Tensor


def ref_patches(gray: torch.Tensor, pix: torch.Tensor, offsets: torch.Tensor, opts: CostOptions) -> RefPatches:
    """Bilateral-weighted patches of ``gray`` (H, W) in [0, 1] at flat pixel indices ``pix`` (M,)."""
    h, w = gray.shape
    x = (pix % w).float()
    y = torch.div(pix, w, rounding_mode="floor").float()
    qx = (x[:, None] + offsets[None, :, 0]).clamp(0, w - 1).long()
    qy = (y[:, None] + offsets[None, :, 1]).clamp(0, h - 1).long()
    a = gray.reshape(-1)[qy * w + qx]  # (M, P)
    centre = gray.reshape(-1)[pix][:, None]
    d2 = (offsets**2).sum(-1)[None, :]
    wt = torch.exp(-((a - centre) ** 2) / (2 * opts.sigma_color**2) - d2 / (2 * opts.sigma_spatial**2))
    wt = wt / wt.sum(-1, keepdim=True)
    mean = (wt * a).sum(-1, keepdim=True)
    ac = a - mean
    var = (wt * ac * ac).sum(-1)
    return RefPatches(pix=pix, xy=torch.stack([x, y], -1), w=wt, wa=wt * ac, var=var)


@dataclass
class ViewGeometry:
    """Reference camera and S source views on one device.

    ``k_inv``: (3, 3) inverse reference intrinsics. ``k_src``: (S, 3, 3). ``r``, ``t``: (S, 3, 3), (S, 3)
    source-camera-from-reference-camera. ``images``: (S, 1, H_s, W_s) grey source images in [0, 1].
    ``depths``: (S, H_s, W_s) source z-depth maps for the geometric term (0 = none), or None.
    """

    k_inv: torch.Tensor
    k_src: torch.Tensor
    r: torch.Tensor
    t: torch.Tensor
    images: torch.Tensor
    depths: torch.Tensor | None = None

    @property
    def norm(self) -> torch.Tensor:
        """(3, 3) map from source pixels to ``grid_sample`` coordinates (pixel centres at integers, so
        ``align_corners=True``: 0 -> -1 and W-1 -> +1)."""
        hs, ws = self.size
        return torch.tensor(
            [[2.0 / (ws - 1), 0, -1.0], [0, 2.0 / (hs - 1), -1.0], [0, 0, 1.0]],
            dtype=self.k_src.dtype,
            device=self.k_src.device,
        )

    @property
    def size(self) -> tuple[int, int]:
        return int(self.images.shape[-2]), int(self.images.shape[-1])


def view_costs(
    ref: RefPatches,
    depth: torch.Tensor,
    normal: torch.Tensor,
    views: ViewGeometry,
    offsets: torch.Tensor,
    opts: CostOptions,
    geometric: bool = False,
) -> torch.Tensor:
    """Per-source cost of the hypotheses (``depth`` (M,) z-depth, ``normal`` (M, 3)), shape (S, M).

    With ``geometric`` (and ``views.depths``), adds ``geom_weight * min(fb_error, geom_max_error)``, the
    forward-backward reprojection error in pixels through the source depth map.
    """
    hs, ws = views.size
    ones = torch.ones_like(depth)
    ray = torch.stack([ref.xy[:, 0], ref.xy[:, 1], ones], -1) @ views.k_inv.T  # (M, 3), z = 1
    n_dot_ray = (normal * ray).sum(-1)
    c = depth * n_dot_ray  # n · X with X = d * ray
    ok = (n_dot_ray < -1e-3) & (depth > 0)
    c = torch.where(ok, c, -ones)
    # H_s = K_s (R_s + t_s n^T / c) K_r^-1 = A_s + u_s v^T with A_s = K_s R_s K_r^-1, u_s = K_s t_s and
    # v = K_r^-T n / c: a rank-1 update per pixel, so no per-pixel 3x3 products are needed. The grid
    # normalisation N is folded in (N A_s, N u_s).
    a_n = views.norm @ views.k_src @ views.r @ views.k_inv  # (S, 3, 3)
    u_n = (views.norm @ views.k_src @ views.t[..., None])[..., 0]  # (S, 3)
    v = (normal / c[:, None]) @ views.k_inv  # (M, 3): rows are (K^-T n / c)^T
    p_h = torch.stack([ref.xy[:, 0], ref.xy[:, 1], ones], -1)  # (M, 3)
    vp = (v * p_h).sum(-1)  # (M,)
    ap = p_h @ a_n.transpose(1, 2)  # (S, M, 3)
    hp = ap + u_n[:, None] * vp[None, :, None]  # (S, M, 3): the centre, normalised source coordinates
    # A sample at offset (dx, dy) lands at hp + k_x dx + k_y dy with k_x = A[:, 0] + u v_x (and y alike):
    # each homogeneous coordinate is affine in the offset, so all P samples come from one small GEMM,
    # (S, M, 3, 3) @ (3, P), instead of several passes over an (S, M, P, 3) tensor.
    k_x = a_n[:, None, :, 0] + u_n[:, None, :] * v[None, :, 0:1]  # (S, M, 3)
    k_y = a_n[:, None, :, 1] + u_n[:, None, :] * v[None, :, 1:2]
    basis = torch.cat([torch.ones_like(offsets[:, :1]), offsets], 1).T  # (3, P): 1, dx, dy
    hq = torch.stack([hp, k_x, k_y], -1) @ basis  # (S, M, 3, P)
    rz = hq[:, :, 2].clamp_min(1e-6).reciprocal_()  # (S, M, P)
    grid = torch.empty((*rz.shape, 2), dtype=rz.dtype, device=rz.device)  # (S, M, P, 2)
    torch.mul(hq[:, :, 0], rz, out=grid[..., 0])
    torch.mul(hq[:, :, 1], rz, out=grid[..., 1])
    b = F.grid_sample(views.images, grid, mode="bilinear", padding_mode="border", align_corners=True)[:, 0]
    # weighted moments over the P samples as batched dot products (einsum -> bmm: about 3x faster on CPU
    # than the elementwise products and sums)
    bm = torch.einsum("smp,mp->sm", b, ref.w)
    var_b = (torch.einsum("smp,mp->sm", b * b, ref.w) - bm * bm).clamp_min(0)
    cov = torch.einsum("smp,mp->sm", b, ref.wa)
    ncc = cov / torch.sqrt(ref.var[None] * var_b + opts.ncc_eps**2)
    cost = 1.0 - ncc.clamp(-1, 1)
    g_c = hp[..., :2] / hp[..., 2:].clamp_min(1e-6)
    inside = (hp[..., 2] > 1e-6) & (g_c.abs() <= 1.0).all(-1)
    uv_c = torch.stack([(g_c[..., 0] + 1) * (0.5 * (ws - 1)), (g_c[..., 1] + 1) * (0.5 * (hs - 1))], -1)
    valid = inside & ok[None]
    if geometric and views.depths is not None:
        cost = cost + opts.geom_weight * _fb_error(ref.xy, uv_c, views).clamp_max(opts.geom_max_error)
    return torch.where(valid, cost, torch.full_like(cost, MAX_COST + opts.geom_weight * opts.geom_max_error))


def _fb_error(xy: torch.Tensor, uv_s: torch.Tensor, views: ViewGeometry) -> torch.Tensor:
    """Forward-backward reprojection error (S, M), pixels: ``xy`` (M, 2) -> ``uv_s`` (S, M, 2) in each
    source, lifted with the source depth (nearest pixel) and projected back into the reference."""
    assert views.depths is not None
    s, hs, ws = views.depths.shape
    ui = uv_s[..., 0].round().clamp(0, ws - 1).long()
    vi = uv_s[..., 1].round().clamp(0, hs - 1).long()
    flat = views.depths.reshape(s, -1)
    d = torch.gather(flat, 1, vi * ws + ui)  # (S, M)
    k_inv_s = torch.linalg.inv(views.k_src)
    pts = torch.stack([uv_s[..., 0], uv_s[..., 1], torch.ones_like(d)], -1) @ k_inv_s.transpose(1, 2)
    x_s = pts * d[..., None]
    x_r = (x_s - views.t[:, None]) @ views.r  # R^T (x - t), row-vector form
    k_r = torch.linalg.inv(views.k_inv)
    proj = x_r @ k_r.T
    back = proj[..., :2] / proj[..., 2:].clamp_min(1e-6)
    err = (back - xy[None]).norm(dim=-1)
    bad = (d <= 0) | (proj[..., 2] <= 1e-6)
    return torch.where(bad, torch.full_like(err, 1e6), err)


def aggregate(costs: torch.Tensor, k: int) -> torch.Tensor:
    """Multi-view cost (M,): mean of the ``k`` best of the (S, M) per-view costs (occlusion-robust)."""
    k = max(1, min(k, costs.shape[0]))
    if k == costs.shape[0]:
        return costs.mean(0)
    return torch.topk(costs, k, dim=0, largest=False).values.mean(0)
