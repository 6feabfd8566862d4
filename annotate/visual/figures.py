"""Small figures for the run report: camera paths as inline SVG (top and side views), colour-mapped depth
and valid-mask previews, thumbnails, and PNG files of them.

Cameras are camera-from-world (N, 3, 4), OpenCV axes (x right, y down, z forward); "up" is the cameras'
mean -y axis, so the views do not depend on the world frame SfM happened to pick.
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from classifiers.geometry import camera_centers


def _axes(poses: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(up, a, b): the cameras' mean up vector and two horizontal axes, a along the path's widest spread."""
    up = -poses[:, 1, :3].mean(0)
    up = up / np.linalg.norm(up) if np.linalg.norm(up) > 1e-9 else np.array([0.0, 0.0, 1.0])
    c = camera_centers(poses)
    flat = (c - c.mean(0)) - np.outer((c - c.mean(0)) @ up, up)
    if len(c) > 1 and np.linalg.norm(flat) > 1e-12:
        a = np.linalg.svd(flat, full_matrices=False)[2][0]
    else:
        a = np.cross(up, [1.0, 0, 0]) if abs(up[0]) < 0.9 else np.cross(up, [0, 1.0, 0])
    a = a - (a @ up) * up
    a /= np.linalg.norm(a)
    return up, a, np.cross(up, a)


def trajectory_svg(cam_from_worlds: np.ndarray, view: str = "top", size: int = 220) -> str:
    """The camera centres seen from above (``view="top"``: the plane orthogonal to the mean up vector) or
    from the side (``"side"``: the path's widest horizontal axis against up), with each camera's viewing
    direction as a short tick; first frame green, last red. Both views share one scale per call."""
    poses = np.asarray(cam_from_worlds, dtype=np.float64)
    c = camera_centers(poses)
    up, a, b = _axes(poses)
    h_axis, v_axis = (a, b) if view == "top" else (a, up)
    flip = np.array([1.0, -1.0])  # SVG's y grows downwards
    xy = np.stack([(c - c.mean(0)) @ h_axis, (c - c.mean(0)) @ v_axis], axis=1)
    fwd = np.stack([poses[:, 2, :3] @ h_axis, poses[:, 2, :3] @ v_axis], axis=1)
    span = float(np.abs(xy).max()) or 1.0
    scale = (size / 2 - 14) / span
    p = xy * scale * flip + size / 2
    f = fwd * 10 * flip
    label = "top view" if view == "top" else "side view (up is up)"
    parts = [f'<svg xmlns="http://www.w3.org/2000/svg" width="{size}" height="{size}" class="traj">']
    parts.append(f'<rect width="{size}" height="{size}" fill="#fafafa" stroke="#ccc"/>')
    parts.append(f'<text x="4" y="12" font-size="10" fill="#666">{label}</text>')
    pts = " ".join(f"{x:.1f},{y:.1f}" for x, y in p)
    parts.append(f'<polyline points="{pts}" fill="none" stroke="#36c" stroke-width="1.5"/>')
    for (x, y), (dx, dy) in zip(p, f, strict=True):
        parts.append(f'<line x1="{x:.1f}" y1="{y:.1f}" x2="{x + dx:.1f}" y2="{y + dy:.1f}" stroke="#999"/>')
    for (x, y), colour in ((p[0], "#2a2"), (p[-1], "#c22")):
        parts.append(f'<circle cx="{x:.1f}" cy="{y:.1f}" r="3.5" fill="{colour}"/>')
    parts.append("</svg>")
    return "".join(parts)


def depth_bgr(depth: np.ndarray) -> np.ndarray:
    """(H, W) z-depth as colour-mapped (turbo) inverse depth, invalid pixels black; BGR uint8."""
    ok = np.isfinite(depth) & (depth > 0)
    inv = np.zeros(depth.shape)
    inv[ok] = 1.0 / depth[ok]
    lo, hi = np.percentile(inv[ok], [2, 98]) if ok.any() else (0.0, 1.0)
    norm = np.clip((inv - lo) / max(hi - lo, 1e-12), 0, 1)
    out = cv2.applyColorMap((norm * 255).astype(np.uint8), cv2.COLORMAP_TURBO)
    out[~ok] = 0
    return out


def mask_gray(mask: np.ndarray) -> np.ndarray:
    """(H, W) bool valid mask as uint8, 255 = valid."""
    return np.where(mask, 255, 0).astype(np.uint8)


def thumb(img: np.ndarray, width: int) -> np.ndarray:
    """``img`` shrunk to ``width`` pixels wide (INTER_AREA), never enlarged."""
    h, w = img.shape[:2]
    if w <= width:
        return img
    return cv2.resize(img, (width, max(1, round(h * width / w))), interpolation=cv2.INTER_AREA)


def write_png(path: Path, img: np.ndarray, rgb: bool = False) -> Path:
    """Write a BGR (or, with ``rgb``, RGB) uint8 image, or a grey one, as PNG; OSError when it cannot."""
    out = cv2.cvtColor(img, cv2.COLOR_RGB2BGR) if rgb and img.ndim == 3 else img
    if not cv2.imwrite(str(path), out):
        raise OSError(f"cannot write {path}")
    return path
