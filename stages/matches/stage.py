"""The ``matches`` stage: an ensemble of matchers whose verified correspondences merge into one set of tracks.

Backends (config ``backends``): ``sift`` (OpenCV RootSIFT, ratio test both ways as COLMAP's cross-check, on the selected pairs),
``klt`` (pyramidal LK with a forward-backward check, ordered frames only) and ``lightglue`` (kornia, local
weights only). Pairs: a sequential window plus retrieval loop closures for ordered frames, exhaustive for small or
unordered sets. Keypoints inside movable-object masks (optional ``masks`` stage) are dropped. Every pair is
verified (USAC fundamental matrix) before it is written. Artifacts: see :mod:`stages.matches.io`.
"""

from __future__ import annotations

import json
import logging
import time
from collections.abc import Mapping
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any, Literal

import cv2
import numpy as np

from stages.base import ClipInput, ConfigError, Resources, Stage, StageConfig, StageContext, StageError, StageResult
from stages.common.cv_rng import seed_for_pair
from stages.common.threads import thread_map
from stages.matches import klt, sift
from stages.matches.features import BackendOutput, merge_backends
from stages.matches.io import write_matches
from stages.matches.lightglue import LightGlueBackend, LightGlueParams
from stages.matches.pairs import select_pairs, vlad
from stages.matches.schema import MATCHES
from stages.matches.tracks import build_tracks
from stages.matches.verify import TwoView, VerifyParams, epipolar_inliers, verify_pair
from stages.registry import register

log = logging.getLogger(__name__)

BACKENDS = ("sift", "klt", "lightglue")


class MatchesInputError(StageError):
    """The ingest (or masks) artifacts this stage reads are missing or unreadable."""

    code = "missing_upstream"


@dataclass(frozen=True)
class Config(StageConfig):
    """Matching ensemble, pair selection and verification."""

    backends: tuple[str, ...] = ("sift", "klt")  #: any of sift, klt, lightglue; klt runs on ordered frames only
    order: Literal["auto", "temporal", "unordered"] = "auto"  #: auto: videos and folders > exhaustive_max are temporal
    max_keypoints: int = 2048  #: SIFT / learned keypoints per frame
    sift_ratio: float = 0.85  #: Lowe ratio on RootSIFT distances
    sift_contrast: float = 0.02  #: OpenCV SIFT contrastThreshold (lower finds more, but more repeated-texture points)
    sift_upscale_below: int = 0  #: frames with a longer side below this are upsampled 2x for SIFT (0 = never)
    window: int = 8  #: ordered frames: match each frame with the next `window` frames
    exhaustive_max: int = 30  #: image folders of at most this many frames: unordered, all pairs matched
    loop_k: int = 3  #: ordered frames: retrieval loop-closure candidates per frame (0 = none)
    loop_min_similarity: float = 0.2  #: cosine similarity of VLAD descriptors for a loop-closure candidate
    klt_max_corners: int = 1000  #: KLT corners kept per frame
    klt_min_distance: int = 10  #: pixels between KLT corners
    klt_fb_threshold: float = 1.0  #: forward-backward round-trip error (px) above which a KLT track ends
    #: largest re-alignment (px) of a KLT point against its track's first frame; a larger correction ends the
    #: track, because frame-to-frame tracking drifts (0 = off)
    klt_anchor_threshold: float = 0.5
    verify_max_error: float = 1.5  #: epipolar threshold of the USAC fundamental matrix, pixels
    verify_min_inliers: int = 20  #: a pair with fewer inliers is dropped
    #: joint: one F for all backends' matches; anchored: descriptor matches fix F and tracker matches must agree
    #: with it
    verify_mode: Literal["joint", "anchored"] = "joint"
    use_masks: bool = True  #: drop keypoints inside the masks stage's movable-object masks when present
    mask_dilate: int = 4  #: grow masks by this many pixels before dropping keypoints
    lightglue_features: Literal["disk", "sift"] = "disk"  #: features LightGlue matches
    lightglue_weights: str | None = None  #: local path of the LightGlue state dict (required for lightglue)
    lightglue_detector_weights: str | None = None  #: local path of the DISK state dict (features = disk)
    threads: int = 2  #: threads for SIFT detection and verification (OpenCV releases the GIL)

    def __post_init__(self) -> None:
        unknown = [b for b in self.backends if b not in BACKENDS]
        if unknown or not self.backends:
            raise ConfigError(f"matches.backends: unknown {unknown}; choose from {BACKENDS}")
        if self.window < 1 or self.max_keypoints < 8 or not 0 < self.sift_ratio <= 1:
            raise ConfigError("matches: window >= 1, max_keypoints >= 8 and 0 < sift_ratio <= 1 are required")
        if self.threads < 1:
            raise ConfigError("matches.threads must be >= 1")


def _read_frames(ingest_dir: Path) -> tuple[list[dict[str, Any]], list[np.ndarray]]:
    try:
        entries = json.loads((ingest_dir / "frames.json").read_text())
    except FileNotFoundError as exc:
        raise MatchesInputError(f"{ingest_dir}: no frames.json") from exc
    rgbs = []
    for e in entries:
        bgr = cv2.imread(str(ingest_dir / "frames" / e["name"]), cv2.IMREAD_COLOR)
        if bgr is None:
            raise MatchesInputError(f"cannot read frame {e['name']}")
        rgbs.append(cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB))
    return entries, rgbs


def read_masks(
    masks_dir: Path | None, names: list[str], shapes: list[tuple[int, int]], dilate: int
) -> list[np.ndarray] | None:
    """(H, W) bool movable-object masks (True = drop) per frame, resized to that frame's ``shapes[k]`` = (H, W),
    or None when there is no masks artifact."""
    if masks_dir is None:
        return None
    kernel = np.ones((2 * dilate + 1, 2 * dilate + 1), np.uint8) if dilate > 0 else None
    out = []
    for n, shape in zip(names, shapes, strict=True):
        m = cv2.imread(str(masks_dir / "masks" / (Path(n).stem + ".png")), cv2.IMREAD_GRAYSCALE)
        if m is None:
            raise MatchesInputError(f"masks artifact lacks {n}")
        if m.shape != shape:
            m = cv2.resize(m, (shape[1], shape[0]), interpolation=cv2.INTER_NEAREST)
        m = (m > 127).astype(np.uint8)
        out.append((cv2.dilate(m, kernel) if kernel is not None else m).astype(bool))
    return out


def _split_backends(
    outputs: list[BackendOutput], per_backend: list[dict[tuple[int, int], np.ndarray]]
) -> tuple[dict[tuple[int, int], np.ndarray], dict[tuple[int, int], np.ndarray]]:
    """Matches of descriptor backends (the anchor that verifies a pair) and of trackers, per pair."""
    groups: tuple[dict, dict] = ({}, {})
    for out, mine in zip(outputs, per_backend, strict=True):
        g = groups[1] if out.name == "klt" else groups[0]
        for p, m in mine.items():
            g[p] = np.concatenate([g[p], m]) if p in g else m
    return groups


def verify_merged(
    kp_i: np.ndarray, kp_j: np.ndarray, anchor: np.ndarray | None, tracked: np.ndarray | None, vp: VerifyParams
) -> tuple[np.ndarray, TwoView]:
    """Verify a pair: the descriptor matches (``anchor``, (M, 2)) fix the fundamental matrix; tracker matches are
    kept only where that F explains them (KLT can drift onto repeated texture, which its forward-backward check
    cannot see). A pair whose descriptor matches fail (blur, low texture) is verified on its tracker matches
    alone. Returns the (K, 2) verified matches and the geometry."""
    empty = np.zeros((0, 2), np.int32)
    has_tracks = tracked is not None and len(tracked) > 0
    if anchor is not None and len(anchor):
        tv = verify_pair(kp_i[anchor[:, 0]], kp_j[anchor[:, 1]], vp)
        if tv.F is not None:
            keep = [anchor[tv.inliers]]
            if has_tracks:
                ok = epipolar_inliers(tv.F, kp_i[tracked[:, 0]], kp_j[tracked[:, 1]], vp.max_error)
                keep.append(tracked[ok])
            return np.unique(np.concatenate(keep), axis=0).astype(np.int32), tv
        if not has_tracks:
            return empty, tv
    if has_tracks:
        tv = verify_pair(kp_i[tracked[:, 0]], kp_j[tracked[:, 1]], vp)
        return (tracked[tv.inliers] if tv.F is not None else empty), tv
    return empty, TwoView(np.zeros(0, bool), None, 0.0)


#: What each rejection code means.
REASON_CODES = {"matches.no_verified_pair": "no image pair passed geometric verification"}


@register
class MatchesStage(Stage):
    name = "matches"
    version = 3
    requires = ("ingest",)
    optional = ("prefilter", "masks")
    Config = Config
    resources = Resources(cpus=2, memory_mb=3072)
    schema = MATCHES
    reason_codes = REASON_CODES

    def task_resources(self) -> Resources:
        return replace(self.resources, cpus=float(self.config.threads))

    def max_cpus(self) -> float:
        """Any number: the threads detect frames and verify pairs each on their own, seeded per pair, so the
        matches do not depend on them (tested)."""
        return float("inf")

    def with_threads(self, threads: int) -> Stage:
        threads = max(1, threads)
        return self if threads == self.config.threads else self._with_config(threads=threads)

    def setup(self) -> None:
        self._lightglue: LightGlueBackend | None = None
        if "lightglue" in self.config.backends:
            self._lightglue = self._make_lightglue()
            self._lightglue.load()

    def _make_lightglue(self) -> LightGlueBackend:
        c = self.config
        return LightGlueBackend(
            LightGlueParams(c.lightglue_features, c.lightglue_weights, c.lightglue_detector_weights, c.max_keypoints)
        )

    def process(self, clip: ClipInput, upstream: Mapping[str, Mapping[str, Any]], ctx: StageContext) -> StageResult:
        """Frames and masks; features, pairs and each backend's matches (:meth:`_match`); every pair verified
        (:meth:`_verify`); tracks, artifacts and the row."""
        cfg = self.config
        entries, rgbs = _read_frames(ctx.upstream_dir("ingest"))
        names = [e["name"] for e in entries]
        n = len(rgbs)
        ingest_row = upstream.get("ingest", {})
        ordered = cfg.order == "temporal" or (
            cfg.order == "auto" and (ingest_row.get("source_kind") == "video" or n > cfg.exhaustive_max)
        )
        masks_dir = ctx.upstream_dirs.get("masks") if cfg.use_masks else None
        masks = read_masks(masks_dir, names, [im.shape[:2] for im in rgbs], cfg.mask_dilate) if masks_dir else None
        outputs, pairs, strategy = self._match(clip, rgbs, masks, ordered)
        keypoints, putative, per_backend = merge_backends(outputs, n)
        t = time.perf_counter()
        verified, two_view = self._verify(outputs, per_backend, keypoints, putative)
        t_verify = time.perf_counter() - t
        _, _, stats = build_tracks([len(k) for k in keypoints], verified)
        write_matches(
            ctx.artifact_dir,
            names,
            [e["source"] for e in entries],
            (rgbs[0].shape[1], rgbs[0].shape[0]),
            keypoints,
            verified,
            two_view,
            ordered,
        )
        columns = {
            "n_frames": n,
            "ordered": ordered,
            "pair_strategy": strategy,
            "pairs": len(set(pairs) | set(putative)),
            "verified_pairs": len(verified),
            "matches": int(sum(len(m) for m in verified.values())),
            "keypoints": int(sum(len(k) for k in keypoints)),
            "tracks": stats.n_tracks,
            "mean_track_length": stats.mean_length,
            "inconsistent_tracks": stats.n_inconsistent,
            "backends": ",".join(o.name for o in outputs),
            "backend_seconds": json.dumps({o.name: round(o.seconds, 3) for o in outputs}),
            "verify_seconds": t_verify,
            "masked": masks is not None,
        }
        log.info("%s: %d pairs, %d verified, %d tracks", clip.clip_id, columns["pairs"], len(verified), stats.n_tracks)
        if n < 2 or not verified:
            return StageResult.rejected("no verified image pair", reason_code="matches.no_verified_pair", **columns)
        return StageResult(columns=columns)

    def _match(
        self, clip: ClipInput, rgbs: list[np.ndarray], masks: list[np.ndarray] | None, ordered: bool
    ) -> tuple[list[BackendOutput], list[tuple[int, int]], str]:
        """SIFT features of every frame, the pairs to match (:func:`~stages.matches.pairs.select_pairs`: a
        window and retrieval loop closures for ordered frames) and each backend's putative matches. Returns
        the backends' outputs (sift, klt, lightglue, those that ran), the pairs and the pair strategy."""
        cfg = self.config
        n = len(rgbs)
        grays = [cv2.cvtColor(im, cv2.COLOR_RGB2GRAY) for im in rgbs]
        frame_masks = masks if masks is not None else [None] * n
        outputs: list[BackendOutput] = []
        t0 = time.perf_counter()
        feats = thread_map(
            lambda gm: sift.detect(gm[0], cfg.max_keypoints, gm[1], cfg.sift_contrast, cfg.sift_upscale_below),
            list(zip(grays, frame_masks, strict=True)),
            cfg.threads,
        )
        t_feat = time.perf_counter() - t0
        global_desc = vlad([f.descriptors for f in feats]) if ordered and cfg.loop_k > 0 else None
        pairs, strategy = select_pairs(
            n,
            ordered,
            window=cfg.window,
            exhaustive_max=0 if ordered else cfg.exhaustive_max,
            global_desc=global_desc,
            loop_k=cfg.loop_k,
            loop_min_similarity=cfg.loop_min_similarity,
        )
        if "sift" in cfg.backends:
            t = time.perf_counter()
            out = BackendOutput("sift", [f.keypoints for f in feats], sift.match_pairs(feats, pairs, cfg.sift_ratio))
            out.seconds = time.perf_counter() - t + t_feat
            outputs.append(out)
        if "klt" in cfg.backends and ordered and len({im.shape for im in rgbs}) > 1:
            # KLT follows points from frame to frame of one size
            log.info("%s: frames differ in size; no KLT tracks", clip.clip_id)
        elif "klt" in cfg.backends and ordered:
            t = time.perf_counter()
            params = klt.KltParams(
                cfg.klt_max_corners,
                cfg.klt_min_distance,
                cfg.klt_fb_threshold,
                anchor_threshold=cfg.klt_anchor_threshold,
            )
            out = klt.track(grays, params, masks)
            out.seconds = time.perf_counter() - t
            outputs.append(out)
        if "lightglue" in cfg.backends:
            t = time.perf_counter()
            lg = getattr(self, "_lightglue", None) or self._make_lightglue()
            self._lightglue = lg
            out = lg.run(rgbs, pairs, masks)
            out.seconds = time.perf_counter() - t
            outputs.append(out)
        return outputs, pairs, strategy

    def _verify(
        self,
        outputs: list[BackendOutput],
        per_backend: list[dict[tuple[int, int], np.ndarray]],
        keypoints: list[np.ndarray],
        putative: dict[tuple[int, int], np.ndarray],
    ) -> tuple[dict[tuple[int, int], np.ndarray], list[dict[str, Any]]]:
        """Every putative pair verified (:func:`verify_merged`; the merged matches at once when ``verify_mode``
        is joint). Returns the verified pairs' inlier matches and, per pair, its ``two_view.json`` entry."""
        cfg = self.config
        vp = VerifyParams(max_error=cfg.verify_max_error, min_inliers=cfg.verify_min_inliers)
        anchor, tracked = _split_backends(outputs, per_backend)
        verified: dict[tuple[int, int], np.ndarray] = {}
        two_view = []

        def verify(p: tuple[int, int]) -> tuple[np.ndarray, TwoView]:
            i, j = p
            seed_for_pair(i, j)
            if cfg.verify_mode == "joint":
                return verify_merged(keypoints[i], keypoints[j], putative[p], None, vp)
            return verify_merged(keypoints[i], keypoints[j], anchor.get(p), tracked.get(p), vp)

        order = sorted(putative)
        for (i, j), (m, tv) in zip(order, thread_map(verify, order, cfg.threads), strict=True):
            two_view.append(
                {
                    "i": i,
                    "j": j,
                    "putative": len(putative[(i, j)]),
                    "inliers": len(m),
                    "h_ratio": tv.h_ratio,
                    "F": None if tv.F is None else tv.F.tolist(),
                }
            )
            if tv.F is not None and len(m) >= cfg.verify_min_inliers:
                verified[(i, j)] = m
        return verified, two_view
