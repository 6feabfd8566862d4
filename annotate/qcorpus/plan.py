"""Which clips the quality-classifier corpus holds: synthetic renders of every preset (plus dynamic variants
of a few, so the dynamic ensemble has both classes) over many seeds, frame counts, sizes and encodes, and
frame subsets of the real cases with ground truth. Every item is a pure function of its index, so a rerun
plans the same clips and a larger ``per_preset`` only appends items.
"""

from __future__ import annotations

import dataclasses
import zlib
from dataclasses import dataclass

import numpy as np

from annotate.synth.presets import PRESET_NAMES, PRESETS, Preset, Shot
from annotate.synth.trajectories import CameraPath, Lens

__all__ = ["REAL_CASES", "CorpusItem", "CorpusPlan", "Window", "corpus_presets", "plan_items", "varied_preset"]


@dataclass(frozen=True)
class CorpusItem:
    """One clip of the corpus. ``name``: its input's file stem / folder and its GT scene's name;
    ``source``: the preset or real case (the unit leave-one-source-out holds out); ``group``: clips of one
    world (one render seed, or one real case), never split across cross-validation folds; ``kind``: static /
    dynamic; ``seed``: render seed (-1 real); ``n_frames``; ``size`` (width, height) pixels ((0, 0) real: the
    case's own); ``crf``: libx264 quality of the encode (0 lossless; -1 real: image folder); ``frames``: the
    real case's image indices kept."""

    name: str
    source: str
    group: str
    kind: str
    seed: int
    n_frames: int
    size: tuple[int, int]
    crf: int
    frames: tuple[int, ...] = ()

    @property
    def real(self) -> bool:
        return self.seed < 0


@dataclass(frozen=True)
class CorpusPlan:
    """How many clips and how they vary."""

    per_preset: int = 22  #: synthetic clips per preset (and per dynamic variant)
    frames: tuple[int, ...] = (8, 10, 12)  #: frame counts drawn from, per clip
    sizes: tuple[tuple[int, int], ...] = ((160, 120), (192, 144), (224, 168))  #: (width, height) drawn from
    long_per_preset: int = 2  #: clips per preset of ``make run``'s size (frames and sizes below)
    long_frames: tuple[int, ...] = (16, 20, 24)  #: frame counts of the long clips
    long_sizes: tuple[tuple[int, int], ...] = ((256, 192), (320, 240))  #: sizes of the long clips
    lossy_share: float = 0.5  #: share of clips encoded lossy (libx264 crf in ``crf_range``)
    crf_range: tuple[int, int] = (20, 32)  #: lossy crf drawn uniformly from [lo, hi]
    real: bool = True  #: include the real cases with ground truth
    real_variants: int = 5  #: frame subsets per real case (fewer where the case has too few frames)
    real_frames: int = 10  #: frames per real subset
    presets: tuple[str, ...] | None = None  #: the presets to render (default: every corpus preset)
    #: presets sfm stops before mapping at these sizes (homography ratio: no parallax, so no features):
    #: rendered once per ``sparse_every`` items
    sparse_presets: tuple[str, ...] = ("rotation-only", "zoom", "static-camera-dynamic", "fast-pan", "motion-blur")
    sparse_every: int = 4
    variants: tuple[str, ...] = ("default", "lenient")  #: pipeline variants run (annotate.qcorpus.build)

    def __post_init__(self) -> None:
        if self.per_preset < 0 or not 0.0 <= self.lossy_share <= 1.0 or min(self.frames) < 4:
            raise ValueError(f"bad corpus plan: {self}")


#: real case -> (image folder inside the case, number of images, dynamic). The Middlebury stereo pair is one
#: two-frame clip.
REAL_CASES: dict[str, tuple[str, int, bool]] = {
    "strecha_fountain_p11": ("images", 11, False),
    "middlebury_mvs_temple_sparse_ring": ("images", 16, False),
    "middlebury2014_motorcycle_stereo": ("images", 2, False),
    "kitti_odometry_seq_a": ("image_l", 51, True),
    "icl_nuim_livingroom1_clean_open3d": ("image", 100, False),
    "instant_ngp_fox": ("images", 50, False),
}


def _with_movers(p: Preset, name: str, movers: int) -> Preset:
    shots = tuple(dataclasses.replace(s, movers=movers) for s in p.shots)
    return dataclasses.replace(p, name=name, description=f"{p.description}, {movers} people walking", shots=shots)


def corpus_presets() -> dict[str, Preset]:
    """Every suite preset, plus dynamic variants (people walking) of an orbit, a street walk, a shot cut and
    a fast pan: the suite alone has one good dynamic preset."""
    out = {n: PRESETS[n] for n in PRESET_NAMES}
    for base, movers in (("static-orbit", 4), ("static-forward", 3), ("shot-cut", 3), ("fast-pan", 3)):
        name = f"dynamic-{base.split('-', 1)[1]}" if base.startswith("static") else f"{base}-people"
        out[name] = _with_movers(PRESETS[base], name, movers)
    return out


def _rng(*key: object) -> np.random.Generator:
    return np.random.default_rng([zlib.crc32(repr(key).encode())])


@dataclass(frozen=True)
class Window:
    """The part [s0, s1] of a camera path, itself a path over clip progress [0, 1]."""

    path: CameraPath
    s0: float
    s1: float

    def cam_from_world(self, s: float) -> np.ndarray:
        return self.path.cam_from_world(self.s0 + s * (self.s1 - self.s0))


def varied_preset(p: Preset, seed: int, n_frames: int) -> Preset:
    """``p`` as a clip of ``n_frames`` frames cut from a longer take: each shot's camera covers a window of its
    path, ``speed`` (1-3, log-uniform per seed) times the share ``n_frames`` / the preset's frames, so the
    motion per frame is 1-3 times the preset's; a fixed lens gets a horizontal field of view of 50-80
    degrees. The name (and so the world drawn per seed) is kept."""
    rng = _rng("camera", p.name, seed)
    speed = float(np.exp(rng.uniform(0.0, np.log(3.0))))
    share = min(1.0, speed * n_frames / p.n_frames)
    s0 = float(rng.uniform(0.0, 1.0 - share))
    fov = float(rng.uniform(50.0, 80.0))
    shots = []
    for s in p.shots:
        cam = s.camera if share >= 1.0 else Window(s.camera, s0, s0 + share)
        lens = s.lens if s.lens.zooms else Lens(fov, fov)
        shots.append(Shot(s.world, cam, lens, s.movers, s.share))  # type: ignore[arg-type]
    return dataclasses.replace(p, shots=tuple(shots))


def _synth_item(name: str, p: Preset, i: int, plan: CorpusPlan, long: bool = False) -> CorpusItem:
    """Item ``i`` of preset ``name``: small (``plan.frames`` x ``plan.sizes``, seed 100 + i, named
    NAME-iii) or long (``plan.long_frames`` x ``plan.long_sizes``, seed 200 + i, named NAME-Liii)."""
    rng = _rng("item-long" if long else "item", name, i)
    frames, sizes = (plan.long_frames, plan.long_sizes) if long else (plan.frames, plan.sizes)
    n = int(rng.choice(frames))
    size = sizes[int(rng.integers(len(sizes)))]
    crf = int(rng.integers(plan.crf_range[0], plan.crf_range[1] + 1)) if rng.random() < plan.lossy_share else 0
    seed = (200 if long else 100) + i
    return CorpusItem(
        f"{name}-{'L' if long else ''}{i:03d}", name, f"{name}/{seed}", "dynamic" if p.dynamic else "static", seed,
        max(n, p.min_frames), (int(size[0]), int(size[1])), crf,
    )  # fmt: skip


def _real_items(plan: CorpusPlan) -> list[CorpusItem]:
    """Up to ``real_variants`` distinct frame subsets per case: windows of ``real_frames`` frames at strides
    of 1, 2 and the one that spans the case, at spread start frames."""
    out = []
    for case, (_, count, dynamic) in REAL_CASES.items():
        kind = "dynamic" if dynamic else "static"
        n = min(plan.real_frames, count)
        strides = list(dict.fromkeys((max(1, (count - 1) // max(1, n - 1)), 2, 1)))
        subsets: list[tuple[int, ...]] = []
        for v in range(plan.real_variants * 3):
            st = strides[v % len(strides)]
            m = min(n, (count - 1) // st + 1)
            span = st * (m - 1) + 1
            start = (5 * v) % (count - span + 1)
            subsets.append(tuple(range(start, start + span, st)))
        subsets = list(dict.fromkeys(s for s in subsets if len(s) >= 2))[: plan.real_variants]
        for v, frames in enumerate(subsets):
            out.append(CorpusItem(f"{case}-v{v}", case, case, kind, -1, len(frames), (0, 0), -1, frames))
    return out


def plan_items(plan: CorpusPlan) -> list[CorpusItem]:
    """The corpus's clips: the real cases, the long clips, then the small ones round-robin over the presets
    (index 0 of every preset, then index 1, ...) so that a partly built corpus covers every source and a
    larger ``per_preset`` only appends."""
    table = corpus_presets()
    names = list(table) if plan.presets is None else list(plan.presets)
    items = _real_items(plan) if plan.real else []

    def use(i: int) -> list[str]:
        return [n for n in names if n not in plan.sparse_presets or i % plan.sparse_every == 0]

    for i in range(plan.long_per_preset):
        items += [_synth_item(n, table[n], i, plan, long=True) for n in use(i)]
    for i in range(plan.per_preset):
        items += [_synth_item(n, table[n], i, plan) for n in use(i)]
    return items
