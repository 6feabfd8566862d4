"""The ``sfm`` stage: our verified correspondences into a COLMAP database, pycolmap's incremental (default) or
global mapper with one shared camera per clip (one per frame for a photo collection whose frames differ in
size). On a long video the incremental mapper maps keyframes first and registers the frames between them
(:mod:`stages.sfm.keyframes`). Optional initialisation from an initialiser (:mod:`stages.sfm.init`);
two-frame clips (a stereo pair) from their essential matrix instead (:mod:`stages.sfm.two_view`;
COLMAP's mappers keep no two-frame model); a robust final refinement of every model (:mod:`stages.sfm.refine`),
heuristic checks, and the registered frames exported as a unified-layout scene.

Artifacts: ``database.db``, ``sparse/`` (COLMAP binary model), ``colmap.log``, ``scene/`` (undistorted images,
PINHOLE intrinsics with pixel centres at integers, camera-from-world poses in OpenCV axes, sources) and
``checks.json``. A clip failing a check is a ``rejected`` row naming the check and its value.
"""

from __future__ import annotations

import json
import logging
import time
from collections.abc import Mapping
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any, Literal

import numpy as np
import pycolmap

from manifests.schemas.sfm import SFM
from stages.base import ClipInput, ConfigError, Resources, Stage, StageConfig, StageContext, StageResult
from stages.common.colmap_logs import colmap_log
from stages.common.movers import has_movers
from stages.matches.io import MatchesData, read_matches
from stages.registry import register
from stages.sfm import checks as chk
from stages.sfm.database import build_database, make_camera, max_pair_inliers
from stages.sfm.export import export_scene
from stages.sfm.init import Initialisation, InitialiserError, InitialiserSettings, InitNoise, make_initialiser
from stages.sfm.keyframes import KeyframeParams, register_remaining, select_keyframes
from stages.sfm.mapper import MapperParams, MapperRun, check_calibration_kept, incremental_options, run_mapper
from stages.sfm.posed import reconstruct_from_poses
from stages.sfm.refine import RefineParams, refine
from stages.sfm.two_view import two_view_initialisation

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class Config(StageConfig):
    """Mapping, initialisation and the paper's heuristic checks."""

    mapper: Literal["incremental", "global"] = "incremental"  #: pycolmap mapper
    fallback_mapper: Literal["none", "incremental", "global"] = "global"  #: tried when the first registers too few
    #: camera model of estimated intrinsics (given intrinsics are PINHOLE)
    camera_model: Literal["SIMPLE_RADIAL", "RADIAL", "OPENCV", "SIMPLE_PINHOLE", "PINHOLE"] = "SIMPLE_RADIAL"
    focal_prior_factor: float = 1.2  #: initial focal length = factor * longer image side (no prior)
    #: auto: one shared camera when all frames have one size (a video), else one per frame
    cameras: Literal["auto", "shared", "per-frame"] = "auto"
    refine_principal_point: bool = False  #: principal point stays at the image centre unless true
    #: auto: the initialiser when essential RANSAC, the mappers or the focal length fail (docs/initialiser.md);
    #: always: for every clip; essential: never
    init: Literal["auto", "essential", "always"] = "auto"
    initialiser: Literal["none", "reference", "vggt"] = "none"  #: initialiser backend (stages.sfm.init)
    initialiser_weights: str | None = None  #: vggt: VGGT-1B model.pt, a VGGT-Ω checkpoint or a train run
    initialiser_device: str = "cpu"  #: vggt: torch device (cpu, cuda, cuda:N, auto)
    initialiser_max_frames: int = 24  #: vggt: frames per forward pass; the rest register against the model
    initialiser_pixel_area: int = 518 * 392  #: vggt: a VGGT-Ω's input pixels per frame (VGGT takes width 518)
    initialiser_focal_bound: float = 0.0  #: unobservable focal: share BA may move the initialiser's (0: held)
    #: check: largest change of a frame pair's relative rotation from the initialiser's cameras to the refined
    #: model, degrees; more means the initialiser was wrong
    max_initialiser_rotation_deg: float = 5.0
    #: reference initialiser: focal %, rotation degrees and translation-direction degrees of noise on its
    #: cameras, a stand-in for a network's errors
    reference_noise: tuple[float, float, float] = (0.0, 0.0, 0.0)
    reference_root: str | None = None  #: unified-layout scene root for the reference initialiser / intrinsics
    #: auto: the input's calibration (ingest) when it comes with one, else estimated; estimate: always
    #: estimated; reference: known intrinsics from reference_root
    intrinsics: Literal["auto", "estimate", "reference"] = "auto"
    refine: bool = True  #: bundle-adjust initialiser poses (false keeps them, e.g. GT poses)
    init_min_inliers: int = 30  #: fewer inliers in the best verified pair: use the initialiser (init = auto)
    min_pair_inliers: int = 15  #: a verified pair with fewer matches does not reach the mapper
    #: two-view geometries: the matches stage's, or COLMAP's geometric verification run again
    #: (stages.sfm.database)
    two_view: Literal["matches", "colmap"] = "matches"
    init_min_tri_angle: float = 8.0  #: incremental mapper: initial-pair triangulation angle, degrees
    init_max_forward_motion: float = 1.0  #: incremental mapper: initial pair's largest forward share of baseline
    global_ba_growth: float = 1.4  #: incremental mapper: model growth (frames, points) between global BAs
    ba_skip_redundant_points: bool = True  #: incremental mapper: global BAs skip redundant 3D points
    #: incremental mapper on a video: map keyframes, then register the frames between them
    #: (stages.sfm.keyframes)
    keyframes: bool = True
    keyframe_min_frames: int = 10  #: keyframes: shorter clips are mapped whole
    keyframe_max_gap: int = 4  #: keyframes: most frames from one keyframe to the next
    keyframe_min_covisibility: float = 0.6  #: keyframes: share of a keyframe's tracks the next one still sees
    keyframe_min_matches: int = 100  #: keyframes: verified matches two consecutive keyframes share directly
    #: keyframes: when a larger share of the frames qualifies, the clip is mapped whole (the saving is small)
    keyframe_max_share: float = 0.9
    num_threads: int = 2  #: COLMAP threads (and the task's cpus; 1 gives bit-reproducible models)
    seed: int = 0  #: RANSAC / mapper seed
    refine_rounds: int = 2  #: robust final refinement rounds (0 = off): drop outlying observations, Cauchy BA
    refine_filter_factor: float = 6.0  #: refinement: drop observations beyond this many median errors
    refine_loss_factor: float = 3.0  #: refinement: Cauchy loss scale, in median errors
    refine_min_filter_px: float = 0.5  #: refinement: never drop observations within this many pixels
    min_registered_ratio: float = 0.995  #: check: registered / frames, the paper's bar for a complete clip
    min_fov_deg: float = 30.0  #: check: FoV along the longer side, degrees; the paper's plausible range
    max_fov_deg: float = 120.0  #: check: upper end of that range, degrees
    max_distortion_ratio: float = 0.1  #: check: corner radial displacement / corner radius; the paper's bar
    #: check (before mapping): median H/F inlier ratio of the verified pairs; ~1 is pure rotation, no depth
    max_homography_ratio: float = 0.95
    min_median_parallax_deg: float = 1.0  #: check: median widest triangulation angle, degrees; less gives no depth
    max_reprojection_error: float = 2.0  #: check: mean reprojection error, pixels; a model that misfits its data
    #: check: share of witness pairs whose matches the model explains; a wrong model disagrees with its pairs
    min_pair_consistency: float = 0.8
    pair_max_h_ratio: float = 0.85  #: pair consistency: pairs with a higher H/F inlier ratio are no witnesses
    #: pair consistency: a pair agrees when the model's relative pose explains this share of the matches its
    #: own essential matrix explains
    pair_min_explained_share: float = 0.85
    movers_min_masked: float = 0.005  #: a clip has movers when the masks stage masked this share of its pixels
    #: check (estimated focal): error rise when the focal length is 25 % off; ~1 means it is not determined
    min_focal_sensitivity: float = 1.1
    cross_check_below: float = 0.95  #: pair consistency under which (or with movers) the other mapper cross-checks
    #: check: share of frame pairs whose poses agree (5 deg) across the mappers; they fail in different ways
    min_mapper_agreement: float = 0.9
    #: check: share of the model's frames the cross-checking mapper registered too (a frame it lacks is
    #: unconfirmed); 0 = off, because full coverage also rejects right sparse models whose witness
    #: registers part of the clip (docs/benchmarks.md)
    min_witness_coverage: float = 0.0
    #: check: largest predicted RMS rotation error of a frame (BA covariance, stages.sfm.uncertainty),
    #: degrees; a larger one is a pose the data barely hold
    max_rotation_uncertainty_deg: float = 1.0
    #: check: largest predicted RMS translation-direction error of a frame, degrees; as above
    max_direction_uncertainty_deg: float = 1.0
    #: check: largest predicted RMS error of an estimated focal length (BA covariance), percent; a focal
    #: length off by e stretches depth by about e, and 3 % is the depth error budget of the dense stages
    #: (AbsRel <= 0.03)
    max_focal_uncertainty_pct: float = 3.0
    cross_check_retries: int = 1  #: reruns (other seeds) of a cross-checking mapper whose model fails a check
    write_scene: bool = True  #: export the unified-layout scene of the registered frames

    def __post_init__(self) -> None:
        if self.num_threads < 1:
            raise ConfigError("sfm.num_threads must be >= 1 (it is also the task's cpus request)")
        if self.intrinsics == "reference" and not self.reference_root:
            raise ConfigError("sfm.intrinsics = 'reference' needs sfm.reference_root")
        if self.init == "always" and self.initialiser == "none":
            raise ConfigError("sfm.init = 'always' needs sfm.initialiser")
        if self.initialiser == "vggt" and not self.initialiser_weights:
            raise ConfigError("sfm.initialiser = 'vggt' needs sfm.initialiser_weights (a local weights file)")
        if self.initialiser_max_frames < 2:
            raise ConfigError("sfm.initialiser_max_frames must be >= 2")

    def initialiser_settings(self) -> InitialiserSettings:
        return InitialiserSettings(
            self.initialiser,
            self.reference_root,
            InitNoise(*self.reference_noise, seed=self.seed),
            self.initialiser_weights,
            self.initialiser_device,
            self.initialiser_max_frames,
            self.initialiser_pixel_area,
        )

    def thresholds(self) -> chk.Thresholds:
        return chk.Thresholds(
            min_registered_ratio=self.min_registered_ratio,
            min_fov_deg=self.min_fov_deg,
            max_fov_deg=self.max_fov_deg,
            max_distortion_ratio=self.max_distortion_ratio,
            max_homography_ratio=self.max_homography_ratio,
            min_median_parallax_deg=self.min_median_parallax_deg,
            max_reprojection_error=self.max_reprojection_error,
            min_pair_consistency=self.min_pair_consistency,
            min_focal_sensitivity=self.min_focal_sensitivity,
            min_mapper_agreement=self.min_mapper_agreement,
            max_rotation_uncertainty_deg=self.max_rotation_uncertainty_deg,
            max_direction_uncertainty_deg=self.max_direction_uncertainty_deg,
            min_witness_coverage=self.min_witness_coverage,
            max_focal_uncertainty_pct=self.max_focal_uncertainty_pct,
            max_initialiser_rotation_deg=self.max_initialiser_rotation_deg,
        )


#: Checks whose failure may be the mapper's fault (another mapper gets a try); the others describe the clip.
MAPPER_CHECKS = (
    "registered_ratio",
    "pair_consistency",
    "mean_reprojection_error",
    "distortion_ratio",
    "mapper_agreement",
    "rotation_uncertainty_deg",
    "direction_uncertainty_deg",
    "witness_coverage",
)


#: What a user can do about a rejection, appended to its reason.
_UNCERTAIN = (
    " (some frame's pose is loosely held by the data: few points see it, or parts of the model meet in one"
    " frame only; more overlap between frames, or frames at a higher resolution, give more points)"
)
_FOCAL = (
    " (the frames do not determine the focal length, as under straight-ahead motion or in a stereo pair:"
    " give the clip's calibration, <video>.intrinsics.json beside a video or intrinsics.json in a folder)"
)
_HINTS = {
    "rotation_uncertainty_deg": _UNCERTAIN,
    "direction_uncertainty_deg": _UNCERTAIN,
    "focal_sensitivity": _FOCAL,
    "focal_uncertainty_pct": _FOCAL,
}


#: Checks that fail when the frames do not determine the focal length (an arbitrary focal can also leave the
#: FoV bounds); with an initialiser, its focal length becomes the prior.
FOCAL_CHECKS = ("focal_sensitivity", "focal_uncertainty_pct", "fov_deg")


def _init_reason(failed_check: str, focal_estimated: bool) -> str | None:
    """Why an initialiser gets a clip whose essential-matrix model failed ``failed_check`` (None: it does not).
    A model its two-view geometry or the other mapper disagrees with is wrong; the initialiser's cameras
    are then a second, independent witness (``initialiser_rotation_deg``)."""
    if failed_check == "registered_ratio":
        return "mapper_failed"
    if failed_check in ("pair_consistency", "mapper_agreement"):
        return "mapper_disagrees"
    if focal_estimated and failed_check in FOCAL_CHECKS:
        return "focal_unobservable"
    return None


def prior_cameras(
    init: Initialisation, sizes: list[tuple[int, int]], per_frame: bool, model: str
) -> list[pycolmap.Camera]:
    """Cameras of ``model`` with the initialiser's focal lengths (the mean of fx and fy, pixels): one per frame
    (frames it does not know take the median), or one shared with the median over its known frames."""
    focals = (init.intrinsics[:, 0, 0] + init.intrinsics[:, 1, 1]) / 2
    median = float(np.median(focals[init.known]))
    if not per_frame:
        w, h = sizes[0]
        return [make_camera(w, h, None, model, focal=median)]
    return [
        make_camera(w, h, None, model, focal=float(focals[q]) if init.known[q] else median)
        for q, (w, h) in enumerate(sizes)
    ]


def clip_cameras(
    sizes: list[tuple[int, int]], per_frame: bool, known_k: list[np.ndarray | None] | None, cfg: Config
) -> list[pycolmap.Camera]:
    """The clip's cameras: one shared (a list of one, at the first frame's (width, height)) or one per frame
    at its own size. ``known_k``: per frame a (3, 3) K (our convention) to use as given (PINHOLE), or None
    where unknown; the shared camera takes the first known one, and with one camera per frame every
    frame's must be known."""
    if known_k is not None and not any(k is not None for k in known_k):
        raise InitialiserError("known intrinsics requested, but no frame has any")
    if known_k is not None and per_frame and any(k is None for k in known_k):
        raise InitialiserError(
            f"known intrinsics with one camera per frame: {sum(k is None for k in known_k)} of "
            f"{len(known_k)} frames have none"
        )
    if not per_frame:
        k = None if known_k is None else next(k for k in known_k if k is not None)
        w, h = sizes[0]
        return [make_camera(w, h, k, cfg.camera_model, cfg.focal_prior_factor)]
    return [
        make_camera(w, h, None if known_k is None else known_k[q], cfg.camera_model, cfg.focal_prior_factor)
        for q, (w, h) in enumerate(sizes)
    ]


@dataclass
class _Attempt:
    """One mapping attempt: the largest model (None = nothing usable), its check values and first failure."""

    mapper: str
    init: str
    rec: pycolmap.Reconstruction | None
    n_models: int
    values: dict[str, float]
    failure: tuple[str, float] | None
    n_keyframes: int | None = None  #: keyframes the model was first mapped on (None: every frame)
    focal_prior_px: float | None = None  #: the initialiser's focal length the model started from, pixels

    def is_witness(self, th: chk.Thresholds, n_frames: int) -> bool:
        """A model that can cross-check another: it exists, fails no check that describes a wrong model
        and registers at least half of the clip's frames (and 3). An incomplete model still witnesses for
        the frames it has (mapper_agreement compares the frames both models registered)."""
        if self.rec is None or self.rec.num_reg_images() < max(3, n_frames / 2):
            return False
        failure = chk.first_failure({k: v for k, v in self.values.items() if k != "registered_ratio"}, th)
        return failure is None or failure[0] not in MAPPER_CHECKS

    def rank(self) -> tuple[bool, float, float]:
        return (
            self.failure is None,
            self.values.get("registered_ratio", 0.0),
            self.values.get("pair_consistency", 0.0),
        )


@register
class SfmStage(Stage):
    name = "sfm"
    version = 18
    requires = ("matches",)
    optional = ("masks",)
    Config = Config
    resources = Resources(cpus=2, memory_mb=4096)
    schema = SFM
    reason_codes = chk.REASON_CODES

    def reason_code(self, result: StageResult) -> str | None:
        """A rejection's code names its failed check (``sfm.<failed_check>``)."""
        check = result.columns.get("failed_check")
        return chk.reason_code(check) if check and result.status == "rejected" else super().reason_code(result)

    def task_resources(self) -> Resources:
        return replace(self.resources, cpus=float(self.config.num_threads))

    def max_cpus(self) -> float:
        """One thread stays one (bit-reproducible models); on two or more COLMAP's models vary from run to run
        anyway, so a task takes the CPUs that would sit idle."""
        return 1.0 if self.config.num_threads == 1 else float("inf")

    def with_threads(self, threads: int) -> Stage:
        threads = int(max(1, min(threads, self.max_cpus())))
        return self if threads == self.config.num_threads else self._with_config(num_threads=threads)

    def process(self, clip: ClipInput, upstream: Mapping[str, Mapping[str, Any]], ctx: StageContext) -> StageResult:
        cfg = self.config
        pycolmap.set_random_seed(cfg.seed)  # geometric verification and RANSAC: same input, same model
        out = ctx.artifact_dir
        data = read_matches(ctx.upstream_dir("matches"))
        ingest_dir = ctx.upstream_dir("ingest")
        frames = json.loads((ingest_dir / "frames.json").read_text())
        n = len(data.frames)
        by_name = {f["name"]: f for f in frames}
        entries = [by_name.get(name, {}) for name in data.frames]  # ingest's entries, in the matches' order
        frame_sizes = [(e.get("width", data.width), e.get("height", data.height)) for e in entries]
        sizes = sorted(set(frame_sizes))
        given = [e.get("intrinsics") for e in entries]  # the input's calibration, per frame (ingest)
        input_k = [np.asarray(k, dtype=np.float64) for k in given] if all(k is not None for k in given) else None
        # frames of one size whose given K differ (a Middlebury stereo pair: cx differs by doffs) need one
        # camera each as much as frames of several sizes do
        k_differ = (
            cfg.intrinsics == "auto" and input_k is not None and float(np.ptp(np.stack(input_k), axis=0).max()) > 1e-6
        )
        per_frame = cfg.cameras == "per-frame" or (cfg.cameras == "auto" and (len(sizes) > 1 or k_differ))
        if len(sizes) > 1 and not per_frame:  # sfm.cameras = "shared": one camera cannot fit frames of two sizes
            return StageResult.rejected(
                f"check uniform_size failed: the frames have {len(sizes)} sizes ({sizes[:3]}...); "
                "sfm.cameras = 'shared' models one camera per clip",
                n_frames=n,
                n_registered=0,
                registered_ratio=0.0,
                failed_check="uniform_size",
                failed_value=float(len(sizes)),
            )
        h_ratio = chk.homography_ratio(data.two_view)
        if h_ratio > cfg.max_homography_ratio:
            return StageResult.rejected(
                f"check homography_ratio failed: {h_ratio:.4g}",
                n_frames=n,
                n_registered=0,
                registered_ratio=0.0,
                failed_check="homography_ratio",
                failed_value=h_ratio,
                homography_ratio=h_ratio,
                checks=json.dumps({"homography_ratio": h_ratio}),
            )
        initialiser = make_initialiser(cfg.initialiser_settings())
        init: Initialisation | None = None
        known_k, source = None, "estimated"
        if cfg.intrinsics == "reference":  # known intrinsics from the reference scene, whatever the initialiser
            reference = make_initialiser(replace(cfg.initialiser_settings(), backend="reference", noise=None))
            assert reference is not None
            given_k = reference.initialise(clip.source, frames, ingest_dir / "frames")
            known_k, source = (
                [k if ok else None for k, ok in zip(given_k.intrinsics, given_k.known, strict=True)],
                "reference",
            )
            init = given_k if cfg.initialiser == "reference" and cfg.reference_noise == (0.0, 0.0, 0.0) else None
        elif cfg.intrinsics == "auto" and input_k is not None:
            known_k, source = input_k, "input"
        focal_estimated = known_k is None
        cameras = clip_cameras(frame_sizes, per_frame, known_k, cfg)
        db = out / "database.db"
        log_path = out / "colmap.log"
        image_ids = build_database(
            db, data, cameras if per_frame else cameras[0], cfg.min_pair_inliers, log_path, cfg.two_view
        )
        best_inliers = max_pair_inliers(db)
        params = MapperParams(
            cfg.mapper,
            focal_estimated,
            cfg.refine_principal_point,
            cfg.num_threads,
            cfg.seed,
            cfg.init_min_tri_angle,
            init_max_forward_motion=cfg.init_max_forward_motion,
            global_ba_growth=cfg.global_ba_growth,
            ba_skip_redundant_points=cfg.ba_skip_redundant_points,
        )
        keyframes = self._keyframes(data)
        t = time.perf_counter()
        init_reason = None
        if cfg.initialiser != "none" and cfg.init == "always":
            init_reason = "always"
        elif cfg.initialiser != "none" and cfg.init == "auto" and best_inliers < cfg.init_min_inliers:
            init_reason = "few_inliers"  # the paper's trigger: essential-matrix RANSAC finds too few inliers
        use_ff = init_reason is not None
        frames_dir = ingest_dir / "frames"
        # Movers the masks missed can bend the camera path while every other check passes (the lossless
        # dynamic-people render: AUC@3 39.5, rotations right, translation directions 5-45 deg off): with
        # movers about, the other mapper always cross-checks.
        movers = has_movers(upstream, cfg.movers_min_masked)

        def attempt(mapper: str, run: MapperRun, init: str = "essential") -> _Attempt:
            out = self._attempt(
                mapper,
                run.models,
                n,
                image_ids,
                data,
                focal_estimated,
                log_path,
                init,
                None if focal_estimated else cameras,
            )
            out.n_keyframes = run.n_keyframes
            return out

        best: _Attempt | None = None
        if not use_ff and n == 2:
            # COLMAP's mappers keep no two-frame model (stages.sfm.two_view); there is no second mapper to
            # cross-check with either, so the checks (pair consistency, focal sensitivity) decide alone
            try:
                pair = two_view_initialisation(data, cameras, cfg.min_pair_inliers, seed=cfg.seed)
            except InitialiserError as exc:
                log.info("%s: two-view: %s", clip.clip_id, exc)
                best = _Attempt("two-view", "essential", None, 0, {}, ("registered_ratio", 0.0))
            else:
                recs = [
                    reconstruct_from_poses(
                        pair, cameras, data.frames, image_ids, db, frames_dir, params, True, log_path
                    )
                ]
                best = attempt("two-view", MapperRun(recs))
        elif not use_ff:
            best = attempt(cfg.mapper, run_mapper(db, frames_dir, params, log_path, keyframes))
            other: _Attempt | None = None
            alt_params = replace(params, kind=cfg.fallback_mapper)
            if best.failure is not None and best.failure[0] in MAPPER_CHECKS and cfg.fallback_mapper != "none":
                # A model that is incomplete or disagrees with its own two-view geometry gets a second opinion
                # from the other mapper; the better-ranked attempt is kept.
                alt = attempt(cfg.fallback_mapper, run_mapper(db, frames_dir, alt_params, log_path, keyframes))
                log.info(
                    "%s: %s failed %s; %s: %s", clip.clip_id, cfg.mapper, best.failure, cfg.fallback_mapper, alt.failure
                )
                best, other = sorted((best, alt), key=_Attempt.rank, reverse=True)
            th = cfg.thresholds()
            due = (
                best.failure is None
                and cfg.fallback_mapper not in ("none", cfg.mapper)
                and (movers or best.values.get("pair_consistency", 1.0) < cfg.cross_check_below)
            )
            if due and other is None:
                # A passing model whose witnesses are not unanimous, or a clip with movers: the other mapper
                # must find the same poses (movers the masks missed bend one mapper's path and not the other's)
                other = attempt(cfg.fallback_mapper, run_mapper(db, frames_dir, alt_params, log_path, keyframes))
            for retry in range(1, cfg.cross_check_retries + 1):
                if not due or other is None or self._confirms(best, other, n):
                    break
                # the witness mapper went wrong on this RANSAC seed (KITTI at 480 px: seed 0's incremental model
                # AUC@30 40, seeds 1-4 100), or left frames out: one more run on another seed before the clip is
                # given up
                again = replace(params, kind=other.mapper, seed=cfg.seed + retry)
                log.info(
                    "%s: %s witness failed %s (registered %d); seed %d",
                    clip.clip_id,
                    other.mapper,
                    other.failure,
                    0 if other.rec is None else other.rec.num_reg_images(),
                    again.seed,
                )
                other = attempt(other.mapper, run_mapper(db, frames_dir, again, log_path, keyframes))
            if best.failure is None and other is not None:
                if other.is_witness(th, n):
                    best.values["mapper_agreement"] = chk.mapper_agreement(best.rec, other.rec)
                    best.values["witness_coverage"] = chk.witness_coverage(best.rec, other.rec)
                elif due:
                    # nothing confirms a model that its own two-view witnesses doubt: the other mapper's model
                    # is missing or wrong (static-wide, 2x SIFT: the global model passed pair consistency at
                    # 8 / 9 witnesses with translations 15-30 deg off; the incremental one failed it)
                    best.values["mapper_agreement"] = 0.0
                best.failure = chk.first_failure(best.values, th)
        if best is not None and best.failure is not None and cfg.init == "auto" and cfg.initialiser != "none":
            init_reason = _init_reason(best.failure[0], focal_estimated)
            use_ff = init_reason is not None
        focal_source = "estimated" if focal_estimated else source
        if use_ff and init is None:
            assert initialiser is not None
            try:
                init = initialiser.initialise(clip.source, frames, frames_dir)
            except InitialiserError as exc:
                if best is None:  # nothing else to go on: the clip fails (and is retried)
                    raise
                log.warning(
                    "%s: the initialiser has no cameras (%s); the clip keeps its own verdict", clip.clip_id, exc
                )
                use_ff = False
        if use_ff:
            assert init is not None and init_reason is not None
            best, focal_source = self._initialised(
                init,
                init_reason,
                cameras,
                frame_sizes,
                per_frame,
                focal_estimated,
                data,
                image_ids,
                db,
                frames_dir,
                params,
                log_path,
            )
            focal_source = focal_source or source
        assert best is not None
        rec = best.rec
        columns: dict[str, Any] = {
            "mapper": best.mapper,
            "init": best.init,
            "init_reason": init_reason if use_ff else None,
            "focal_source": focal_source,
            "focal_prior_px": best.focal_prior_px,
            "n_frames": n,
            "n_models": best.n_models,
            "n_keyframes": best.n_keyframes,
            "intrinsics_source": source,
            "n_cameras": len(cameras),
            "movers": movers,
            "mapper_seconds": time.perf_counter() - t,
        }
        if rec is None:
            return StageResult.rejected(
                "no reconstruction",
                n_registered=0,
                registered_ratio=0.0,
                failed_check="registered_ratio",
                failed_value=0.0,
                **columns,
            )
        values = {**best.values, "homography_ratio": h_ratio}
        columns.update(values)
        columns["n_registered"] = rec.num_reg_images()
        columns["n_points"] = rec.num_points3D()
        columns["n_observations"] = rec.compute_num_observations()
        columns["mean_track_length"] = rec.compute_mean_track_length()
        columns["checks"] = json.dumps(values)
        (out / "checks.json").write_text(json.dumps(values, indent=1))
        (out / "sparse").mkdir()
        rec.write_binary(str(out / "sparse"))
        if cfg.write_scene:
            meta = {"stage": "sfm", "mapper": best.mapper, "init": best.init, "checks": values}
            export_scene(out / "scene", rec, data.frames, data.sources, image_ids, frames_dir, meta, cfg.num_threads)
        if best.failure is not None:
            name, value = best.failure
            return StageResult.rejected(
                f"check {name} failed: {value:.4g}{_HINTS.get(name, '')}",
                failed_check=name,
                failed_value=value,
                **columns,
            )
        return StageResult(columns=columns)

    def _initialised(
        self,
        init: Initialisation,
        reason: str,
        cameras: list[pycolmap.Camera],
        sizes: list[tuple[int, int]],
        per_frame: bool,
        focal_estimated: bool,
        data: MatchesData,
        image_ids: list[int],
        db: Path,
        frames_dir: Path,
        params: MapperParams,
        log_path: Path,
    ) -> tuple[_Attempt, str | None]:
        """The model seeded by the initialiser's cameras ``init`` (poses; and where the clip's intrinsics are not
        known, focal lengths), then the same refinement and checks as any model. Its focal length is refined
        when the frames determine it, held (or moved within ``initialiser_focal_bound``) when they do not.
        Returns the attempt and the focal length's source (None: the known intrinsics)."""
        cfg = self.config
        if not focal_estimated:
            return self._seeded(init, cameras, params, False, cameras, data, image_ids, db, frames_dir, log_path), None
        prior = prior_cameras(init, sizes, per_frame, cfg.camera_model)
        f_prior = float(np.median([chk.mean_focal(c) for c in prior]))
        if reason != "focal_unobservable":
            att = self._seeded(init, prior, params, True, None, data, image_ids, db, frames_dir, log_path)
            att.focal_prior_px = f_prior
            if att.failure is None or att.failure[0] not in FOCAL_CHECKS:
                return att, "estimated"
        # the frames do not determine the focal length: the initialiser's is the label
        if cfg.initialiser_focal_bound > 0:
            att = self._seeded(init, prior, params, True, None, data, image_ids, db, frames_dir, log_path)
            for name in ("focal_sensitivity", "focal_uncertainty_pct"):
                att.values.pop(name, None)
            if att.rec is not None:
                cams = chk.registered_cameras(att.rec)
                att.values["initialiser_focal_change"] = abs(np.median([chk.mean_focal(c) for c in cams]) / f_prior - 1)
            th = replace(cfg.thresholds(), max_initialiser_focal_change=cfg.initialiser_focal_bound)
            att.failure = chk.first_failure(att.values, th) if att.rec is not None else att.failure
        else:
            held = replace(params, refine_intrinsics=False)
            att = self._seeded(init, prior, held, False, prior, data, image_ids, db, frames_dir, log_path)
        att.focal_prior_px = f_prior
        return att, "initialiser"

    def _seeded(
        self,
        init: Initialisation,
        cameras: list[pycolmap.Camera],
        params: MapperParams,
        focal_estimated: bool,
        given: list[pycolmap.Camera] | None,
        data: MatchesData,
        image_ids: list[int],
        db: Path,
        frames_dir: Path,
        log_path: Path,
    ) -> _Attempt:
        """Triangulate the initialiser's known frames with ``cameras``, register the others against that model,
        refine and measure; the relative rotations must stay near the initialiser's."""
        cfg = self.config
        rec = reconstruct_from_poses(
            init, cameras, data.frames, image_ids, db, frames_dir, params, cfg.refine, log_path
        )
        if cfg.refine and not init.known.all() and rec.num_reg_images() >= 2:
            with colmap_log(log_path):
                try:
                    register_remaining(db, rec, incremental_options(params))
                except Exception as exc:  # pycolmap raises plain RuntimeError/ValueError; registered_ratio rejects
                    log.info("registering the frames the initialiser left out failed: %s", exc)
        att = self._attempt(
            "initialiser",
            [rec],
            len(data.frames),
            image_ids,
            data,
            focal_estimated,
            log_path,
            f"feed-forward:{init.backend}",
            given,
        )
        if att.rec is not None and cfg.refine:
            att.values["initialiser_rotation_deg"] = chk.rotation_change_deg(
                init.cam_from_worlds, init.known, att.rec, image_ids
            )
            att.failure = chk.first_failure(att.values, cfg.thresholds())
        return att

    def _keyframes(self, data: MatchesData) -> list[str] | None:
        """Names of the frames the incremental mapper maps first (a video only), or None for every frame."""
        cfg = self.config
        if not cfg.keyframes or not data.ordered:
            return None
        p = KeyframeParams(
            cfg.keyframe_min_frames,
            cfg.keyframe_max_gap,
            cfg.keyframe_min_covisibility,
            cfg.keyframe_min_matches,
            cfg.keyframe_max_share,
        )
        idx = select_keyframes([len(k) for k in data.keypoints], data.matches, p)
        return None if idx is None else [data.frames[i] for i in idx]

    def _confirms(self, best: _Attempt, other: _Attempt, n: int) -> bool:
        """``other`` can confirm ``best``: it is a witness and registered enough of ``best``'s frames."""
        th = self.config.thresholds()
        if not other.is_witness(th, n) or best.rec is None or other.rec is None:
            return False
        return th.min_witness_coverage is None or chk.witness_coverage(best.rec, other.rec) >= th.min_witness_coverage

    def _attempt(
        self,
        mapper: str,
        models: list[pycolmap.Reconstruction],
        n: int,
        image_ids: list[int],
        data: Any,
        focal_estimated: bool,
        log_path: Path,
        init: str = "essential",
        given_cameras: list[pycolmap.Camera] | None = None,
    ) -> _Attempt:
        """Refine and measure the largest of ``models``. ``given_cameras``: the known cameras (intrinsics
        from the input or a reference), which the model must still have after mapping and refinement."""
        rec = models[0] if models and models[0].num_reg_images() >= 2 else None
        if rec is None:
            return _Attempt(mapper, init, None, len(models), {}, ("registered_ratio", 0.0))
        cfg = self.config
        poses_kept = not cfg.refine and init.startswith("feed-forward")  # an initialiser's poses, kept as given
        with colmap_log(log_path):  # the refinement's and focal-sensitivity's bundle adjustments log through glog
            report = refine(
                rec,
                RefineParams(
                    0 if poses_kept else cfg.refine_rounds,  # kept poses are not adjusted here either
                    cfg.refine_filter_factor,
                    cfg.refine_loss_factor,
                    cfg.refine_min_filter_px,
                    refine_intrinsics=focal_estimated,
                    refine_principal_point=cfg.refine_principal_point,
                    num_threads=cfg.num_threads,
                ),
            )
            log.debug("%s model refined: %s", mapper, report)
            if given_cameras is not None:
                check_calibration_kept(rec, given_cameras)
            values = self._measure(rec, n, image_ids, data, focal_estimated, poses_estimated=not poses_kept)
        values["refine_dropped_share"] = report.n_dropped / max(1, report.n_observations)
        return _Attempt(mapper, init, rec, len(models), values, chk.first_failure(values, self.config.thresholds()))

    def _measure(
        self,
        rec: pycolmap.Reconstruction,
        n: int,
        image_ids: list[int],
        data: Any,
        focal_estimated: bool,
        poses_estimated: bool = True,
    ) -> dict[str, float]:
        """The check values of ``rec``. ``poses_estimated``: false for an initialiser's poses kept as given
        (``sfm.refine = false``): the data did not make them, so their uncertainty under the data says
        nothing about them and is not measured."""
        cams = chk.registered_cameras(rec)
        th = self.config.thresholds()
        witnesses = chk.pair_witnesses(
            rec,
            image_ids,
            data.keypoints,
            data.matches,
            h_ratios={(t["i"], t["j"]): t["h_ratio"] for t in data.two_view},
            max_h_ratio=self.config.pair_max_h_ratio,
            threads=self.config.num_threads,
        )
        consistency = chk.pair_consistency(witnesses, self.config.pair_min_explained_share)
        values = {
            "registered_ratio": rec.num_reg_images() / n,
            "fov_deg": chk.clip_fov_deg(cams, th.min_fov_deg, th.max_fov_deg),
            "focal_px": float(np.median([chk.mean_focal(c) for c in cams])),
            "distortion_ratio": max(chk.distortion_ratio(c) for c in cams),
            "median_parallax_deg": chk.median_parallax_deg(rec),
            "mean_reprojection_error": float(rec.compute_mean_reprojection_error()),
            "pair_consistency": consistency,
        }
        wanted = (
            th.max_rotation_uncertainty_deg is not None
            or th.max_direction_uncertainty_deg is not None
            or th.max_focal_uncertainty_pct is not None
        )
        focal_uncertainty = None
        if wanted and poses_estimated and chk.first_failure(values, th) is None:
            uncertainty = chk.uncertainty_values(rec, focal_estimated, self.config.num_threads)
            # the focal value joins after focal_sensitivity, which is measured only while every other check
            # passes: a clip that both reject reads as a focal-sensitivity failure, with its hint
            focal_uncertainty = uncertainty.pop("focal_uncertainty_pct", None)
            values.update(uncertainty)
        # the costliest check (three bundle adjustments) runs only when the others pass; it does not
        # change how attempts rank, and a model failing another check is rejected anyway
        if focal_estimated and chk.first_failure(values, th) is None:
            values["focal_sensitivity"] = chk.focal_sensitivity(rec, num_threads=self.config.num_threads)
        if focal_uncertainty is not None:
            values["focal_uncertainty_pct"] = focal_uncertainty
        return values
