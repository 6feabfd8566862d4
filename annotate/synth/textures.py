"""Textures for the synthetic scenes: photographs shipped with scikit-image plus procedural patterns.

A texture is an (H, W, 3) float32 RGB image in [0, 1] (sRGB values, used as albedo). Texture
coordinates (u, v) are in texture widths/heights: u runs right along image columns, v runs down
along image rows, (0, 0) is the top-left corner of the image, and coordinates wrap (repeat).

:class:`TextureBank` stores a mip pyramid of every texture in one flat array, so that sampling any
mix of textures and levels is a single vectorised gather (bilinear within a level, linear between
levels).
"""

from __future__ import annotations

import functools
from collections.abc import Sequence

import cv2
import numpy as np

#: Colour photographs bundled with ``skimage.data`` (no download). ``motorcycle`` is the left image of
#: its Middlebury stereo pair (``skimage.data.cat`` would be ``chelsea`` a second time).
PHOTOS_RGB = ("astronaut", "coffee", "chelsea", "rocket", "motorcycle", "hubble_deep_field", "immunohistochemistry")
#: Grey-scale photographs in ``skimage.data`` (tinted per surface to give colour).
PHOTOS_GREY = ("brick", "grass", "gravel", "camera", "moon", "coins", "text", "page")
#: Procedural textures, generated from a fixed seed (they do not change with the scene seed).
PROCEDURAL = ("checker", "bricks", "stripes", "noise", "flat")

TEXTURE_NAMES = PHOTOS_RGB + PHOTOS_GREY + PROCEDURAL
_SIZE = 512


def _square(img: np.ndarray, size: int = _SIZE) -> np.ndarray:
    """Centre-crop to a square and resize to (size, size), area interpolation."""
    h, w = img.shape[:2]
    s = min(h, w)
    y0, x0 = (h - s) // 2, (w - s) // 2
    crop = img[y0 : y0 + s, x0 : x0 + s]
    interp = cv2.INTER_AREA if s > size else cv2.INTER_CUBIC
    return cv2.resize(crop, (size, size), interpolation=interp)


def _photo(name: str) -> np.ndarray:
    import skimage.data  # imported lazily: only needed when a photo texture is built

    img = np.asarray(skimage.data.stereo_motorcycle()[0] if name == "motorcycle" else getattr(skimage.data, name)())
    if img.ndim == 2:
        img = np.repeat(img[..., None], 3, axis=-1)
    img = _square(img[..., :3].astype(np.uint8))
    return img.astype(np.float32) / 255.0


def _checker(size: int = _SIZE, cells: int = 8) -> np.ndarray:
    y, x = np.mgrid[0:size, 0:size] * cells // size
    v = np.where((x + y) % 2 == 0, 0.9, 0.15).astype(np.float32)
    return np.repeat(v[..., None], 3, axis=-1)


def _bricks(size: int = _SIZE, rows: int = 8, cols: int = 4) -> np.ndarray:
    """Exactly periodic running-bond bricks with mortar lines; tiles seamlessly."""
    y, x = np.mgrid[0:size, 0:size].astype(np.float32)
    bh, bw = size / rows, size / cols
    row = np.floor(y / bh)
    xs = (x + (row % 2) * bw / 2) % size
    mortar = ((y % bh) < bh * 0.12) | ((xs % bw) < bw * 0.06)
    brick = np.array([0.72, 0.33, 0.22], np.float32)
    grey = np.array([0.80, 0.78, 0.74], np.float32)
    return np.where(mortar[..., None], grey, brick).astype(np.float32)


def _stripes(size: int = _SIZE, n: int = 16) -> np.ndarray:
    x = np.arange(size, dtype=np.float32)
    v = 0.5 + 0.4 * np.sign(np.sin(2 * np.pi * n * (x + 0.5) / size))
    return np.repeat(np.tile(v, (size, 1))[..., None], 3, axis=-1).astype(np.float32)


def _noise(size: int = _SIZE, seed: int = 7) -> np.ndarray:
    """Seamless multi-octave value noise in colour (wrap-around upsampling keeps it tileable)."""
    rng = np.random.default_rng(seed)
    out = np.zeros((size, size, 3), np.float32)
    amp, total = 1.0, 0.0
    for cells in (4, 8, 16, 32, 64):
        grid = rng.random((cells, cells, 3), dtype=np.float32)
        tiled = np.tile(grid, (3, 3, 1))
        big = cv2.resize(tiled, (3 * size, 3 * size), interpolation=cv2.INTER_CUBIC)
        out += amp * big[size : 2 * size, size : 2 * size]
        total += amp
        amp *= 0.6
    out /= total
    out = 0.6 * out.mean(axis=-1, keepdims=True) + 0.4 * out  # muted colours
    lo, hi = out.min(), out.max()
    return (0.15 + 0.75 * (out - lo) / max(hi - lo, 1e-6)).astype(np.float32)


@functools.cache
def load_texture(name: str) -> np.ndarray:
    """The named texture as an (H, W, 3) float32 image in [0, 1]; cached, treat as read-only."""
    if name in PHOTOS_RGB or name in PHOTOS_GREY:
        img = _photo(name)
    elif name == "checker":
        img = _checker()
    elif name == "bricks":
        img = _bricks()
    elif name == "stripes":
        img = _stripes()
    elif name == "noise":
        img = _noise()
    elif name == "flat":
        img = np.ones((4, 4, 3), np.float32)
    else:
        raise KeyError(f"unknown texture {name!r}; known: {', '.join(TEXTURE_NAMES)}")
    img.setflags(write=False)
    return img


def mip_pyramid(img: np.ndarray) -> list[np.ndarray]:
    """Levels 0..L of an (H, W, 3) image, each half the size of the previous (area average), down to 1 px."""
    levels = [img]
    while max(levels[-1].shape[:2]) > 1:
        h, w = levels[-1].shape[:2]
        levels.append(cv2.resize(levels[-1], (max(w // 2, 1), max(h // 2, 1)), interpolation=cv2.INTER_AREA))
    return levels


class TextureBank:
    """Mip pyramids of a list of textures, flattened for vectorised sampling.

    ``index[name]`` is the texture id used by meshes. :meth:`sample` takes per-sample texture ids,
    (u, v) coordinates and a level of detail (log2 of the sample footprint in level-0 texels).
    """

    def __init__(self, names: Sequence[str]) -> None:
        self.names = tuple(dict.fromkeys(names))
        self.index = {n: i for i, n in enumerate(self.names)}
        pyramids = [mip_pyramid(load_texture(n)) for n in self.names]
        n_lev = max(len(p) for p in pyramids)
        self.n_levels = np.array([len(p) for p in pyramids], np.int64)
        self.width = np.ones((len(pyramids), n_lev), np.int64)
        self.height = np.ones((len(pyramids), n_lev), np.int64)
        self.offset = np.zeros((len(pyramids), n_lev), np.int64)
        chunks, pos = [], 0
        for t, pyr in enumerate(pyramids):
            for lev in range(n_lev):
                img = pyr[min(lev, len(pyr) - 1)]
                self.height[t, lev], self.width[t, lev] = img.shape[:2]
                self.offset[t, lev] = pos
                if lev < len(pyr):
                    chunks.append(img.reshape(-1, 3))
                    pos += img.shape[0] * img.shape[1]
                else:  # past the last level: reuse it
                    self.offset[t, lev] = self.offset[t, len(pyr) - 1]
        self.texels = np.concatenate(chunks).astype(np.float32)
        #: (T, 2) level-0 (width, height) in texels
        self.base_size = np.array([(p[0].shape[1], p[0].shape[0]) for p in pyramids], np.float64)

    def __len__(self) -> int:
        return len(self.names)

    def _bilinear(self, tex: np.ndarray, lev: np.ndarray, uv: np.ndarray) -> np.ndarray:
        w = self.width[tex, lev]
        h = self.height[tex, lev]
        off = self.offset[tex, lev]
        x = uv[:, 0] * w - 0.5
        y = uv[:, 1] * h - 0.5
        xf = np.floor(x)
        yf = np.floor(y)
        fx = (x - xf).astype(np.float32)[:, None]
        fy = (y - yf).astype(np.float32)[:, None]
        x0 = xf.astype(np.int64) % w
        y0 = yf.astype(np.int64) % h
        x1 = x0 + 1
        x1[x1 == w] = 0
        row0 = off + y0 * w
        row1 = y0 + 1
        row1[row1 == h] = 0
        row1 = off + row1 * w
        t = self.texels
        top = np.take(t, row0 + x0, axis=0)
        top += (np.take(t, row0 + x1, axis=0) - top) * fx
        bot = np.take(t, row1 + x0, axis=0)
        bot += (np.take(t, row1 + x1, axis=0) - bot) * fx
        top += (bot - top) * fy
        return top

    def sample(self, tex: np.ndarray, uv: np.ndarray, lod: np.ndarray) -> np.ndarray:
        """Trilinear sample: tex (M,) ids, uv (M, 2) wrapped coordinates, lod (M,) >= 0. Returns (M, 3) float32."""
        top = (self.n_levels[tex] - 1).astype(np.float32)
        lod = np.minimum(np.maximum(lod.astype(np.float32), 0.0), top)
        l0 = lod.astype(np.int64)  # floor, lod >= 0
        frac = (lod - l0)[:, None]
        out = self._bilinear(tex, l0, uv)
        blend = frac[:, 0] > 1e-3
        if blend.any():  # only samples between two levels need the second lookup
            i = np.flatnonzero(blend)
            c1 = self._bilinear(tex[i], np.minimum(l0[i] + 1, self.n_levels[tex[i]] - 1), uv[i])
            out[i] += (c1 - out[i]) * frac[i]
        return out


@functools.lru_cache(maxsize=1)
def default_bank() -> TextureBank:
    """A bank with every texture in :data:`TEXTURE_NAMES` (built once per process, ~80 MB)."""
    return TextureBank(TEXTURE_NAMES)
