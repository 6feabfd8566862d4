"""Camera effects applied to rendered frames: an auto-exposure ramp, a near occluder, a cross-fade.

Frames here are float RGB in [0, 1], shape (H, W, 3). Each effect is a frozen recipe (its fields in
fractions of the image or of the clip) and a pure function of the frame and the frame index.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np


@dataclass(frozen=True)
class Exposure:
    """Auto-exposure drift: a linear gain on the rendered radiance going from ``gain0`` at the first
    frame to ``gain1`` at the last, clipped to [0, 1] (bright areas saturate as a camera's do)."""

    gain0: float = 0.7
    gain1: float = 1.3

    def gain(self, i: int, n: int) -> float:
        """Gain of frame ``i`` of ``n``."""
        return self.gain0 + (self.gain1 - self.gain0) * i / max(n - 1, 1)


def apply_exposure(image: np.ndarray, gain: float) -> np.ndarray:
    """``image`` (H, W, 3) float in [0, 1] times ``gain``, clipped to [0, 1]."""
    return np.clip(image * gain, 0.0, 1.0)


@dataclass(frozen=True)
class Occluder:
    """A near, out-of-focus object (a hand, a wing) sweeping across the lens from left to right.

    It enters at frame ``start`` (its leading edge at the left border) and has left the image after
    ``frames`` frames. Its shape is an ellipse with semi-axes ``half_width`` x image width and
    ``half_height`` x image height, centred at ``centre_y`` x image height; the edge is soft over
    ``edge`` x image height (defocus). ``rgb`` is its colour (0-255), with a faint low-frequency
    mottling of ``mottle`` (fraction of the colour) so that it is not a flat fill.
    """

    start: int = 10
    frames: int = 8
    half_width: float = 0.32
    half_height: float = 0.75
    centre_y: float = 0.6
    edge: float = 0.06
    rgb: tuple[int, int, int] = (70, 52, 40)
    mottle: float = 0.15

    def centre_x(self, i: int, width: int) -> float | None:
        """Centre column (pixels) at frame ``i``; None when the occluder is out of view."""
        k = i - self.start
        if k < 0 or k > self.frames:
            return None
        a = self.half_width * width
        return -a + (width + 2 * a) * k / self.frames


def occluder_alpha(occ: Occluder, i: int, width: int, height: int) -> np.ndarray:
    """(H, W) float32 coverage in [0, 1] of frame ``i`` by the occluder (all zero when out of view)."""
    cx = occ.centre_x(i, width)
    alpha = np.zeros((height, width), np.float32)
    if cx is None:
        return alpha
    ys, xs = np.mgrid[0:height, 0:width].astype(np.float32)
    r = ((xs - cx) / (occ.half_width * width)) ** 2 + ((ys - occ.centre_y * height) / (occ.half_height * height)) ** 2
    alpha[r <= 1.0] = 1.0
    sigma = max(occ.edge * height, 0.5)
    return cv2.GaussianBlur(alpha, (0, 0), sigma)


def occluder_texture(occ: Occluder, width: int, height: int, seed: int) -> np.ndarray:
    """(H, W, 3) float RGB in [0, 1]: the occluder's colour with its mottling (fixed over the sweep)."""
    rng = np.random.default_rng(seed)
    coarse = rng.normal(0.0, 1.0, (max(height // 8, 2), max(width // 8, 2))).astype(np.float32)
    noise = cv2.resize(coarse, (width, height), interpolation=cv2.INTER_CUBIC)
    noise /= max(float(np.abs(noise).max()), 1e-6)
    base = np.asarray(occ.rgb, np.float32) / 255.0
    return np.clip(base[None, None, :] * (1.0 + occ.mottle * noise[..., None]), 0.0, 1.0)


def apply_occluder(image: np.ndarray, alpha: np.ndarray, texture: np.ndarray) -> np.ndarray:
    """``image`` (H, W, 3) float with ``texture`` composited over it with coverage ``alpha`` (H, W)."""
    a = alpha[..., None]
    return image * (1.0 - a) + texture * a


def crossfade_weight(j: int, frames: int) -> float:
    """Weight of the incoming shot in frame ``j`` (0-based) of a ``frames``-frame cross-fade: strictly
    between 0 and 1, rising linearly (the frames before and after the fade are the pure shots)."""
    return (j + 1) / (frames + 1)
