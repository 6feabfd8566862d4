"""Render a preset into an in-memory clip with exact ground truth.

Frame ``i`` of a clip is the video frame ``i`` (decoded-frame index of the mp4), named ``{i:05d}.png``.
Cameras are camera-from-world (3, 4), OpenCV axes, metres; each shot has its own world frame (z up).
Depth is z-depth along the optical axis in metres, 0 where the pixel-centre ray hits nothing.
"""

from __future__ import annotations

import logging
import zlib
from dataclasses import dataclass

import cv2
import numpy as np

from annotate.synth.effects import (
    apply_exposure,
    apply_occluder,
    crossfade_weight,
    occluder_alpha,
    occluder_texture,
)
from annotate.synth.presets import Overlay, Preset, Shot, get_preset
from annotate.synth.render import SceneGeometry, render_view
from annotate.synth.textures import default_bank
from annotate.synth.worlds import WORLDS, distinct_surfaces
from stages.common.layout import Scene

logger = logging.getLogger(__name__)

#: Bump when rendering changes so that cached clips are re-rendered.
SYNTH_VERSION = 3  # 2: lossless video (reproducible decoded frames); 3: distinct surfaces
DEFAULT_SIZE = (320, 240)


@dataclass(frozen=True, eq=False)
class SynthClip:
    """One rendered clip. ``images``: (N, H, W, 3) uint8 RGB. ``depths``: (N, H, W) float32 z-depth,
    metres, 0 = invalid. ``dynamic_masks``: (N, H, W) bool, True on movers. ``valid_masks``: (N, H, W)
    bool, depth > 0 and not under a burned-in overlay. ``cam_from_worlds``: (N, 3, 4) float64,
    OpenCV camera-from-world. ``intrinsics``: (N, 3, 3) float64 pixels. ``meta``: JSON-able facts."""

    name: str
    images: np.ndarray
    depths: np.ndarray
    dynamic_masks: np.ndarray
    valid_masks: np.ndarray
    cam_from_worlds: np.ndarray
    intrinsics: np.ndarray
    fps: float
    meta: dict

    def __len__(self) -> int:
        return len(self.images)

    @property
    def image_names(self) -> list[str]:
        return [f"{i:05d}.png" for i in range(len(self))]

    @property
    def shot_cuts(self) -> list[int]:
        """Index of the first frame of every shot after the first."""
        return list(self.meta["shot_cuts"])

    def to_scene(self) -> Scene:
        """The clip as a unified-layout :class:`Scene` (sources = frame indices, extra = meta)."""
        return Scene(
            image_names=self.image_names,
            cam_from_worlds=self.cam_from_worlds,
            intrinsics=self.intrinsics,
            images=list(self.images),
            depths=self.depths,
            masks=self.valid_masks,
            dynamic_masks=self.dynamic_masks,
            sources=list(range(len(self))),
            extra=dict(self.meta),
        )


def _camera_effects(p: Preset, images: list[np.ndarray], seed: int) -> tuple[list[np.ndarray], np.ndarray | None]:
    """The exposure ramp and the occluder applied to float RGB frames, then quantised to uint8 RGB.
    Returns (frames, per-frame occluder coverage (N, H, W) float32 in [0, 1] or None)."""
    n = len(images)
    height, width = images[0].shape[:2]
    coverage = None
    if p.occluder is not None:
        coverage = np.stack([occluder_alpha(p.occluder, i, width, height) for i in range(n)])
        texture = occluder_texture(p.occluder, width, height, seed)
    out = []
    for i, image in enumerate(images):
        if p.exposure is not None:
            image = apply_exposure(image, p.exposure.gain(i, n))
        if coverage is not None:
            image = apply_occluder(image, coverage[i], texture)
        out.append(np.round(np.clip(image, 0.0, 1.0) * 255.0).astype(np.uint8))
    return out, coverage


def overlay_box(overlay: Overlay, width: int, height: int) -> tuple[int, int, int, int]:
    """(x0, y0, x1, y1) pixel box of the overlay, x1/y1 exclusive."""
    x0 = round(overlay.margin_frac * width)
    y0 = round(overlay.margin_frac * height)
    return x0, y0, x0 + max(4, round(overlay.width_frac * width)), y0 + max(4, round(overlay.height_frac * height))


def burn_overlay(image: np.ndarray, overlay: Overlay, box: tuple[int, int, int, int]) -> None:
    """Draw the filled box and its text into ``image`` (H, W, 3) uint8 RGB, in place."""
    x0, y0, x1, y1 = box
    cv2.rectangle(image, (x0, y0), (x1 - 1, y1 - 1), overlay.box_rgb, thickness=-1)
    font = cv2.FONT_HERSHEY_SIMPLEX
    (tw, th), _ = cv2.getTextSize(overlay.text, font, 1.0, 2)
    scale = min(0.85 * (x1 - x0) / tw, 0.7 * (y1 - y0) / th)
    thick = max(1, round(2 * scale))
    (tw, th), _ = cv2.getTextSize(overlay.text, font, scale, thick)
    org = (x0 + (x1 - x0 - tw) // 2, y0 + (y1 - y0 + th) // 2)
    cv2.putText(image, overlay.text, org, font, scale, overlay.text_rgb, thick, cv2.LINE_AA)


def _shot_rng(seed: int, preset: str, shot: int, stream: int = 0) -> np.random.Generator:
    """The generator of one shot's world; ``stream`` 1 varies its texture windows."""
    key = [seed, zlib.crc32(preset.encode()), shot] + ([stream] if stream else [])
    return np.random.default_rng(np.random.SeedSequence(key))


@dataclass(frozen=True, eq=False)
class _View:
    """One rendered frame of a shot: float RGB (H, W, 3) in [0, 1] and its centre sub-frame's GT."""

    image: np.ndarray
    depth: np.ndarray
    dynamic: np.ndarray
    cam: np.ndarray
    k: np.ndarray


def _render_shot_frame(
    geom: SceneGeometry, shot: Shot, p: Preset, k: int, n_s: int, size: tuple[int, int], supersample: int
) -> _View:
    """Frame ``k`` of a shot of ``n_s`` frames (``k`` outside [0, n_s) extends the camera path, for
    cross-fades), averaged over the motion-blur sub-frames."""
    width, height = size
    offsets = [0.0]
    if p.blur is not None:
        j = np.arange(p.blur.subframes)
        offsets = list(((j + 0.5) / p.blur.subframes - 0.5) * p.blur.shutter)
    acc = np.zeros((height, width, 3), np.float64)
    centre = None
    for j_off, off in enumerate(offsets):
        s = (k + off) / (n_s - 1)
        kk = shot.lens.intrinsics(s, width, height)
        cam = shot.camera.cam_from_world(s)
        view = render_view(geom, (k + off) / p.fps, kk, cam, width, height, supersample if len(offsets) == 1 else 1)
        acc += view.image
        if j_off == len(offsets) // 2:  # the centre sub-frame (offset 0) carries the ground truth
            centre = (view.depth, view.dynamic, cam, kk)
    assert centre is not None
    return _View(acc / len(offsets), *centre)


def render_preset(
    preset: str | Preset,
    *,
    seed: int = 0,
    n_frames: int | None = None,
    size: tuple[int, int] = DEFAULT_SIZE,
    supersample: int = 2,
    name: str | None = None,
) -> SynthClip:
    """Render a preset (a name in ``PRESET_NAMES`` or a :class:`Preset`) at ``size`` = (width, height)
    pixels. ``n_frames`` defaults to the preset's. Same arguments give byte-identical output.

    A cross-fade of ``Preset.dissolve`` frames (at most the shorter shot's length) is centred on each
    shot boundary: those frames blend the outgoing shot's path continued past its end with the incoming
    shot's path continued before its start; their GT is the shot they belong to, with no valid pixel."""
    p = get_preset(preset) if isinstance(preset, str) else preset
    width, height = size
    n = p.n_frames if n_frames is None else n_frames
    lengths = p.shot_lengths(n)
    fade = min([p.dissolve, *lengths]) if len(lengths) > 1 else 0
    bank = default_bank()
    views: list[dict[int, _View]] = []
    shots_meta, cuts = [], []
    start = 0
    for si, (shot, n_s) in enumerate(zip(p.shots, lengths, strict=True)):
        world = WORLDS[shot.world](_shot_rng(seed, p.name, si), shot.movers)
        world = distinct_surfaces(world, _shot_rng(seed, p.name, si, 1))
        geom = SceneGeometry(world, bank)
        if si > 0:
            cuts.append(start)
        shots_meta.append({"start": start, "stop": start + n_s, "world": shot.world, "movers": shot.movers})
        lo = -(fade // 2) if si > 0 else 0
        hi = n_s + (fade - fade // 2) if si < len(lengths) - 1 else n_s
        views.append({k: _render_shot_frame(geom, shot, p, k, n_s, size, supersample) for k in range(lo, hi)})
        start += n_s
        logger.debug("%s: shot %d (%s) rendered, %d frames", p.name, si, shot.world, n_s)
    images, depths, dyn, cams, ks, faded = [], [], [], [], [], []
    for si, n_s in enumerate(lengths):
        for k in range(n_s):
            v = views[si][k]
            image = v.image
            if si > 0 and k < fade - fade // 2:  # the second half of the fade into this shot
                w = crossfade_weight(k + fade // 2, fade)
                image = (1 - w) * views[si - 1][lengths[si - 1] + k].image + w * image
            elif si < len(lengths) - 1 and k >= n_s - fade // 2:  # the first half of the fade out of it
                w = crossfade_weight(k - (n_s - fade // 2), fade)
                image = (1 - w) * image + w * views[si + 1][k - n_s].image
            faded.append(image is not v.image)
            images.append(image)
            depths.append(v.depth)
            dyn.append(v.dynamic)
            cams.append(v.cam)
            ks.append(v.k)
    images, coverage = _camera_effects(p, images, seed)
    depth = np.stack(depths)
    valid = depth > 0
    valid[np.asarray(faded, bool)] = False
    if coverage is not None:
        valid &= coverage <= 0.5
    box = None
    if p.overlay is not None:
        box = overlay_box(p.overlay, width, height)
        for img in images:
            burn_overlay(img, p.overlay, box)
        valid[:, box[1] : box[3], box[0] : box[2]] = False
    zoom = any(s.lens.zooms for s in p.shots)
    meta = {
        "generator": "annotate.synth",
        "generator_version": SYNTH_VERSION,
        "preset": p.name,
        "description": p.description,
        "seed": int(seed),
        "size": [int(width), int(height)],
        "fps": float(p.fps),
        "n_frames": int(n),
        "supersample": int(supersample),
        "dynamic": p.dynamic,
        "expected_verdict": str(p.verdict),
        "expected_reason": p.reason,
        "zoom": zoom,
        "notes": list(p.notes),
        "shot_cuts": cuts,
        "dissolves": [[c - fade // 2, c - fade // 2 + fade] for c in cuts] if fade else [],
        "exposure": None if p.exposure is None else {"gain0": p.exposure.gain0, "gain1": p.exposure.gain1},
        "occluder": None
        if coverage is None
        else {"coverage": [round(float(c.mean()), 4) for c in coverage], "rgb": list(p.occluder.rgb)},
        "shots": shots_meta,
        "overlay_box": list(box) if box is not None else None,
        "motion_blur": None if p.blur is None else {"subframes": p.blur.subframes, "shutter": p.blur.shutter},
        "conventions": {
            "depth": "z-depth along the optical axis, metres; 0 = ray hits nothing (sky)",
            "cam_from_worlds": "camera-from-world [R|t], OpenCV axes (x right, y down, z forward); each shot has its own world frame, z up",
            "intrinsics": "pixels, per frame; intrinsics.npy puts pixel centres at +0.5 (pixel_center_offset)",
            "dynamic_masks": "255 where a moving object covers the pixel centre",
            "masks": "255 where depth is valid, not under the overlay or the occluder, and not in a cross-fade",
            "dissolves": "[first, stop) frame ranges of each cross-fade; its frames' GT is the shot they belong to",
        },
    }
    return SynthClip(
        name=name or p.name,
        images=np.stack(images),
        depths=depth,
        dynamic_masks=np.stack(dyn),
        valid_masks=valid,
        cam_from_worlds=np.stack(cams),
        intrinsics=np.stack(ks),
        fps=p.fps,
        meta=meta,
    )
