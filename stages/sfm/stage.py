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
from typing import Any

import numpy as np
import pycolmap

from stages.base import ClipInput, Resources, Stage, StageContext, StageResult
from stages.common.colmap_logs import colmap_log
from stages.common.movers import has_movers
from stages.matches.io import MatchesData, read_matches
from stages.registry import register
from stages.sfm import checks as chk
from stages.sfm.config import Config
from stages.sfm.database import build_database, make_camera, max_pair_inliers
from stages.sfm.export import export_scene
from stages.sfm.init import Initialisation, Initialiser, InitialiserError, make_initialiser
from stages.sfm.keyframes import register_remaining, select_keyframes
from stages.sfm.mapper import MapperParams, MapperRun, check_calibration_kept, incremental_options, run_mapper
from stages.sfm.posed import reconstruct_from_poses
from stages.sfm.refine import RefineParams, refine
from stages.sfm.schema import SFM
from stages.sfm.two_view import two_view_initialisation

log = logging.getLogger(__name__)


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


@dataclass(frozen=True)
class _Clip:
    """One clip as the mapping steps see it. ``frames``: ingest's frames.json entries; ``out``: the artifact
    directory; ``cameras``: one shared (a list of one) or one per frame (``per_frame``), at ``frame_sizes``
    (width, height) in the matches' frame order; ``focal_estimated``: no intrinsics are known
    (``intrinsics_source``: "input", "reference" or "estimated"); ``given_init``: the reference's cameras
    where they serve as the initialiser's; ``db``: the COLMAP database, whose image ids are ``image_ids``;
    ``best_inliers``: inliers of its best verified pair; ``keyframes``: frame names the incremental mapper
    maps first (None: every frame); ``movers``: the masks stage saw movers; ``h_ratio``: the median H/F
    inlier ratio of the verified pairs."""

    clip: ClipInput
    data: MatchesData
    frames: list[dict[str, Any]]
    frames_dir: Path
    out: Path
    frame_sizes: list[tuple[int, int]]
    per_frame: bool
    cameras: list[pycolmap.Camera]
    focal_estimated: bool
    intrinsics_source: str
    given_init: Initialisation | None
    db: Path
    log_path: Path
    image_ids: list[int]
    best_inliers: int
    params: MapperParams
    keyframes: list[str] | None
    movers: bool
    h_ratio: float

    @property
    def n(self) -> int:
        """Frames of the clip."""
        return len(self.data.frames)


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
        """The steps: the clip's cameras and the checks no model can pass; intrinsics, database and mapper
        options; the essential-matrix model (mapper, fallback, cross-check) unless the initialiser is
        triggered first; the initialiser's model when it is triggered, before mapping or by how the
        essential-matrix model failed; the row and artifacts of the model kept."""
        cfg = self.config
        pycolmap.set_random_seed(cfg.seed)  # geometric verification and RANSAC: same input, same model
        data = read_matches(ctx.upstream_dir("matches"))
        ingest_dir = ctx.upstream_dir("ingest")
        frames = json.loads((ingest_dir / "frames.json").read_text())
        frame_sizes, input_k, per_frame = self._camera_layout(data, frames)
        h_ratio = chk.homography_ratio(data.two_view)
        rejection = self._rejected_before_mapping(len(data.frames), frame_sizes, per_frame, h_ratio)
        if rejection is not None:
            return rejection
        initialiser = make_initialiser(cfg.initialiser_settings())
        job = self._set_up(clip, data, frames, ingest_dir, frame_sizes, input_k, per_frame, h_ratio, upstream, ctx)
        t = time.perf_counter()
        init_reason = self._trigger_before_mapping(job)
        best: _Attempt | None = None
        if init_reason is None:
            best = self._essential(job)
            init_reason = self._trigger_after_mapping(best, job.focal_estimated)
        focal_source = "estimated" if job.focal_estimated else job.intrinsics_source
        if init_reason is not None:
            assert initialiser is not None
            seeded = self._initialise(job, initialiser, init_reason, best)
            if seeded is None:  # the initialiser has no cameras for the clip: it keeps its own verdict
                init_reason = None
            else:
                best, focal_source = seeded
        assert best is not None
        return self._record(job, best, init_reason, focal_source, time.perf_counter() - t)

    def _camera_layout(
        self, data: MatchesData, frames: list[dict[str, Any]]
    ) -> tuple[list[tuple[int, int]], list[np.ndarray] | None, bool]:
        """Per frame (matches' order) its (width, height); the input's (3, 3) K per frame (ingest), or None
        unless every frame has one; and whether the clip gets one camera per frame."""
        cfg = self.config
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
        return frame_sizes, input_k, per_frame

    def _rejected_before_mapping(
        self, n: int, frame_sizes: list[tuple[int, int]], per_frame: bool, h_ratio: float
    ) -> StageResult | None:
        """The rejection of a clip that no model can pass (frames of several sizes for one shared camera, or
        verified pairs that are pure rotation by their median H/F inlier ratio ``h_ratio``); None otherwise."""
        sizes = sorted(set(frame_sizes))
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
        if h_ratio > self.config.checks.max_homography_ratio:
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
        return None

    def _known_intrinsics(
        self, clip: ClipInput, frames: list[dict[str, Any]], ingest_dir: Path, input_k: list[np.ndarray] | None
    ) -> tuple[list[np.ndarray | None] | None, str, Initialisation | None]:
        """The clip's known intrinsics: per frame a (3, 3) K or None where unknown (None: every frame's are
        estimated); their source ("reference", "input" or "estimated"); and the reference's cameras where
        they also serve as the initialiser's (the reference initialiser without noise)."""
        cfg = self.config
        if cfg.intrinsics == "reference":  # known intrinsics from the reference scene, whatever the initialiser
            reference = make_initialiser(replace(cfg.initialiser_settings(), backend="reference", noise=None))
            assert reference is not None
            given_k = reference.initialise(clip.source, frames, ingest_dir / "frames")
            known_k = [k if ok else None for k, ok in zip(given_k.intrinsics, given_k.known, strict=True)]
            noiseless = cfg.initialiser.reference_noise == (0.0, 0.0, 0.0)
            return known_k, "reference", given_k if cfg.initialiser.backend == "reference" and noiseless else None
        if cfg.intrinsics == "auto" and input_k is not None:
            return input_k, "input", None
        return None, "estimated", None

    def _set_up(
        self,
        clip: ClipInput,
        data: MatchesData,
        frames: list[dict[str, Any]],
        ingest_dir: Path,
        frame_sizes: list[tuple[int, int]],
        input_k: list[np.ndarray] | None,
        per_frame: bool,
        h_ratio: float,
        upstream: Mapping[str, Mapping[str, Any]],
        ctx: StageContext,
    ) -> _Clip:
        """The clip's intrinsics and cameras, the COLMAP database of its verified pairs, the mapper's options
        and the keyframes: what every later step works from."""
        cfg = self.config
        known_k, source, given_init = self._known_intrinsics(clip, frames, ingest_dir, input_k)
        focal_estimated = known_k is None
        cameras = clip_cameras(frame_sizes, per_frame, known_k, cfg)
        db = ctx.artifact_dir / "database.db"
        log_path = ctx.artifact_dir / "colmap.log"
        image_ids = build_database(
            db, data, cameras if per_frame else cameras[0], cfg.mapper.min_pair_inliers, log_path, cfg.mapper.two_view
        )
        best_inliers = max_pair_inliers(db)
        params = MapperParams(
            cfg.mapper.kind,
            focal_estimated,
            cfg.refine.principal_point,
            cfg.num_threads,
            cfg.seed,
            cfg.mapper.init_min_tri_angle,
            init_max_forward_motion=cfg.mapper.init_max_forward_motion,
            global_ba_growth=cfg.mapper.global_ba_growth,
            ba_skip_redundant_points=cfg.mapper.ba_skip_redundant_points,
        )
        return _Clip(
            clip=clip,
            data=data,
            frames=frames,
            frames_dir=ingest_dir / "frames",
            out=ctx.artifact_dir,
            frame_sizes=frame_sizes,
            per_frame=per_frame,
            cameras=cameras,
            focal_estimated=focal_estimated,
            intrinsics_source=source,
            given_init=given_init,
            db=db,
            log_path=log_path,
            image_ids=image_ids,
            best_inliers=best_inliers,
            params=params,
            keyframes=self._keyframes(data),
            movers=has_movers(upstream, cfg.cross_check.movers_min_masked),
            h_ratio=h_ratio,
        )

    def _trigger_before_mapping(self, job: _Clip) -> str | None:
        """Why the initialiser maps the clip with no essential-matrix model tried: ``always`` (``sfm.init``),
        or ``few_inliers``, the paper's trigger: essential-matrix RANSAC finds too few inliers; None: it
        does not."""
        init = self.config.initialiser
        if init.backend != "none" and init.mode == "always":
            return "always"
        if init.backend != "none" and init.mode == "auto" and job.best_inliers < init.min_inliers:
            return "few_inliers"
        return None

    def _trigger_after_mapping(self, best: _Attempt, focal_estimated: bool) -> str | None:
        """Why the initialiser gets a clip whose essential-matrix model ``best`` failed a check (``sfm.init =
        auto``), or None."""
        init = self.config.initialiser
        if best.failure is None or init.mode != "auto" or init.backend == "none":
            return None
        return _init_reason(best.failure[0], focal_estimated)

    def _essential(self, job: _Clip) -> _Attempt:
        """The essential-matrix model: a stereo pair's from its essential matrix, any other clip's from the
        mapper, the fallback mapper and the cross-check."""
        if job.n == 2:
            return self._two_view(job)
        best, other = self._map_with_fallback(job)
        self._cross_check(job, best, other)
        return best

    def _two_view(self, job: _Clip) -> _Attempt:
        """A stereo pair's model from its essential matrix: COLMAP's mappers keep no two-frame model
        (stages.sfm.two_view); there is no second mapper to cross-check with either, so the checks (pair
        consistency, focal sensitivity) decide alone."""
        cfg = self.config
        try:
            pair = two_view_initialisation(job.data, job.cameras, cfg.mapper.min_pair_inliers, seed=cfg.seed)
        except InitialiserError as exc:
            log.info("%s: two-view: %s", job.clip.clip_id, exc)
            return _Attempt("two-view", "essential", None, 0, {}, ("registered_ratio", 0.0))
        recs = [
            reconstruct_from_poses(
                pair,
                job.cameras,
                job.data.frames,
                job.image_ids,
                job.db,
                job.frames_dir,
                job.params,
                True,
                job.log_path,
            )
        ]
        return self._measured(job, "two-view", MapperRun(recs))

    def _mapped(self, job: _Clip, params: MapperParams) -> _Attempt:
        """The model of the mapper ``params.kind`` under ``params``, refined and measured."""
        return self._measured(job, params.kind, run_mapper(job.db, job.frames_dir, params, job.log_path, job.keyframes))

    def _measured(self, job: _Clip, mapper: str, run: MapperRun) -> _Attempt:
        """The largest model of ``run``, refined and measured (:meth:`_attempt`)."""
        att = self._attempt(
            mapper,
            run.models,
            job.n,
            job.image_ids,
            job.data,
            job.focal_estimated,
            job.log_path,
            "essential",
            None if job.focal_estimated else job.cameras,
        )
        att.n_keyframes = run.n_keyframes
        return att

    def _map_with_fallback(self, job: _Clip) -> tuple[_Attempt, _Attempt | None]:
        """The mapper's model, and the fallback mapper's when the first fails a check that may be the mapper's
        fault (a model that is incomplete or disagrees with its own two-view geometry gets a second opinion).
        Returns the better-ranked attempt and the other one (None: the fallback did not run)."""
        cfg = self.config.mapper
        best = self._mapped(job, job.params)
        if best.failure is None or best.failure[0] not in MAPPER_CHECKS or cfg.fallback == "none":
            return best, None
        alt = self._mapped(job, replace(job.params, kind=cfg.fallback))
        log.info("%s: %s failed %s; %s: %s", job.clip.clip_id, cfg.kind, best.failure, cfg.fallback, alt.failure)
        best, other = sorted((best, alt), key=_Attempt.rank, reverse=True)
        return best, other

    def _cross_check_due(self, job: _Clip, best: _Attempt) -> bool:
        """Whether the other mapper must confirm the passing model ``best``: its witnesses are not unanimous,
        or the clip has movers (movers the masks missed bend one mapper's path and not the other's while
        every other check passes)."""
        cfg = self.config
        return (
            best.failure is None
            and cfg.mapper.fallback not in ("none", cfg.mapper.kind)
            and (job.movers or best.values.get("pair_consistency", 1.0) < cfg.cross_check.below)
        )

    def _cross_check(self, job: _Clip, best: _Attempt, other: _Attempt | None) -> None:
        """The other mapper's model ``other`` (run here when due and missing, rerun on other seeds while it
        cannot confirm ``best``) measured against ``best``: sets ``best``'s mapper agreement and witness
        coverage and its first failure."""
        due = self._cross_check_due(job, best)
        if due and other is None:
            other = self._mapped(job, replace(job.params, kind=self.config.mapper.fallback))
        if due:
            other = self._retried_witness(job, best, other)
        if best.failure is None and other is not None:
            self._agreement(job, best, other, due)

    def _retried_witness(self, job: _Clip, best: _Attempt, other: _Attempt | None) -> _Attempt | None:
        """``other``, rerun on the next seeds (up to ``sfm.cross_check_retries`` times) while it cannot confirm
        ``best``: a witness mapper may go wrong on one RANSAC seed, or leave frames out, and the clip is given
        up only when it fails on each."""
        cfg = self.config
        for retry in range(1, cfg.cross_check.retries + 1):
            if other is None or self._confirms(best, other, job.n):
                break
            again = replace(job.params, kind=other.mapper, seed=cfg.seed + retry)
            log.info(
                "%s: %s witness failed %s (registered %d); seed %d",
                job.clip.clip_id,
                other.mapper,
                other.failure,
                0 if other.rec is None else other.rec.num_reg_images(),
                again.seed,
            )
            other = self._mapped(job, again)
        return other

    def _agreement(self, job: _Clip, best: _Attempt, other: _Attempt, due: bool) -> None:
        """Measure how far ``other`` confirms ``best`` (mapper agreement, witness coverage) and check ``best``
        again. A model due a cross-check whose other mapper's model is missing or wrong fails mapper
        agreement (0): nothing confirms a model that its own two-view witnesses doubt."""
        th = self.config.checks.thresholds()
        if other.is_witness(th, job.n):
            best.values["mapper_agreement"] = chk.mapper_agreement(best.rec, other.rec)
            best.values["witness_coverage"] = chk.witness_coverage(best.rec, other.rec)
        elif due:
            best.values["mapper_agreement"] = 0.0
        best.failure = chk.first_failure(best.values, th)

    def _initialise(
        self, job: _Clip, initialiser: Initialiser, reason: str, best: _Attempt | None
    ) -> tuple[_Attempt, str] | None:
        """The model seeded by the initialiser's cameras (:meth:`_initialised`; the reference's when they
        serve as the initialiser's), and the focal length's source. None when the initialiser has no cameras
        for the clip and there is an essential-matrix model ``best`` to keep (without one the clip fails,
        and is retried)."""
        init = job.given_init
        if init is None:
            try:
                init = initialiser.initialise(job.clip.source, job.frames, job.frames_dir)
            except InitialiserError as exc:
                if best is None:
                    raise
                log.warning(
                    "%s: the initialiser has no cameras (%s); the clip keeps its own verdict", job.clip.clip_id, exc
                )
                return None
        best, focal_source = self._initialised(
            init,
            reason,
            job.cameras,
            job.frame_sizes,
            job.per_frame,
            job.focal_estimated,
            job.data,
            job.image_ids,
            job.db,
            job.frames_dir,
            job.params,
            job.log_path,
        )
        return best, focal_source or job.intrinsics_source

    def _record(
        self, job: _Clip, best: _Attempt, init_reason: str | None, focal_source: str, mapper_seconds: float
    ) -> StageResult:
        """The row of the model kept, ``best``, and its artifacts (``checks.json``, ``sparse/``, ``scene/``):
        ``ok``, or ``rejected`` naming the failed check (with what the user can do) or the missing model."""
        cfg = self.config
        out = job.out
        rec = best.rec
        columns: dict[str, Any] = {
            "mapper": best.mapper,
            "init": best.init,
            "init_reason": init_reason,
            "focal_source": focal_source,
            "focal_prior_px": best.focal_prior_px,
            "n_frames": job.n,
            "n_models": best.n_models,
            "n_keyframes": best.n_keyframes,
            "intrinsics_source": job.intrinsics_source,
            "n_cameras": len(job.cameras),
            "movers": job.movers,
            "mapper_seconds": mapper_seconds,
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
        values = {**best.values, "homography_ratio": job.h_ratio}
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
            data = job.data
            export_scene(
                out / "scene", rec, data.frames, data.sources, job.image_ids, job.frames_dir, meta, cfg.num_threads
            )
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
        if cfg.initialiser.focal_bound > 0:
            att = self._seeded(init, prior, params, True, None, data, image_ids, db, frames_dir, log_path)
            for name in ("focal_sensitivity", "focal_uncertainty_pct"):
                att.values.pop(name, None)
            if att.rec is not None:
                cams = chk.registered_cameras(att.rec)
                att.values["initialiser_focal_change"] = abs(np.median([chk.mean_focal(c) for c in cams]) / f_prior - 1)
            th = replace(cfg.checks.thresholds(), max_initialiser_focal_change=cfg.initialiser.focal_bound)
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
            init, cameras, data.frames, image_ids, db, frames_dir, params, cfg.initialiser.refine_poses, log_path
        )
        if cfg.initialiser.refine_poses and not init.known.all() and rec.num_reg_images() >= 2:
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
        if att.rec is not None and cfg.initialiser.refine_poses:
            att.values["initialiser_rotation_deg"] = chk.rotation_change_deg(
                init.cam_from_worlds, init.known, att.rec, image_ids
            )
            att.failure = chk.first_failure(att.values, cfg.checks.thresholds())
        return att

    def _keyframes(self, data: MatchesData) -> list[str] | None:
        """Names of the frames the incremental mapper maps first (a video only), or None for every frame."""
        cfg = self.config
        if not cfg.keyframes.enabled or not data.ordered:
            return None
        idx = select_keyframes([len(k) for k in data.keypoints], data.matches, cfg.keyframes.params())
        return None if idx is None else [data.frames[i] for i in idx]

    def _confirms(self, best: _Attempt, other: _Attempt, n: int) -> bool:
        """``other`` can confirm ``best``: it is a witness and registered enough of ``best``'s frames."""
        th = self.config.checks.thresholds()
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
        poses_kept = not cfg.initialiser.refine_poses and init.startswith(
            "feed-forward"
        )  # an initialiser's poses, kept as given
        with colmap_log(log_path):  # the refinement's and focal-sensitivity's bundle adjustments log through glog
            report = refine(
                rec,
                RefineParams(
                    0 if poses_kept else cfg.refine.rounds,  # kept poses are not adjusted here either
                    cfg.refine.filter_factor,
                    cfg.refine.loss_factor,
                    cfg.refine.min_filter_px,
                    refine_intrinsics=focal_estimated,
                    refine_principal_point=cfg.refine.principal_point,
                    num_threads=cfg.num_threads,
                ),
            )
            log.debug("%s model refined: %s", mapper, report)
            if given_cameras is not None:
                check_calibration_kept(rec, given_cameras)
            values = self._measure(rec, n, image_ids, data, focal_estimated, poses_estimated=not poses_kept)
        values["refine_dropped_share"] = report.n_dropped / max(1, report.n_observations)
        return _Attempt(mapper, init, rec, len(models), values, chk.first_failure(values, cfg.checks.thresholds()))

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
        th = self.config.checks.thresholds()
        witnesses = chk.pair_witnesses(
            rec,
            image_ids,
            data.keypoints,
            data.matches,
            h_ratios={(t["i"], t["j"]): t["h_ratio"] for t in data.two_view},
            max_h_ratio=self.config.checks.pair_max_h_ratio,
            threads=self.config.num_threads,
        )
        consistency = chk.pair_consistency(witnesses, self.config.checks.pair_min_explained_share)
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
