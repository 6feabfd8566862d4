"""The ``mvs`` stage: dense z-depth for every registered frame of the sfm ``scene/``.

Backends (``Config.backend``): ``patchmatch`` (default; our PyTorch PatchMatch stereo, CPU or CUDA,
:mod:`stages.mvs.patchmatch`) and ``colmap`` (pycolmap's CUDA PatchMatch, :mod:`stages.mvs.colmap_backend`).

Artifacts::

    scene/              the sfm scene plus depths/ (float32 z-depth in the SfM scale, 0 = invalid), aligned
                        to the scene's undistorted pinhole cameras
    dense/NNNNN.npz     per frame: normal (H, W, 3) float16, camera frame, OpenCV axes, facing the camera;
                        cost (H, W) float16 final aggregated cost (patchmatch only)
    views.json          per frame: source views and the searched depth range

With the ``masks`` stage in the run, its movable-object pixels (``masks/NNNNN.png``, 255) get no depth.
"""

from __future__ import annotations

import json
import logging
import time
from collections.abc import Mapping
from dataclasses import dataclass, replace
from pathlib import Path
from typing import TYPE_CHECKING, Any, Literal

import cv2
import numpy as np

from stages.base import ClipInput, Resources, Stage, StageConfig, StageContext, StageError, StageResult
from stages.common.layout import Scene, read_scene, write_scene
from stages.mvs import views as vw
from stages.mvs.colmap_backend import ColmapOptions, run_colmap
from stages.mvs.schema import MVS
from stages.registry import register

if TYPE_CHECKING:  # the PatchMatch modules import PyTorch, which is slow: loaded when the stage first runs
    from stages.mvs.patchmatch import PatchMatchOptions

log = logging.getLogger(__name__)


class MVSInputError(StageError):
    """The sfm scene is unusable for dense stereo (no images, mixed sizes, a mask of another size)."""


@dataclass(frozen=True)
class Config(StageConfig):
    """Backend, view selection and the PatchMatch schedule (pixels at full scene resolution)."""

    backend: Literal["patchmatch", "colmap"] = "patchmatch"  #: MVS implementation
    device: str = "auto"  #: patchmatch torch device: "auto" (CUDA when present), "cpu", "cuda", "cuda:1"
    #: CPU threads of patchmatch, whole frames first, then each frame's cost chunks (0 = the stage's cpus
    #: resource); the local pool adds CPUs that would sit idle, and the depths do not depend on it
    threads: int = 1
    num_sources: int = 4  #: source views per frame
    levels: int = 2  #: pyramid levels (1 = full resolution only)
    coarse_iterations: int = 4  #: red-black sweeps per coarse level
    fine_iterations: int = 1  #: sweeps at full resolution
    geom_passes: int = 1  #: geometric-consistency passes (0 = photometric only)
    geom_iterations: int = 1  #: sweeps per geometric pass
    fine_random_planes: bool = False  #: random-plane candidates on the full-resolution level too (COLMAP's way)
    window_radius: int = 4  #: patch half size, pixels
    window_step: int = 2  #: stride between patch samples, pixels
    sigma_color: float = 0.08  #: bilateral colour sigma (intensity in [0, 1]); lower keeps depth edges sharp
    sigma_spatial: float = 4.0  #: bilateral spatial sigma, pixels
    top_k: int = 2  #: per-pixel views averaged in the cost (the best k)
    max_cost: float = 0.3  #: pixels whose final cost exceeds this get no depth (cost = 1 - NCC + geometric term)
    #: the same for frames with one source view (a stereo pair; patchmatch): one view's NCC is weaker evidence
    #: than the best k of several
    max_cost_one_source: float = 0.08
    depth_min: float = 0.0  #: z-depth search range, scene units (0 = from sparse points / cameras)
    depth_max: float = 0.0  #: (0 = from sparse points / cameras)
    min_triangulation_angle: float = 0.5  #: cameras-only depth range: farthest depth, degrees
    max_triangulation_angle: float = 60.0  #: cameras-only depth range: nearest depth, degrees
    seed: int = 0  #: random seed of the hypotheses
    compile: bool = False  #: torch.compile the patchmatch cost (slower than eager on CPU: docs/benchmarks.md)
    colmap_geom_consistency: bool = True  #: colmap backend: geometric-consistency pass
    colmap_window_radius: int = 5  #: colmap backend: patch half size
    colmap_iterations: int = 5  #: colmap backend: sweeps
    colmap_timeout_s: float = 3600.0  #: colmap backend: child process limit

    def __post_init__(self) -> None:
        if self.num_sources < 1 or self.levels < 1 or self.top_k < 1 or self.window_step < 1:
            raise ValueError("mvs: num_sources, levels, top_k and window_step must be >= 1")
        if self.window_radius < 1 or self.max_cost <= 0 or self.max_cost_one_source <= 0:
            raise ValueError("mvs: window_radius must be >= 1, max_cost and max_cost_one_source > 0")
        if self.depth_min < 0 or self.depth_max < 0 or (self.depth_max and self.depth_max <= self.depth_min):
            raise ValueError("mvs: need 0 <= depth_min < depth_max (or both 0 for automatic)")
        if self.threads < 0:
            raise ValueError("mvs: threads must be >= 0 (0: the stage's cpus resource)")

    def patchmatch_options(self, device: str) -> PatchMatchOptions:
        """This config as solver options (the one place the mapping lives)."""
        from stages.mvs.cost import CostOptions
        from stages.mvs.patchmatch import PatchMatchOptions
        from stages.mvs.propagation import PropagationOptions

        return PatchMatchOptions(
            cost=CostOptions(
                window_radius=self.window_radius,
                window_step=self.window_step,
                sigma_spatial=self.sigma_spatial,
                sigma_color=self.sigma_color,
            ),
            propagation=PropagationOptions(),
            levels=self.levels,
            coarse_iterations=self.coarse_iterations,
            fine_iterations=self.fine_iterations,
            geom_passes=self.geom_passes,
            geom_iterations=self.geom_iterations,
            fine_random_planes=self.fine_random_planes,
            top_k=self.top_k,
            max_cost=self.max_cost,
            max_cost_one_source=self.max_cost_one_source,
            seed=self.seed,
            compile=self.compile,
            workers=max(1, self.threads),
            device=device,
        )

    def view_options(self) -> vw.ViewOptions:
        return vw.ViewOptions(
            num_sources=self.num_sources,
            min_triangulation_angle=self.min_triangulation_angle,
            max_triangulation_angle=self.max_triangulation_angle,
        )


def load_masks(masks_dir: Path | None, scene: Scene) -> np.ndarray | None:
    """(N, H, W) bool movable-object masks for the scene's frames (by image-name stem), or None."""
    if masks_dir is None:
        return None
    assert scene.images is not None
    out = []
    for name, img in zip(scene.image_names, scene.images, strict=True):
        m = cv2.imread(str(masks_dir / (Path(name).stem + ".png")), cv2.IMREAD_GRAYSCALE)
        if m is None:
            raise MVSInputError(f"masks stage has no mask for frame {name} in {masks_dir}")
        if m.shape != img.shape[:2]:
            m = cv2.resize(m, (img.shape[1], img.shape[0]), interpolation=cv2.INTER_NEAREST)
        out.append(m > 127)
    return np.stack(out)


def plan_views(scene: Scene, sparse_dir: Path | None, cfg: Config) -> tuple[list[list[int]], np.ndarray, str]:
    """Source views, (N, 2) depth ranges and which evidence chose them ("sparse" or "cameras")."""
    vo = cfg.view_options()
    cams = scene.cam_from_worlds
    sparse = vw.read_sparse(sparse_dir, scene.image_names) if sparse_dir is not None and sparse_dir.is_dir() else None
    how = "cameras"
    if sparse is not None:
        sources = vw.select_sources_sparse(cams, sparse, vo)
        ranges = vw.depth_ranges_sparse(cams, scene.intrinsics, sparse, vo)
        how = "sparse"
    else:
        sources = vw.select_sources_cameras(cams, vo)
        ranges = vw.depth_ranges_cameras(cams, sources, vo)
    fallback = vw.depth_ranges_cameras(cams, sources, vo)
    ranges = np.where(np.isfinite(ranges), ranges, fallback)
    if cfg.depth_min > 0:
        ranges[:, 0] = cfg.depth_min
    if cfg.depth_max > 0:
        ranges[:, 1] = cfg.depth_max
    sources = [s if np.all(np.isfinite(r)) and r[1] > r[0] > 0 else [] for s, r in zip(sources, ranges, strict=True)]
    return sources, ranges, how


def _write_dense(d: Path, names: list[str], normals: np.ndarray, costs: np.ndarray | None) -> None:
    d.mkdir()
    for i, name in enumerate(names):
        arrays = {"normal": normals[i].astype(np.float16)}
        if costs is not None:
            arrays["cost"] = np.minimum(costs[i], 60000).astype(np.float16)
        np.savez_compressed(d / f"{Path(name).stem}.npz", **arrays)


#: What each rejection code means.
REASON_CODES = {
    "mvs.mixed_sizes": "the registered frames differ in size",
    "mvs.too_few_frames": "fewer than 2 registered frames",
    "mvs.no_depth": "dense stereo found no depth in any frame",
}


@register
class MVSStage(Stage):
    name = "mvs"
    version = 4
    requires = ("sfm",)
    optional = ("masks",)
    Config = Config
    resources = Resources(cpus=1, gpus=0, memory_mb=4096)
    schema = MVS
    reason_codes = REASON_CODES

    def task_resources(self) -> Resources:
        """CPU threads as configured (0: the class's cpus); a GPU when the backend needs one (COLMAP's
        PatchMatch) or the device names CUDA (``auto`` asks for none and uses one when present)."""
        cfg = self.config
        gpu = cfg.backend == "colmap" or cfg.device.startswith("cuda")
        return replace(self.resources, cpus=float(cfg.threads or self.resources.cpus), gpus=1.0 if gpu else 0.0)

    def max_cpus(self) -> float:
        """Any number for patchmatch on the CPU (``auto`` included), whose depths do not depend on its
        threads; the request for COLMAP, CUDA and ``compile``, which evaluate the cost in one thread."""
        cfg = self.config
        cpu = cfg.backend == "patchmatch" and cfg.device in ("auto", "cpu") and not cfg.compile
        return float("inf") if cpu else self.task_resources().cpus

    def with_threads(self, threads: int) -> Stage:
        threads = int(max(1, min(threads, self.max_cpus())))
        return self if threads == self.task_resources().cpus else self._with_config(threads=threads)

    def process(self, clip: ClipInput, upstream: Mapping[str, Mapping[str, Any]], ctx: StageContext) -> StageResult:
        cfg: Config = self.config  # type: ignore[assignment]
        sfm_dir = ctx.upstream_dir("sfm")
        scene = read_scene(sfm_dir / "scene", load_depths=False)
        if not scene.images:
            raise MVSInputError(f"{sfm_dir / 'scene'} has no images")
        sizes = {im.shape for im in scene.images}
        if len(sizes) != 1:
            # a photo collection with one camera per frame: the PatchMatch sweeps stack source views of one size
            return StageResult.rejected(
                f"frames differ in size ({len(sizes)} sizes); dense stereo here needs frames of one size",
                reason_code="mvs.mixed_sizes",
                n_frames=len(scene),
            )
        h, w = scene.images[0].shape[:2]
        masks = load_masks(ctx.upstream_dirs["masks"] / "masks" if "masks" in ctx.upstream_dirs else None, scene)
        columns: dict[str, Any] = {"backend": cfg.backend, "n_frames": len(scene), "width": w, "height": h}
        if len(scene) < 2:
            return StageResult.rejected(
                f"{len(scene)} registered frame(s); dense stereo needs at least 2",
                reason_code="mvs.too_few_frames",
                **columns,
            )
        sources, ranges, how = plan_views(scene, sfm_dir / "sparse", cfg)
        columns.update(
            view_selection=how,
            mean_sources=float(np.mean([len(s) for s in sources])),
            depth_min=float(np.nanmedian(ranges[:, 0])),
            depth_max=float(np.nanmedian(ranges[:, 1])),
            masked_fraction=float(masks.mean()) if masks is not None else 0.0,
        )
        t0 = time.perf_counter()
        if cfg.backend == "colmap":
            depths, normals, costs, device = self._colmap(scene, masks, sfm_dir, ctx)
        else:
            depths, normals, costs, device = self._patchmatch(scene, sources, ranges, masks)
        columns["device"] = device
        seconds = time.perf_counter() - t0
        has = depths > 0
        columns.update(
            n_with_depth=int(has.reshape(len(scene), -1).any(1).sum()),
            depth_fraction=float(has.mean()),
            median_cost=float(np.median(costs[has])) if costs is not None and has.any() else None,
            seconds_per_frame=seconds / len(scene),
        )
        _write_outputs(ctx.artifact_dir, scene, depths, normals, costs, sources, ranges)
        log.info(
            "%s: mvs %s, %.2f s/frame, %.1f%% pixels with depth",
            clip.clip_id,
            cfg.backend,
            seconds / len(scene),
            100 * has.mean(),
        )
        if not has.any():
            return StageResult.rejected(
                "dense stereo found no depth in any frame", reason_code="mvs.no_depth", **columns
            )
        return StageResult(columns=columns)

    def _colmap(
        self, scene: Scene, masks: np.ndarray | None, sfm_dir: Path, ctx: StageContext
    ) -> tuple[np.ndarray, np.ndarray, None, str]:
        """COLMAP's PatchMatch (CUDA) on ``scene``: (N, H, W) depths (0 where masked or none), zero normals, no
        costs, and the device."""
        cfg: Config = self.config  # type: ignore[assignment]
        opts = ColmapOptions(cfg.colmap_geom_consistency, cfg.colmap_window_radius, cfg.colmap_iterations)
        opts = replace(opts, timeout_s=cfg.colmap_timeout_s)
        # COLMAP undistorts from the frames the sparse model was built on (ingest's), not sfm's undistorted copies
        frames = (
            ctx.upstream_dirs["ingest"] / "frames" if "ingest" in ctx.upstream_dirs else sfm_dir / "scene" / "images"
        )
        depths = run_colmap(scene, sfm_dir / "sparse", frames, ctx.artifact_dir / "colmap", opts)
        if masks is not None:
            depths[masks] = 0
        normals = np.zeros((*depths.shape, 3), dtype=np.float32)
        return depths, normals, None, "cuda"

    def _patchmatch(
        self, scene: Scene, sources: list[list[int]], ranges: np.ndarray, masks: np.ndarray | None
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, str]:
        """Our PatchMatch (:mod:`stages.mvs.patchmatch`) on ``scene``: (N, H, W) depths, (N, H, W, 3) normals,
        (N, H, W) costs, and the torch device it ran on."""
        import torch

        from stages.mvs.patchmatch import pick_device, run_patchmatch

        cfg: Config = self.config  # type: ignore[assignment]
        device = pick_device(cfg.device)
        if device == "cpu":
            torch.set_num_threads(1)  # the threads evaluate cost chunks each (stages.mvs.chunks)
        res = run_patchmatch(
            scene.images,
            scene.intrinsics,
            scene.cam_from_worlds,
            sources,
            ranges,
            masks,
            cfg.patchmatch_options(device),
        )
        return res.depths, res.normals, res.costs, device


def _write_outputs(
    out: Path,
    scene: Scene,
    depths: np.ndarray,
    normals: np.ndarray,
    costs: np.ndarray | None,
    sources: list[list[int]],
    ranges: np.ndarray,
) -> None:
    """The artifacts: ``scene/`` with the depths, ``dense/`` (normals, costs) and ``views.json`` (per frame its
    source views and depth range)."""
    write_scene(out / "scene", replace(scene, depths=depths))
    _write_dense(out / "dense", scene.image_names, normals, costs)
    plan = [
        {"name": n, "sources": [scene.image_names[j] for j in s], "depth_range": [float(r[0]), float(r[1])]}
        for n, s, r in zip(scene.image_names, sources, ranges, strict=True)
    ]
    (out / "views.json").write_text(json.dumps(plan, indent=1))
