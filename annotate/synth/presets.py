"""The catalogue of synthetic clips: one frozen :class:`Preset` per case the pipeline must handle.

A preset is one or more :class:`Shot` (a world layout from :mod:`annotate.synth.worlds`, a camera
path and lens from :mod:`annotate.synth.trajectories`, a number of movers), plus optional effects
(motion blur, a burned-in overlay, an exposure ramp, a near occluder, cross-fades between shots;
:mod:`annotate.synth.effects`) and the verdict we expect the prefilter stage to give.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from enum import StrEnum

from annotate.synth.effects import Exposure, Occluder
from annotate.synth.trajectories import CameraPath, Lens, Orbit, Sweep
from annotate.synth.worlds import WORLDS


class Verdict(StrEnum):
    """Prefilter classification we expect for a clip (the prefilter manifest's values)."""

    ACCEPT = "ACCEPT"
    REJECT_SOFT = "REJECT_SOFT"
    REJECT_HARD = "REJECT_HARD"


@dataclass(frozen=True)
class Shot:
    """One continuous shot: ``world`` (a key of ``WORLDS``), camera path and lens over the shot,
    ``movers`` people walking independently, and ``share`` of the clip's frames."""

    world: str
    camera: CameraPath
    lens: Lens = field(default_factory=Lens)
    movers: int = 0
    share: float = 1.0

    def __post_init__(self) -> None:
        if self.world not in WORLDS:
            raise ValueError(f"unknown world {self.world!r}; known: {', '.join(WORLDS)}")


@dataclass(frozen=True)
class Blur:
    """Motion blur: each frame is the mean of ``subframes`` (odd) renders spread over ``shutter``
    (fraction of the frame interval) centred on the frame time; GT is the centre sub-frame."""

    subframes: int = 7
    shutter: float = 1.0

    def __post_init__(self) -> None:
        if self.subframes < 1 or self.subframes % 2 == 0:
            raise ValueError("Blur.subframes must be odd and >= 1 (the centre sub-frame is the GT)")


@dataclass(frozen=True)
class Overlay:
    """A static logo burned into every frame: a filled box with text in the top-left corner. Sizes
    are fractions of the image width/height; the box in pixels is recorded in meta.json."""

    text: str = "SYNTH TV"
    width_frac: float = 0.34
    height_frac: float = 0.13
    margin_frac: float = 0.03
    box_rgb: tuple[int, int, int] = (200, 30, 40)
    text_rgb: tuple[int, int, int] = (255, 255, 255)


@dataclass(frozen=True)
class Preset:
    """A named synthetic clip recipe. ``n_frames`` and ``fps`` are defaults (the CLI can change
    the frame count); ``verdict``/``reason`` are what the prefilter should say about it. ``dissolve``:
    frames of the cross-fade centred on each shot boundary (0: hard cuts)."""

    name: str
    description: str
    verdict: Verdict
    reason: str
    shots: tuple[Shot, ...]
    n_frames: int = 32
    fps: float = 15.0
    blur: Blur | None = None
    overlay: Overlay | None = None
    exposure: Exposure | None = None
    occluder: Occluder | None = None
    dissolve: int = 0
    notes: tuple[str, ...] = ()

    def __post_init__(self) -> None:
        if abs(sum(s.share for s in self.shots) - 1.0) > 1e-9:
            raise ValueError(f"{self.name}: shot shares must sum to 1")

    @property
    def dynamic(self) -> bool:
        return any(s.movers > 0 for s in self.shots)

    @property
    def min_frames(self) -> int:
        return 2 * len(self.shots)

    def shot_lengths(self, n_frames: int) -> list[int]:
        """Frames per shot for a clip of ``n_frames`` (each shot gets at least 2)."""
        if n_frames < self.min_frames:
            raise ValueError(f"{self.name} needs at least {self.min_frames} frames, got {n_frames}")
        counts = [max(2, round(n_frames * s.share)) for s in self.shots]
        counts[-1] = n_frames - sum(counts[:-1])
        return counts


_ORBIT = Orbit()
_PLAZA_MOVERS = 6

PRESETS: dict[str, Preset] = {
    p.name: p
    for p in (
        Preset(
            "static-orbit",
            "camera orbits 120 deg around an object-rich room",
            Verdict.ACCEPT,
            "static scene, good parallax",
            (Shot("room", _ORBIT),),
            n_frames=36,
        ),
        Preset(
            "static-forward",
            "camera walks forward down a street canyon",
            Verdict.ACCEPT,
            "static scene, forward motion",
            (Shot("street", Sweep((0.0, -5.0, 1.6), (0.4, 5.0, 1.7), -4.0, 5.0, -4.0, -2.0)),),
            n_frames=36,
        ),
        Preset(
            "static-wide",
            "8 frames on a 160 deg orbit: wide baseline",
            Verdict.ACCEPT,
            "static scene, wide baseline",
            (Shot("room", Orbit(radius=4.8, start_deg=-160.0, arc_deg=160.0)),),
            n_frames=8,
            fps=10.0,
        ),
        Preset(
            "rotation-only",
            "camera pans 100 deg about a fixed centre: no parallax",
            Verdict.REJECT_SOFT,
            "rotation only: no translation, depth unobservable",
            (Shot("room", Sweep((0.5, -4.5, 1.6), (0.5, -4.5, 1.6), -50.0, 50.0, -10.0, -2.0)),),
            n_frames=30,
        ),
        Preset(
            "zoom",
            "fixed camera zooming in (horizontal FoV 70 -> 30 deg)",
            Verdict.ACCEPT,
            "static scene; zoom: field of view changes, per-frame intrinsics",
            (Shot("room", Sweep((0.0, -4.8, 1.6), (0.0, -4.8, 1.6), 5.0, 5.0, -8.0, -8.0), Lens(70.0, 30.0)),),
            n_frames=30,
            notes=("zoom",),
        ),
        Preset(
            "dynamic-people",
            "people walk independently while the camera translates",
            Verdict.ACCEPT,
            "dynamic scene with camera translation",
            (Shot("plaza", Sweep((-2.5, -6.5, 1.6), (2.5, -5.5, 1.6), 12.0, -12.0, -7.0, -7.0), movers=_PLAZA_MOVERS),),
            n_frames=36,
        ),
        Preset(
            "static-camera-dynamic",
            "fixed camera watching people walk",
            Verdict.REJECT_SOFT,
            "static camera: no parallax, only object motion",
            (Shot("plaza", Sweep((0.0, -6.5, 1.7), (0.0, -6.5, 1.7), 0.0, 0.0, -9.0, -9.0), movers=_PLAZA_MOVERS),),
            n_frames=30,
        ),
        Preset(
            "shot-cut",
            "an orbit in a room, then a hard cut to a street walk",
            Verdict.REJECT_HARD,
            "shot cut: two unrelated scenes in one clip",
            (
                Shot("room", Orbit(arc_deg=60.0), share=0.5),
                Shot("street", Sweep((0.0, -4.0, 1.6), (0.0, 3.0, 1.6), 3.0, -3.0, -3.0, -3.0), share=0.5),
            ),
            n_frames=36,
        ),
        Preset(
            "dissolve",
            "an orbit in a room, then a 10-frame cross-fade to a street walk",
            Verdict.REJECT_HARD,
            "dissolve: a gradual transition between two shots",
            (
                Shot("room", Orbit(arc_deg=60.0), share=0.5),
                Shot("street", Sweep((0.0, -4.0, 1.6), (0.0, 3.0, 1.6), 3.0, -3.0, -3.0, -3.0), share=0.5),
            ),
            n_frames=36,
            dissolve=10,
        ),
        Preset(
            "fast-pan",
            "hand-held pan of 10 deg per frame about a fixed centre, light motion blur, exposure drifting",
            Verdict.REJECT_SOFT,
            "fast rotation without translation: continuous, no cut, depth unobservable",
            (Shot("room", Sweep((0.5, -4.5, 1.6), (0.5, -4.5, 1.6), -115.0, 115.0, -10.0, -4.0)),),
            n_frames=24,
            blur=Blur(3, 0.04),
            exposure=Exposure(0.7, 1.3),
        ),
        Preset(
            "occluder",
            "room orbit while a near out-of-focus object sweeps across the lens",
            Verdict.REJECT_HARD,
            "physical obstruction: a near object covers much of the lens in some frames",
            (Shot("room", Orbit(start_deg=-70.0)),),
            n_frames=30,
            occluder=Occluder(start=11, frames=3, mottle=0.6, edge=0.03),
        ),
        Preset(
            "motion-blur",
            "fast 120 deg pan with strong motion blur (7 sub-frames, full shutter)",
            Verdict.REJECT_HARD,
            "severe motion blur",
            (Shot("room", Sweep((0.0, -4.0, 1.6), (0.8, -3.0, 1.6), -60.0, 60.0, -6.0, -6.0)),),
            n_frames=24,
            blur=Blur(7, 1.0),
        ),
        Preset(
            "overlay",
            "room orbit with a static logo burned into every frame",
            Verdict.REJECT_HARD,
            "burned-in overlay (logo/text)",
            (Shot("room", Orbit(start_deg=-60.0)),),
            n_frames=30,
            overlay=Overlay(),
        ),
        Preset(
            "textureless",
            "orbit in a room of flat uniform-coloured surfaces",
            Verdict.REJECT_SOFT,
            "textureless surfaces: too few features",
            (Shot("flat_room", _ORBIT),),
            n_frames=30,
        ),
        Preset(
            "repetitive",
            "sideways walk past one exactly periodic pattern on every surface",
            Verdict.REJECT_SOFT,
            "repetitive texture: ambiguous matches",
            (Shot("repeat_hall", Sweep((-3.0, -4.0, 1.6), (3.0, -4.0, 1.6), 0.0, 0.0, -10.0, -10.0)),),
            n_frames=30,
        ),
    )
}

#: Preset names in suite order.
PRESET_NAMES: tuple[str, ...] = tuple(PRESETS)


def get_preset(name: str) -> Preset:
    """The preset called ``name``; KeyError naming the known presets otherwise."""
    try:
        return PRESETS[name]
    except KeyError:
        raise KeyError(f"unknown preset {name!r}; known: {', '.join(PRESET_NAMES)}") from None
