"""PatchMatch multi-view stereo in PyTorch (after Schönberger et al., ECCV 2016 / COLMAP).

Per reference frame and pixel a plane hypothesis (z-depth + normal, reference camera frame) is refined by
red-black propagation and random perturbation (:mod:`stages.mvs.propagation`) under a bilateral-weighted
NCC cost over the selected source views (:mod:`stages.mvs.cost`), aggregated as the mean of the best
``top_k`` views (a simple occlusion-robust stand-in for COLMAP's probabilistic view selection). A
coarse-to-fine pyramid initialises each level from the one below. Then ``geom_passes`` passes add the
forward-backward reprojection error through the other frames' depth maps (geometric consistency).

Everything is vectorised over pixels; it runs on CPU or CUDA.
"""

from __future__ import annotations

import functools
import logging
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace

import cv2
import numpy as np
import torch
import torch.nn.functional as F

from stages.common.geometry import relative_pose, scale_intrinsics
from stages.mvs.chunks import run_chunks
from stages.mvs.cost import (
    MAX_COST,
    CostOptions,
    RefPatches,
    ViewGeometry,
    aggregate,
    patch_offsets,
    ref_patches,
    view_costs,
)
from stages.mvs.propagation import PropagationOptions, checkerboard, patchmatch_sweeps, random_depths, random_normals

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class PatchMatchOptions:
    """Options of the whole solver."""

    cost: CostOptions = field(default_factory=CostOptions)  #: patch / NCC / geometric-term parameters
    propagation: PropagationOptions = field(default_factory=PropagationOptions)  #: perturbation schedule
    levels: int = 2  #: pyramid levels (1 = full resolution only); each level halves the size
    coarse_iterations: int = 4  #: red-black sweeps on each coarser level
    fine_iterations: int = 1  #: red-black sweeps on the full-resolution level
    geom_passes: int = 1  #: geometric-consistency passes after the photometric one (0 = none)
    geom_iterations: int = 1  #: sweeps per geometric pass
    #: random-plane candidates also on the full-resolution level and the geometric passes (few pixels take one
    #: there, at a seventh of the sweep's cost: docs/benchmarks.md)
    fine_random_planes: bool = False
    top_k: int = 2  #: views averaged in the multi-view cost (the k lowest per-view costs)
    max_cost: float = 0.3  #: final aggregated cost above which a pixel gets no depth
    #: the same for a frame with a single source view (a stereo pair): one view's cost is weaker evidence than
    #: the best k of several (docs/benchmarks.md, "Measurements behind settings")
    max_cost_one_source: float = 0.08
    chunk_pixels: int = 4096  #: pixels per cost evaluation (bounds peak memory; cache-sized is fastest on CPU)
    compile: bool = False  #: torch.compile the cost (slower than eager on CPU since the GEMM warp)
    #: CPU threads evaluating the cost's pixel chunks at once (eager CPU only; the results do not depend on it
    #: on one torch intra-op thread: stages.mvs.chunks)
    workers: int = 1
    seed: int = 0  #: random seed (results are deterministic per device)
    device: str = "cpu"  #: torch device


@dataclass
class PatchMatchResult:
    """Per frame, at full resolution: ``depths`` (N, H, W) float32 z-depth (0 = invalid), ``normals``
    (N, H, W, 3) float32 unit normals in the camera frame (OpenCV axes, facing the camera), ``costs``
    (N, H, W) float32 final aggregated cost (``MAX_COST``-ish where invalid)."""

    depths: np.ndarray
    normals: np.ndarray
    costs: np.ndarray
    seconds: float = 0.0


@dataclass
class _Level:
    gray: list[torch.Tensor]  # per frame (H, W)
    k: np.ndarray  # (N, 3, 3)
    size: tuple[int, int]


def _gray(img: np.ndarray) -> np.ndarray:
    if img.ndim == 2:
        return img.astype(np.float32) / 255.0
    return cv2.cvtColor(np.asarray(img, dtype=np.uint8), cv2.COLOR_RGB2GRAY).astype(np.float32) / 255.0


def _pyramid(images: Sequence[np.ndarray], k: np.ndarray, levels: int, device: torch.device) -> list[_Level]:
    """Finest level first."""
    h, w = images[0].shape[:2]
    grays = [_gray(im) for im in images]
    out = []
    for lvl in range(levels):
        hl, wl = max(8, round(h / 2**lvl)), max(8, round(w / 2**lvl))
        g = grays if lvl == 0 else [cv2.resize(im, (wl, hl), interpolation=cv2.INTER_AREA) for im in grays]
        kl = k if lvl == 0 else scale_intrinsics(k, wl / w, hl / h)
        out.append(_Level([torch.from_numpy(x).to(device) for x in g], kl, (hl, wl)))
    return out


class _Frame:
    """Solver state of one reference frame at one level."""

    def __init__(
        self,
        i: int,
        lvl: _Level,
        cams: np.ndarray,
        sources: Sequence[int],
        opts: PatchMatchOptions,
        device: torch.device,
    ) -> None:
        self.size = lvl.size
        h, w = lvl.size
        f32 = torch.float32
        k_inv = torch.tensor(np.linalg.inv(lvl.k[i]), dtype=f32, device=device)
        rel = np.stack([relative_pose(cams[i], cams[j]) for j in sources])
        self.views = ViewGeometry(
            k_inv=k_inv,
            k_src=torch.tensor(lvl.k[list(sources)], dtype=f32, device=device),
            r=torch.tensor(rel[:, :, :3], dtype=f32, device=device),
            t=torch.tensor(rel[:, :, 3], dtype=f32, device=device),
            images=torch.stack([lvl.gray[j] for j in sources])[:, None],
        )
        self.offsets = patch_offsets(opts.cost, device)
        self.colours = checkerboard(h, w, device)
        self.patches = [ref_patches(lvl.gray[i], c, self.offsets, opts.cost) for c in self.colours]
        y, x = torch.meshgrid(torch.arange(h, device=device), torch.arange(w, device=device), indexing="ij")
        pix = torch.stack([x.reshape(-1), y.reshape(-1), torch.ones(h * w, device=device, dtype=x.dtype)], -1).to(f32)
        self.rays = pix @ k_inv.T
        self.opts = opts
        self.geometric = False

    def cost(self, patches: RefPatches, depth: torch.Tensor, normal: torch.Tensor) -> torch.Tensor:
        out = torch.empty_like(depth)
        step = self.opts.chunk_pixels
        k = self.opts.top_k
        fn = _compiled_view_costs() if self.opts.compile else view_costs
        m = depth.shape[0]

        def chunk(s: int) -> None:
            idx = (
                torch.arange(s, s + step, device=depth.device).clamp_max(m - 1)
                if self.opts.compile
                else slice(s, s + step)
            )
            sub = RefPatches(patches.pix[idx], patches.xy[idx], patches.w[idx], patches.wa[idx], patches.var[idx])
            c = fn(sub, depth[idx], normal[idx], self.views, self.offsets, self.opts.cost, self.geometric)
            n_out = min(step, m - s)
            out[s : s + n_out] = aggregate(c, k)[:n_out]

        workers = 1 if self.opts.compile or depth.device.type != "cpu" else self.opts.workers
        run_chunks(chunk, range(0, m, step), workers)
        return out

    def full_cost(self, depth: torch.Tensor, normal: torch.Tensor) -> torch.Tensor:
        cost = torch.empty_like(depth)
        for c, p in zip(self.colours, self.patches, strict=True):
            cost[c] = self.cost(p, depth[c], normal[c])
        return cost

    def sweep(
        self,
        depth: torch.Tensor,
        normal: torch.Tensor,
        cost: torch.Tensor,
        depth_range: tuple[float, float],
        iterations: int,
        gen: torch.Generator,
        random_planes: bool = True,
    ) -> None:
        """``iterations`` red-black sweeps over this frame's (H*W,) depth / (H*W, 3) normal / cost, in place."""
        opts = replace(self.opts.propagation, iterations=iterations, random_planes=random_planes)
        patchmatch_sweeps(
            depth,
            normal,
            cost,
            self.rays,
            self.size,
            self.colours,
            lambda ci, d, n: self.cost(self.patches[ci], d, n),
            depth_range,
            opts,
            gen,
        )


@functools.cache
def _compiled_view_costs() -> Callable[..., torch.Tensor]:
    # Inductor fuses the per-sample elementwise chain (about 2x on CPU); chunks are padded to one size so
    # each (sources, geometric) combination compiles once per process (and is cached on disk across runs).
    return torch.compile(view_costs, dynamic=False)


def _upsample(
    depth: torch.Tensor, normal: torch.Tensor, src: tuple[int, int], dst: tuple[int, int]
) -> tuple[torch.Tensor, torch.Tensor]:
    d = F.interpolate(depth.reshape(1, 1, *src), size=dst, mode="nearest").reshape(-1)
    n = F.interpolate(normal.T.reshape(1, 3, *src), size=dst, mode="bilinear", align_corners=False)
    n = n.reshape(3, -1).T
    return d, n / n.norm(dim=-1, keepdim=True).clamp_min(1e-12)


def run_patchmatch(
    images: Sequence[np.ndarray],
    intrinsics: np.ndarray,
    cam_from_worlds: np.ndarray,
    sources: Sequence[Sequence[int]],
    depth_ranges: np.ndarray,
    masks: np.ndarray | None = None,
    opts: PatchMatchOptions | None = None,
) -> PatchMatchResult:
    """Dense depth for every frame.

    images: N (H, W, 3) uint8 RGB (or (H, W) grey), undistorted pinhole, all one size.
    intrinsics: (N, 3, 3) pixels, pixel centres at integer coordinates. cam_from_worlds: (N, 3, 4),
    camera-from-world, OpenCV axes. sources: per frame the indices of its source views (a frame with
    none gets no depth). depth_ranges: (N, 2) [min, max] z-depth in scene units. masks: (N, H, W) bool,
    True = no depth wanted (movable objects), or None.
    """
    opts = opts or PatchMatchOptions()
    device = torch.device(opts.device)
    t0 = time.perf_counter()
    n = len(images)
    h, w = images[0].shape[:2]
    cams = np.asarray(cam_from_worlds, dtype=np.float64)
    pyr = _pyramid(images, np.asarray(intrinsics, dtype=np.float64), max(1, opts.levels), device)
    depths = torch.zeros(n, h * w, device=device)
    normals = torch.zeros(n, h * w, 3, device=device)
    costs = torch.full((n, h * w), MAX_COST, device=device)
    for i in range(n):
        if not sources[i]:
            continue
        rng = (float(depth_ranges[i][0]), float(depth_ranges[i][1]))
        depths[i], normals[i], costs[i] = _photometric(i, pyr, cams, sources[i], rng, opts, device)
        log.debug("frame %d photometric: median cost %.3f", i, float(costs[i].median()))
    limits = torch.tensor(
        [[opts.max_cost if len(s) > 1 else min(opts.max_cost, opts.max_cost_one_source)] for s in sources],
        device=device,
    )
    for p in range(opts.geom_passes):
        _geometric_pass(p, depths, normals, costs, limits, masks, pyr, cams, sources, depth_ranges, opts, device)
    _drop_unreliable(depths, costs, limits, masks, depth_ranges, device)
    secs = time.perf_counter() - t0
    return PatchMatchResult(
        depths=depths.reshape(n, h, w).cpu().numpy().astype(np.float32),
        normals=normals.reshape(n, h, w, 3).cpu().numpy().astype(np.float32),
        costs=costs.reshape(n, h, w).cpu().numpy().astype(np.float32),
        seconds=secs,
    )


def _photometric(
    i: int,
    pyr: list[_Level],
    cams: np.ndarray,
    sources: Sequence[int],
    rng: tuple[float, float],
    opts: PatchMatchOptions,
    device: torch.device,
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Frame ``i``'s photometric PatchMatch, coarse to fine: random planes within the depth range ``rng`` on
    the coarsest level, swept, then upsampled and swept again on each finer one. Returns the finest level's
    (M,) depths, (M, 3) normals and (M,) costs, M its pixels."""
    gen = torch.Generator(device=device).manual_seed(opts.seed + 7919 * i)
    depth = normal = None
    prev = None
    for li in reversed(range(len(pyr))):
        fr = _Frame(i, pyr[li], cams, sources, opts, device)
        m = fr.size[0] * fr.size[1]
        if depth is None:
            depth = random_depths(m, rng[0], rng[1], gen, device)
            normal = random_normals(fr.rays, opts.propagation.max_normal_angle, gen)
        else:
            depth, normal = _upsample(depth, normal, prev, fr.size)
        cost = fr.full_cost(depth, normal)
        fine = li == 0 and len(pyr) > 1
        iters = opts.fine_iterations if li == 0 else opts.coarse_iterations
        fr.sweep(depth, normal, cost, rng, iters, gen, random_planes=not fine or opts.fine_random_planes)
        prev = fr.size
    return depth, normal, cost


def _geometric_pass(
    p: int,
    depths: torch.Tensor,
    normals: torch.Tensor,
    costs: torch.Tensor,
    limits: torch.Tensor,
    masks: np.ndarray | None,
    pyr: list[_Level],
    cams: np.ndarray,
    sources: Sequence[Sequence[int]],
    depth_ranges: np.ndarray,
    opts: PatchMatchOptions,
    device: torch.device,
) -> None:
    """Geometric pass ``p``, in place on the (N, M) ``depths``, (N, M, 3) ``normals`` and (N, M) ``costs``: each
    frame swept again on the finest level, its cost adding the disagreement with its sources' depths (those
    within their frame's cost limit in ``limits``, (N, 1), and outside the masks)."""
    n = len(sources)
    h, w = pyr[0].gray[0].shape
    src_depths = depths.clone()
    if masks is not None:
        src_depths[torch.from_numpy(np.asarray(masks).reshape(n, -1)).to(device)] = 0
    src_depths[costs > limits] = 0
    for i in range(n):
        if not sources[i]:
            continue
        gen = torch.Generator(device=device).manual_seed(opts.seed + 7919 * i + 104729 * (p + 1))
        rng = (float(depth_ranges[i][0]), float(depth_ranges[i][1]))
        fr = _Frame(i, pyr[0], cams, sources[i], opts, device)
        fr.views.depths = src_depths[list(sources[i])].reshape(len(sources[i]), h, w)
        fr.geometric = True
        depth, normal = depths[i].clone(), normals[i].clone()
        cost = fr.full_cost(depth, normal)
        fr.sweep(depth, normal, cost, rng, opts.geom_iterations, gen, random_planes=opts.fine_random_planes)
        depths[i], normals[i], costs[i] = depth, normal, cost


def _drop_unreliable(
    depths: torch.Tensor,
    costs: torch.Tensor,
    limits: torch.Tensor,
    masks: np.ndarray | None,
    depth_ranges: np.ndarray,
    device: torch.device,
) -> None:
    """Zero, in place, the (N, M) ``depths`` of pixels over their frame's cost limit, inside the masks or
    outside their frame's depth range."""
    n = len(depths)
    bad = costs > limits
    if masks is not None:
        bad |= torch.from_numpy(np.asarray(masks, dtype=bool).reshape(n, -1)).to(device)
    rngs = torch.tensor(np.asarray(depth_ranges, dtype=np.float32), device=device)
    bad |= (depths < rngs[:, :1]) | (depths > rngs[:, 1:])
    depths[bad] = 0


def pick_device(name: str) -> str:
    """``"auto"`` -> ``"cuda"`` when available, else ``"cpu"``; other names pass through."""
    if name == "auto":
        return "cuda" if torch.cuda.is_available() else "cpu"
    return name
