"""Synthetic scenes with exact ground truth: the project's built-in sample data.

Textured worlds are ray cast with Open3D (:mod:`.render`) along camera paths (:mod:`.trajectories`)
chosen per preset (:mod:`.presets`); :mod:`.writer` puts each clip on disk as an mp4, lossless
frames and a unified-layout ground-truth scene. Entry points::

    render_preset("static-orbit", seed=0, size=(320, 240)) -> SynthClip       # in memory
    synth_clip(out, "zoom", seed=0)                        -> ClipPaths       # one clip on disk
    write_suite(out, seed=0)                               -> list[ClipPaths] # every preset

The names below are imported lazily, so importing a light submodule (e.g. the preset catalogue for
``annotate --help``) does not load Open3D.
"""

from __future__ import annotations

import importlib
from typing import Any

_EXPORTS = {
    "DEFAULT_SIZE": "clip",
    "SYNTH_VERSION": "clip",
    "SynthClip": "clip",
    "render_preset": "clip",
    "PRESETS": "presets",
    "PRESET_NAMES": "presets",
    "Preset": "presets",
    "Verdict": "presets",
    "get_preset": "presets",
    "ClipPaths": "writer",
    "clip_paths": "writer",
    "is_complete": "writer",
    "synth_clip": "writer",
    "write_clip": "writer",
    "write_lists": "writer",
    "write_suite": "writer",
}

__all__ = sorted(_EXPORTS)


def __getattr__(name: str) -> Any:
    if name in _EXPORTS:
        return getattr(importlib.import_module(f"annotate.synth.{_EXPORTS[name]}"), name)
    raise AttributeError(f"module 'annotate.synth' has no attribute {name!r}")
