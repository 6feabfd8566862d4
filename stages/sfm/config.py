"""The ``sfm`` stage's settings: the clip's cameras at the top, and one group each for the mapper, keyframes,
the final refinement, the checks, the cross-check and the initialiser. Every setting keeps one flat name
(``--set sfm.min_fov_deg=20``, a TOML ``[sfm]`` table, the config hash); a group's settings also go by
``group.field`` (``--set sfm.refine.rounds=3``, a ``[sfm.refine]`` table).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

from stages.base import ConfigError, ConfigGroup, StageConfig, flat
from stages.sfm import checks as chk
from stages.sfm.init import InitialiserSettings, InitNoise
from stages.sfm.keyframes import KeyframeParams

__all__ = [
    "ChecksConfig",
    "Config",
    "CrossCheckConfig",
    "InitialiserConfig",
    "KeyframesConfig",
    "MapperConfig",
    "RefineConfig",
]


@dataclass(frozen=True)
class MapperConfig(ConfigGroup):
    """The pycolmap mapper, the verified pairs it gets and its options."""

    kind: Literal["incremental", "global"] = flat("mapper", "incremental")  #: pycolmap mapper
    #: tried when the first registers too few
    fallback: Literal["none", "incremental", "global"] = flat("fallback_mapper", "global")
    min_pair_inliers: int = 15  #: a verified pair with fewer matches does not reach the mapper
    #: two-view geometries: the matches stage's, or COLMAP's geometric verification run again
    #: (stages.sfm.database)
    two_view: Literal["matches", "colmap"] = "matches"
    init_min_tri_angle: float = 8.0  #: incremental mapper: initial-pair triangulation angle, degrees
    init_max_forward_motion: float = 1.0  #: incremental mapper: initial pair's largest forward share of baseline
    global_ba_growth: float = 1.4  #: incremental mapper: model growth (frames, points) between global BAs
    ba_skip_redundant_points: bool = True  #: incremental mapper: global BAs skip redundant 3D points


@dataclass(frozen=True)
class KeyframesConfig(ConfigGroup):
    """Keyframes of a video for the incremental mapper (:mod:`stages.sfm.keyframes`)."""

    #: incremental mapper on a video: map keyframes, then register the frames between them
    enabled: bool = flat("keyframes", True)
    min_frames: int = flat("keyframe_min_frames", 10)  #: shorter clips are mapped whole
    max_gap: int = flat("keyframe_max_gap", 4)  #: most frames from one keyframe to the next
    #: share of a keyframe's tracks the next one still sees
    min_covisibility: float = flat("keyframe_min_covisibility", 0.6)
    #: verified matches two consecutive keyframes share directly
    min_matches: int = flat("keyframe_min_matches", 100)
    #: when a larger share of the frames qualifies, the clip is mapped whole (the saving is small)
    max_share: float = flat("keyframe_max_share", 0.9)

    def params(self) -> KeyframeParams:
        return KeyframeParams(self.min_frames, self.max_gap, self.min_covisibility, self.min_matches, self.max_share)


@dataclass(frozen=True)
class RefineConfig(ConfigGroup):
    """The robust final refinement of every model (:mod:`stages.sfm.refine`)."""

    #: rounds (0 = off): drop outlying observations, Cauchy BA
    rounds: int = flat("refine_rounds", 2)
    filter_factor: float = flat("refine_filter_factor", 6.0)  #: drop observations beyond this many median errors
    loss_factor: float = flat("refine_loss_factor", 3.0)  #: Cauchy loss scale, in median errors
    min_filter_px: float = flat("refine_min_filter_px", 0.5)  #: never drop observations within this many pixels
    #: the principal point stays at the image centre unless true (in the mappers too)
    principal_point: bool = flat("refine_principal_point", False)


@dataclass(frozen=True)
class ChecksConfig(ConfigGroup):
    """The paper's heuristic checks and ours (definitions: docs/pipeline.md)."""

    min_registered_ratio: float = 0.995  #: registered / frames, the paper's bar for a complete clip
    min_fov_deg: float = 30.0  #: FoV along the longer side, degrees; the paper's plausible range
    max_fov_deg: float = 120.0  #: upper end of that range, degrees
    max_distortion_ratio: float = 0.1  #: corner radial displacement / corner radius; the paper's bar
    #: before mapping: median H/F inlier ratio of the verified pairs; ~1 is pure rotation, no depth
    max_homography_ratio: float = 0.95
    min_median_parallax_deg: float = 1.0  #: median widest triangulation angle, degrees; less gives no depth
    max_reprojection_error: float = 2.0  #: mean reprojection error, pixels; a model that misfits its data
    #: share of witness pairs whose matches the model explains; a wrong model disagrees with its pairs
    min_pair_consistency: float = 0.8
    pair_max_h_ratio: float = 0.85  #: pair consistency: pairs with a higher H/F inlier ratio are no witnesses
    #: pair consistency: a pair agrees when the model's relative pose explains this share of the matches its
    #: own essential matrix explains
    pair_min_explained_share: float = 0.85
    #: estimated focal: error rise when the focal length is 25 % off; ~1 means it is not determined
    min_focal_sensitivity: float = 1.1
    #: share of frame pairs whose poses agree (5 deg) across the mappers; they fail in different ways
    min_mapper_agreement: float = 0.9
    #: share of the model's frames the cross-checking mapper registered too (a frame it lacks is
    #: unconfirmed); 0 = off, because full coverage also rejects right sparse models whose witness
    #: registers part of the clip (docs/benchmarks.md)
    min_witness_coverage: float = 0.0
    #: largest predicted RMS rotation error of a frame (BA covariance, stages.sfm.uncertainty),
    #: degrees; a larger one is a pose the data barely hold
    max_rotation_uncertainty_deg: float = 1.0
    #: largest predicted RMS translation-direction error of a frame, degrees; as above
    max_direction_uncertainty_deg: float = 1.0
    #: largest predicted RMS error of an estimated focal length (BA covariance), percent; a focal
    #: length off by e stretches depth by about e, and 3 % is the depth error budget of the dense stages
    #: (AbsRel <= 0.03)
    max_focal_uncertainty_pct: float = 3.0
    #: largest change of a frame pair's relative rotation from the initialiser's cameras to the refined
    #: model, degrees; more means the initialiser was wrong
    max_initialiser_rotation_deg: float = 5.0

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


@dataclass(frozen=True)
class CrossCheckConfig(ConfigGroup):
    """When the other mapper must confirm a passing model, and how often it may try."""

    #: pair consistency under which (or with movers) the other mapper cross-checks
    below: float = flat("cross_check_below", 0.95)
    #: reruns (other seeds) of a cross-checking mapper whose model fails a check
    retries: int = flat("cross_check_retries", 1)
    movers_min_masked: float = 0.005  #: a clip has movers when the masks stage masked this share of its pixels


@dataclass(frozen=True)
class InitialiserConfig(ConfigGroup):
    """The feed-forward initialiser (:mod:`stages.sfm.init`, docs/initialiser.md): when it runs and which."""

    #: auto: the initialiser when essential RANSAC, the mappers or the focal length fail (docs/initialiser.md);
    #: always: for every clip; essential: never
    mode: Literal["auto", "essential", "always"] = flat("init", "auto")
    backend: Literal["none", "reference", "vggt"] = flat("initialiser", "none")  #: initialiser backend
    #: fewer inliers in the best verified pair: use the initialiser (init = auto)
    min_inliers: int = flat("init_min_inliers", 30)
    #: vggt: VGGT-1B model.pt, a VGGT-Ω checkpoint or a train run
    weights: str | None = flat("initialiser_weights", None)
    device: str = flat("initialiser_device", "cpu")  #: vggt: torch device (cpu, cuda, cuda:N, auto)
    #: vggt: frames per forward pass; the rest register against the model
    max_frames: int = flat("initialiser_max_frames", 24)
    #: vggt: a VGGT-Ω's input pixels per frame (VGGT takes width 518)
    pixel_area: int = flat("initialiser_pixel_area", 518 * 392)
    #: unobservable focal: share BA may move the initialiser's (0: held)
    focal_bound: float = flat("initialiser_focal_bound", 0.0)
    #: reference initialiser: focal %, rotation degrees and translation-direction degrees of noise on its
    #: cameras, a stand-in for a network's errors
    reference_noise: tuple[float, float, float] = (0.0, 0.0, 0.0)
    refine_poses: bool = flat("refine", True)  #: bundle-adjust initialiser poses (false keeps them, e.g. GT poses)


@dataclass(frozen=True)
class Config(StageConfig):
    """Mapping, initialisation and the paper's heuristic checks."""

    #: camera model of estimated intrinsics (given intrinsics are PINHOLE)
    camera_model: Literal["SIMPLE_RADIAL", "RADIAL", "OPENCV", "SIMPLE_PINHOLE", "PINHOLE"] = "SIMPLE_RADIAL"
    focal_prior_factor: float = 1.2  #: initial focal length = factor * longer image side (no prior)
    #: auto: one shared camera when all frames have one size (a video), else one per frame
    cameras: Literal["auto", "shared", "per-frame"] = "auto"
    #: auto: the input's calibration (ingest) when it comes with one, else estimated; estimate: always
    #: estimated; reference: known intrinsics from reference_root
    intrinsics: Literal["auto", "estimate", "reference"] = "auto"
    reference_root: str | None = None  #: unified-layout scene root for the reference initialiser / intrinsics
    num_threads: int = 2  #: COLMAP threads (and the task's cpus; 1 gives bit-reproducible models)
    seed: int = 0  #: RANSAC / mapper seed
    write_scene: bool = True  #: export the unified-layout scene of the registered frames
    mapper: MapperConfig = MapperConfig()  #: the mapper and its options
    keyframes: KeyframesConfig = KeyframesConfig()  #: keyframes of a video
    refine: RefineConfig = RefineConfig()  #: the robust final refinement
    checks: ChecksConfig = ChecksConfig()  #: check thresholds
    cross_check: CrossCheckConfig = CrossCheckConfig()  #: the other mapper's confirmation
    initialiser: InitialiserConfig = InitialiserConfig()  #: the feed-forward initialiser

    def __post_init__(self) -> None:
        if self.num_threads < 1:
            raise ConfigError("sfm.num_threads must be >= 1 (it is also the task's cpus request)")
        if self.intrinsics == "reference" and not self.reference_root:
            raise ConfigError("sfm.intrinsics = 'reference' needs sfm.reference_root")
        if self.initialiser.mode == "always" and self.initialiser.backend == "none":
            raise ConfigError("sfm.init = 'always' needs sfm.initialiser")
        if self.initialiser.backend == "vggt" and not self.initialiser.weights:
            raise ConfigError("sfm.initialiser = 'vggt' needs sfm.initialiser_weights (a local weights file)")
        if self.initialiser.max_frames < 2:
            raise ConfigError("sfm.initialiser_max_frames must be >= 2")

    def initialiser_settings(self) -> InitialiserSettings:
        init = self.initialiser
        return InitialiserSettings(
            init.backend,
            self.reference_root,
            InitNoise(*init.reference_noise, seed=self.seed),
            init.weights,
            init.device,
            init.max_frames,
            init.pixel_area,
        )
