"""Provenance of an artifact folder: ``settings.json``, written into the folder with its artifacts.

It holds what the folder's config hash covers (``stage``, ``version``, ``config``, ``upstream``: the config
hashes of the stages it used, and ``identity`` when the stage has one), so that
``stable_hash({k: settings[k] for k in HASHED_KEYS if k in settings})`` is the hash in the folder's name;
and beside it the upstream artifact folders it read and the versions of Python, annotate and the packages
it depends on. Nothing in it varies between two runs of the same work on one installation.
"""

from __future__ import annotations

import functools
import importlib.metadata
import json
import platform
import re
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from stages.base import Stage, stable_hash

SETTINGS_FILE = "settings.json"

#: The keys of settings.json that the config hash covers.
HASHED_KEYS = ("stage", "version", "config", "upstream", "identity")


def hash_payload(stage: Stage, upstream_hashes: Mapping[str, str]) -> dict[str, Any]:
    """What a stage's config hash covers: its name, version, config, :meth:`~stages.base.Stage.identity`
    (only when there is one, so that stages without it keep their hashes) and the hashes of the stages it
    uses."""
    payload: dict[str, Any] = {
        "stage": stage.name,
        "version": stage.version,
        "config": stage.config.to_dict(),
        "upstream": dict(upstream_hashes),
    }
    identity = stage.identity()
    if identity:
        payload["identity"] = dict(identity)
    return payload


def settings_hash(settings: Mapping[str, Any]) -> str:
    """The config hash a settings.json (or a :func:`hash_payload`) stands for."""
    return stable_hash({k: settings[k] for k in HASHED_KEYS if k in settings})


@functools.cache
def package_versions() -> dict[str, str]:
    """Python's, annotate's and every installed runtime dependency's version, by name (sorted)."""
    versions = {"python": platform.python_version()}
    try:
        versions["annotate"] = importlib.metadata.version("annotate")
        requirements = importlib.metadata.requires("annotate") or []
    except importlib.metadata.PackageNotFoundError:  # run from a source tree that is not installed
        requirements = []
    for req in requirements:
        spec, _, marker = req.partition(";")
        if "dev" in marker:  # test and lint tools make no artifacts
            continue
        name = re.match(r"[A-Za-z0-9._-]+", spec.strip())
        if name is None:
            continue
        try:
            versions[name.group(0)] = importlib.metadata.version(name.group(0))
        except importlib.metadata.PackageNotFoundError:
            continue  # an optional dependency that is not installed
    return dict(sorted(versions.items()))


def settings_record(
    payload: Mapping[str, Any],
    config_hash: str,
    clip_id: str,
    source: str,
    upstream_rows: Mapping[str, Mapping[str, Any]],
) -> dict[str, Any]:
    """The content of settings.json. ``payload``: :func:`hash_payload` of the stage; ``upstream_rows``:
    the manifest rows the stage was given, by stage (their ``artifact_dir`` is recorded)."""
    return {
        **payload,
        "config_hash": config_hash,
        "clip_id": clip_id,
        "source": source,
        "upstream_artifacts": {name: row.get("artifact_dir") for name, row in upstream_rows.items()},
        "packages": package_versions(),
    }


def write_settings(folder: Path, record: Mapping[str, Any]) -> Path:
    path = Path(folder) / SETTINGS_FILE
    path.write_text(json.dumps(record, indent=1, allow_nan=False) + "\n")
    return path


def read_settings(folder: Path) -> dict[str, Any]:
    return json.loads((Path(folder) / SETTINGS_FILE).read_text())
