"""Whether a clip shows moving things, from the rows of the stages that look for them."""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any


def has_movers(upstream: Mapping[str, Mapping[str, Any]], min_masked: float) -> bool:
    """True when the masks stage masked at least ``min_masked`` (share of pixels) of the clip, or the
    pre-filter called it Dynamic; only stages that took part in the run count (``upstream``: stage name ->
    manifest row, as a stage's ``process`` receives it)."""
    masked = (upstream.get("masks") or {}).get("masked_fraction")
    dynamics = (upstream.get("prefilter") or {}).get("scene_dynamics")
    return bool((masked is not None and masked >= min_masked) or dynamics == "Dynamic")
