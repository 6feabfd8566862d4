"""Declared manifest schemas of the built-in stages (common columns are added by ``stage_schema``).

Each stage module imports its schema from ``manifests.schemas.<stage>``, so the manifest format can be
read (and checked) without importing any stage code. Importing this module registers them all.
"""

from __future__ import annotations

from manifests.schemas.consistency import CONSISTENCY
from manifests.schemas.export import EXPORT
from manifests.schemas.ingest import INGEST
from manifests.schemas.masks import MASKS
from manifests.schemas.matches import MATCHES
from manifests.schemas.mvs import MVS
from manifests.schemas.prefilter import PREFILTER
from manifests.schemas.quality import QUALITY
from manifests.schemas.sfm import SFM

__all__ = ["CONSISTENCY", "EXPORT", "INGEST", "MASKS", "MATCHES", "MVS", "PREFILTER", "QUALITY", "SFM"]
