"""Red-black (checkerboard) PatchMatch propagation and random refinement, vectorised over pixels.

One iteration updates the red pixels ((x + y) even), then the black ones. A pixel's candidates are, for
each of the four directions, the neighbour plane with the lowest current cost among the pixels at
distance 1, 3 and 5 (all of the other colour: ACMH's adaptive checkerboard, simplified), transferred to
this pixel's ray; then three refinement candidates (Schönberger et al. 2016): perturbed depth, perturbed
normal, and a fresh random plane (optional: once a coarser level has initialised the planes, under 1 % of
pixels take it). A candidate replaces the current plane when its multi-view cost is
lower. Perturbations shrink every iteration.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import torch

#: (dx, dy) unit steps of the four propagation directions.
_DIRECTIONS = ((1, 0), (-1, 0), (0, 1), (0, -1))
_DISTANCES = (1, 3, 5)


@dataclass(frozen=True)
class PropagationOptions:
    """Iteration and perturbation parameters."""

    iterations: int = 3  #: red-black sweeps
    depth_perturbation: float = 0.2  #: first relative inverse-depth perturbation; halves every sweep
    normal_perturbation: float = 0.5  #: first normal perturbation (radians, roughly); halves every sweep
    max_normal_angle: float = 75.0  #: random normals lie within this angle of the viewing ray, degrees
    random_planes: bool = True  #: propose a fresh random plane per pixel (useful on coarse levels only)


def checkerboard(h: int, w: int, device: torch.device) -> tuple[torch.Tensor, torch.Tensor]:
    """Flat indices of the red ((x + y) even) and black pixels of an (H, W) image."""
    y, x = torch.meshgrid(torch.arange(h, device=device), torch.arange(w, device=device), indexing="ij")
    red = ((x + y) % 2 == 0).reshape(-1)
    idx = torch.arange(h * w, device=device)
    return idx[red], idx[~red]


def neighbour_table(pix: torch.Tensor, h: int, w: int) -> torch.Tensor:
    """(4, len(_DISTANCES), M) flat indices of the neighbours of ``pix`` (clamped to the image)."""
    x, y = pix % w, torch.div(pix, w, rounding_mode="floor")
    rows = []
    for dx, dy in _DIRECTIONS:
        rows.append(torch.stack([(y + dy * k).clamp(0, h - 1) * w + (x + dx * k).clamp(0, w - 1) for k in _DISTANCES]))
    return torch.stack(rows)


def random_normals(ray: torch.Tensor, max_angle_deg: float, gen: torch.Generator) -> torch.Tensor:
    """Random unit normals (M, 3) facing the camera, within ``max_angle_deg`` of ``-ray`` (M, 3)."""
    v = -ray / ray.norm(dim=-1, keepdim=True)
    cos_max = torch.cos(torch.deg2rad(torch.tensor(max_angle_deg)))
    u = torch.rand(ray.shape[0], device=ray.device, generator=gen)
    cos_t = 1 - u * (1 - cos_max)
    sin_t = torch.sqrt((1 - cos_t**2).clamp_min(0))
    phi = torch.rand(ray.shape[0], device=ray.device, generator=gen) * 2 * torch.pi
    a = torch.where(
        v[:, :1].abs() < 0.9,
        torch.tensor([[1.0, 0, 0]], device=ray.device),
        torch.tensor([[0, 1.0, 0]], device=ray.device),
    )
    e1 = torch.linalg.cross(v, a)
    e1 = e1 / e1.norm(dim=-1, keepdim=True)
    e2 = torch.linalg.cross(v, e1)
    return cos_t[:, None] * v + sin_t[:, None] * (torch.cos(phi)[:, None] * e1 + torch.sin(phi)[:, None] * e2)


def random_depths(m: int, d_min: float, d_max: float, gen: torch.Generator, device: torch.device) -> torch.Tensor:
    """Depths (M,) uniform in inverse depth over [d_min, d_max]."""
    u = torch.rand(m, device=device, generator=gen)
    inv = 1 / d_max + u * (1 / d_min - 1 / d_max)
    return 1 / inv


def face_camera(normal: torch.Tensor, ray: torch.Tensor) -> torch.Tensor:
    """Unit normals flipped to face the camera (``n · ray < 0``)."""
    normal = normal / normal.norm(dim=-1, keepdim=True).clamp_min(1e-12)
    sign = torch.where((normal * ray).sum(-1, keepdim=True) > 0, -1.0, 1.0)
    return normal * sign


def transfer_depth(
    depth_nb: torch.Tensor, normal: torch.Tensor, ray_nb: torch.Tensor, ray: torch.Tensor
) -> torch.Tensor:
    """Z-depth (M,) where the plane through ``depth_nb * ray_nb`` with ``normal`` meets ``ray`` (z = 1 rays);
    0 where the ray is parallel to the plane or meets it behind the camera."""
    num = (normal * ray_nb).sum(-1) * depth_nb
    den = (normal * ray).sum(-1)
    d = num / torch.where(den.abs() < 1e-6, torch.full_like(den, 1e-6), den)
    return torch.where((den < -1e-6) & (d > 0), d, torch.zeros_like(d))


def first_min(costs: torch.Tensor) -> torch.Tensor:
    """(D, 1, M) index along dim 1 of the first lowest of the (D, K, M) ``costs``: ``argmin(1, keepdim=True)``
    for costs without NaN, by K - 1 comparisons (torch's argmin over a short middle dimension is some 20 times
    slower on CPU)."""
    best_i = torch.zeros_like(costs[:, :1], dtype=torch.long)
    best = costs[:, :1]
    for k in range(1, costs.shape[1]):
        c = costs[:, k : k + 1]
        lower = c < best
        best_i = torch.where(lower, k, best_i)
        best = torch.where(lower, c, best)
    return best_i


#: cost_fn(colour, depth (M,), normal (M, 3)) -> multi-view cost (M,) of those pixels.
CostFn = Callable[[int, torch.Tensor, torch.Tensor], torch.Tensor]


def patchmatch_sweeps(
    depth: torch.Tensor,
    normal: torch.Tensor,
    cost: torch.Tensor,
    rays: torch.Tensor,
    size: tuple[int, int],
    colours: tuple[torch.Tensor, torch.Tensor],
    cost_fn: CostFn,
    depth_range: tuple[float, float],
    opts: PropagationOptions,
    gen: torch.Generator,
    active: torch.Tensor | None = None,
) -> None:
    """Run ``opts.iterations`` red-black sweeps in place.

    ``depth`` (H*W,) z-depth, ``normal`` (H*W, 3) reference-camera frame, ``cost`` (H*W,) current cost,
    ``rays`` (H*W, 3) z = 1 viewing rays of the (H, W) ``size`` image; ``colours``: flat indices of the red and black pixels.
    ``active`` (H*W,) bool: pixels to update (others keep their plane; None = all).
    """
    d_min, d_max = depth_range
    tables = [neighbour_table(c, *size) for c in colours]
    for it in range(opts.iterations):
        scale = 0.5**it
        for ci, pix in enumerate(colours):
            nb = tables[ci]
            ray = rays[pix]
            cand_d: list[torch.Tensor] = []
            cand_n: list[torch.Tensor] = []
            nb_cost = cost[nb]  # (4, K, M)
            best = first_min(nb_cost)
            chosen = torch.gather(nb, 1, best)[:, 0]  # (4, M)
            for row in chosen:
                n_nb = normal[row]
                cand_d.append(transfer_depth(depth[row], n_nb, rays[row], ray))
                cand_n.append(n_nb)
            d0, n0 = depth[pix], normal[pix]
            m = pix.shape[0]
            du = (torch.rand(m, device=depth.device, generator=gen) * 2 - 1) * opts.depth_perturbation * scale
            cand_d.append(1 / (1 / d0.clamp_min(1e-9) * (1 + du)))
            cand_n.append(n0)
            noise = torch.randn(m, 3, device=depth.device, generator=gen) * opts.normal_perturbation * scale
            cand_d.append(d0)
            cand_n.append(face_camera(n0 + noise, ray))
            if opts.random_planes:
                cand_d.append(random_depths(m, d_min, d_max, gen, depth.device))
                cand_n.append(random_normals(ray, opts.max_normal_angle, gen))
            cur_d, cur_n, cur_c = d0.clone(), n0.clone(), cost[pix].clone()
            for cd, cn in zip(cand_d, cand_n, strict=True):
                inr = (cd >= d_min) & (cd <= d_max)
                c = cost_fn(ci, torch.where(inr, cd, d0), cn)
                better = inr & (c < cur_c)
                if active is not None:
                    better &= active[pix]
                cur_d = torch.where(better, cd, cur_d)
                cur_n = torch.where(better[:, None], cn, cur_n)
                cur_c = torch.where(better, c, cur_c)
            depth[pix], normal[pix], cost[pix] = cur_d, cur_n, cur_c
