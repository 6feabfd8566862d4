"""Single-channel float32 EXR files (z-depth), through the official OpenEXR bindings.

The OpenCV wheel used here has no EXR codec. We write one float32 channel named ``Y``, which OpenCV
4.x (used by the vggt-omega loader) reads back as a one-channel image.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import OpenEXR


def write_depth_exr(path: str | Path, depth: np.ndarray) -> None:
    """Write an (H, W) float32 z-depth map; 0 means invalid. Not atomic: write into a temp dir."""
    arr = np.ascontiguousarray(depth, dtype=np.float32)
    if arr.ndim != 2:
        raise ValueError(f"depth must be (H, W), got shape {arr.shape}")
    header = {"compression": OpenEXR.ZIP_COMPRESSION, "type": OpenEXR.scanlineimage}
    with OpenEXR.File(header, {"Y": arr}) as f:
        f.write(str(path))


def read_depth_exr(path: str | Path) -> np.ndarray:
    """Read an (H, W) float32 depth map written by :func:`write_depth_exr` (or any 1-channel EXR)."""
    with OpenEXR.File(str(path)) as f:
        channels = f.channels()
        if "Y" in channels:
            data = channels["Y"].pixels
        elif len(channels) == 1:
            data = next(iter(channels.values())).pixels
        else:
            raise ValueError(f"{path}: expected one depth channel, found {sorted(channels)}")
    return np.asarray(data, dtype=np.float32)
