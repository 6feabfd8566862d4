"""The ``prefilter`` stage: is this clip worth reconstructing? (the paper's "VLM pre-filtering").

Output is the paper's schema (classification ACCEPT / REJECT_HARD / REJECT_SOFT, reason, scene dynamics
Static / Dynamic) from one of three backends (``Config.backend``): ``heuristic`` (default, CPU, no weights;
measures each criterion of the prompt, :mod:`stages.prefilter.heuristic.classify`; every score is a column,
every threshold a setting); ``openai`` (any OpenAI-compatible chat-completions server with a VLM, sent the
prompt verbatim and ``n_frames`` frames, :mod:`.openai_backend`); ``transformers`` (a local VLM directory,
:mod:`.transformers_backend`).

A non-ACCEPT verdict is a rejection (the row keeps every column). Every verdict has a stable code
(``reason_code``, :class:`~stages.prefilter.reasons.ReasonCode`): the heuristic backend's first reason's
(``reason_codes``: all of them), a VLM's class of verdict. A VLM answer that does not match the
schema is a failed row (:class:`~stages.prefilter.prompt.InvalidAnswer`, the raw text truncated in the
error message); the whole raw text is kept as ``clips/<clip_id>/logs/prefilter.raw_answer.txt`` (the
runner removes the artifact directory of a failed task). Artifacts: ``verdict.json`` (verdict and scores).
"""

from __future__ import annotations

import json
import logging
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, Literal

from stages.base import ClipInput, Resources, Stage, StageConfig, StageContext, StageResult
from stages.prefilter.frames import evenly, read_all, read_entries, read_rgb
from stages.prefilter.prompt import InvalidAnswer, Verdict
from stages.prefilter.reasons import REASON_CODES, ReasonCode
from stages.prefilter.schema import PREFILTER
from stages.registry import register

log = logging.getLogger(__name__)

RAW_ANSWER_FILE = "prefilter.raw_answer.txt"


@dataclass(frozen=True)
class Config(StageConfig):
    """Backend choice, VLM access, and every heuristic threshold (units in the field notes)."""

    backend: Literal["heuristic", "openai", "transformers"] = "heuristic"  #: which backend decides
    # --- VLM backends
    n_frames: int = 8  #: frames sent to a VLM, evenly spread over the ingest frames
    image_side: int = 448  #: longest side of frames sent to a VLM, pixels
    jpeg_quality: int = 85  #: JPEG quality of frames sent to an endpoint
    base_url: str = "http://127.0.0.1:8000/v1"  #: OpenAI-compatible server (…/v1); /chat/completions is appended
    model: str = ""  #: model name on the server (openai) or model directory (transformers)
    api_key_env: str = "OPENAI_API_KEY"  #: environment variable holding the API key (empty: send none)
    timeout_s: float = 120.0  #: per request, seconds
    max_retries: int = 4  #: extra attempts after a 5xx / 429 / timeout / connection error
    backoff_s: float = 2.0  #: first back-off, seconds; doubles per retry
    max_tokens: int = 256  #: generation budget of the answer
    temperature: float = 0.0  #: sampling temperature (0: greedy)
    json_mode: bool = True  #: send response_format {"type": "json_object"}
    device: str = "cpu"  #: torch device of the transformers backend
    # --- heuristic: working sizes
    work_side: int = 320  #: longest side of the frames the measures run on, pixels
    cut_dense: bool = True  #: decode the whole video at cut_side for cut detection (exact source indices)
    cut_side: int = 160  #: longest side of the dense cut-detection pass, pixels
    cut_max_frames: int = 3000  #: dense pass decodes at most this many frames (even stride beyond)
    # --- heuristic: step 1 (REJECT_HARD)
    cut_min_score: float = 18.0  #: flow-compensated grey residual (0-255) of a cut, at least
    cut_ratio: float = 3.0  #: ... and at least this times the median of the pairs around it
    cut_window: int = 12  #: pairs on each side for that median
    cut_reject_folders: bool = False  #: image folders: reject on cuts too (a folder may be a sparse photo set)
    cut_min_inliers: int = 30  #: a candidate cut stays when no frame pair across it has this many SIFT/F inliers
    #: dense-pass frames c - o before and c - 1 + o after a candidate cut at c that are matched across it
    cut_offsets: tuple[int, ...] = (1, 2, 4, 8)
    #: ... and when the hue-saturation histogram moves at least this far (Bhattacharyya, 0-1) across it
    cut_colour_min: float = 0.3
    #: ... and at least this times the most it moves between neighbouring frames on one side (a cut's
    #: colours jump; a hand-held camera's large viewpoint change over one scene keeps them)
    cut_colour_ratio: float = 2.0
    dissolve_frames: int = 12  #: dissolve test window, dense-pass frames (a cross-fade up to this long is found)
    #: a window is gradual when no consecutive step moves the histogram more than this share of its move
    dissolve_max_step: float = 0.5
    screen_min_flat: float = 0.5  #: screen recording: at least this share of pixels exactly flat ...
    screen_max_palette: int = 150  #: ... and at most this many colours cover 99 % of pixels (terminal: 18)
    blur_max_ratio: float = 0.5  #: severe motion blur: gradient ratio along/across motion below this
    blur_min_frames: int = 3  #: ... over at least this many moving frames
    blur_min_motion_px: float = 2.0  #: a frame counts as moving when its median flow exceeds this (work_side px)
    overlay_persist: float = 0.9  #: an edge pixel is static when present in this share of frames
    overlay_max_std: float = 8.0  #: ... and its grey value varies by at most this std (0-255) over them
    overlay_max_fraction: float = 0.02  #: heavy overlay: static-edge boxes cover at least this share of the image
    #: a static-edge group counts when its gradients spread over directions this much (0: one straight edge,
    #: which motion along it leaves in place; 1: all directions alike, as in text)
    overlay_min_isotropy: float = 0.2
    # --- heuristic: step 2 (REJECT_SOFT)
    #: stationary camera: median point displacement below this share of the diagonal (no baseline, no depth)
    stationary_max_motion: float = 0.01
    parallax_min: float = 0.0035  #: rotation/zoom only: p80 best-homography residual below this share of the diagonal
    parallax_span: int = 8  #: frames tracked from each anchor
    parallax_anchors: int = 6  #: anchor frames per clip
    texture_min_eig: float = 1e-3  #: Shi-Tomasi response (image in [0, 1]) of a textured cell
    texture_min_fraction: float = 0.25  #: lack of texture: fewer textured cells than this share
    #: repetitive texture: a textured cell's corner patch repeats when it correlates (NCC) this much elsewhere
    repetition_min_ncc: float = 0.9
    repetition_max_fraction: float = 0.7  #: ... and repeating cells reach this share of the textured ones
    dominance_max: float = 0.9  #: dynamic dominance: median moving share of the frame above this
    # --- heuristic: step 3
    dynamic_residual_px: float = 1.0  #: flow residual (work_side px) of an independently moving pixel
    dynamic_frames: int = 12  #: frames (evenly spread) on which independent motion is measured
    dynamic_target_px: float = 12.0  #: frame gap for that test: the background moves about this far (px) ...
    dynamic_max_gap: int = 4  #: ... but at most this many frames (motion off the epipolar lines grows with it)
    dynamic_quantile: float = 0.9  #: per-frame moving fractions are summarised by this quantile
    dynamic_min_fraction: float = 0.02  #: Dynamic when that quantile is at least this share of the image

    def __post_init__(self) -> None:
        if self.n_frames < 1 or self.work_side < 32 or self.cut_side < 16:
            raise ValueError("prefilter: n_frames >= 1, work_side >= 32, cut_side >= 16")
        if self.max_retries < 0 or self.timeout_s <= 0:
            raise ValueError("prefilter: max_retries >= 0 and timeout_s > 0")


@register
class PrefilterStage(Stage):
    name = "prefilter"
    version = 4
    requires = ("ingest",)
    Config = Config
    resources = Resources(cpus=1, memory_mb=2048)
    schema = PREFILTER
    reason_codes = REASON_CODES

    def __init__(self, config: StageConfig | None = None) -> None:
        super().__init__(config)
        self._vlm: Any = None

    def setup(self) -> None:
        cfg = self.config
        if cfg.backend == "openai":
            from stages.prefilter.openai_backend import OpenAIBackend

            self._vlm = OpenAIBackend.from_config(cfg)
        elif cfg.backend == "transformers":
            from stages.prefilter.transformers_backend import TransformersBackend

            self._vlm = TransformersBackend.from_config(cfg)

    def __setstate__(self, state: dict[str, Any]) -> None:
        super().__setstate__(state)
        self._vlm = None

    def process(self, clip: ClipInput, upstream: Mapping[str, Mapping[str, Any]], ctx: StageContext) -> StageResult:
        cfg = self.config
        ingest_dir = ctx.upstream_dir("ingest")
        row = upstream["ingest"]
        columns: dict[str, Any] = {"backend": cfg.backend}
        if cfg.backend == "heuristic":
            from stages.prefilter.heuristic.classify import classify

            entries, frames = read_all(ingest_dir)
            res = classify(cfg, frames, entries, clip.source, row.get("source_kind") or "video")
            verdict = res.verdict
            codes = [str(c) for c in res.codes]
            code = codes[0]
            columns.update(res.scores, cut_frames=res.cut_frames, reason_codes=codes)
        else:
            if self._vlm is None:
                self.setup()
            entries = read_entries(ingest_dir)
            picked = [entries[i] for i in evenly(len(entries), cfg.n_frames)]
            images = [read_rgb(ingest_dir, e["name"]) for e in picked]
            try:
                verdict, meta = self._vlm.classify(images)
            except InvalidAnswer as exc:
                # the runner discards the artifact dir of a failed task: keep the raw text with the logs
                logs = ctx.workdir / "clips" / clip.clip_id / "logs"
                logs.mkdir(parents=True, exist_ok=True)
                (logs / RAW_ANSWER_FILE).write_text(exc.raw)
                raise
            columns.update(model=cfg.model, n_frames_sent=len(images), **meta)
            code = _VLM_CODES[verdict.classification]
        columns.update(
            classification=verdict.classification, verdict_reason=verdict.reason, scene_dynamics=verdict.scene_dynamics
        )
        (ctx.artifact_dir / "verdict.json").write_text(
            json.dumps({**columns, "reason_code": code}, indent=1, default=str)
        )
        log.info("%s: %s (%s) %s", clip.source, verdict.classification, verdict.scene_dynamics, verdict.reason)
        if verdict.classification != "ACCEPT":
            return StageResult.rejected(f"{verdict.classification}: {verdict.reason}", reason_code=code, **columns)
        return StageResult(columns=columns, reason_code=code)


_VLM_CODES = {
    "ACCEPT": str(ReasonCode.ACCEPT),
    "REJECT_HARD": str(ReasonCode.VLM_REJECT_HARD),
    "REJECT_SOFT": str(ReasonCode.VLM_REJECT_SOFT),
}


__all__ = ["Config", "PrefilterStage", "Verdict"]
