"""Declared manifest schemas of the built-in stages (common columns are added by ``stage_schema``).

Each stage module imports its schema from ``manifests.schemas.<stage>``, so the manifest format can be
read (and checked) without importing any stage code. Importing this module registers them all.
"""

from __future__ import annotations

from manifests.schemas.ingest import INGEST

__all__ = ["INGEST"]
