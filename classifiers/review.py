"""A static HTML page for labelling clips by eye: per clip frame thumbnails, a top view of the camera
path (inline SVG), colour-mapped depth and valid-mask previews, the feature table and the verdict, with
good / bad buttons that fill a ``clip_id,label`` CSV box to copy out.

Images are small PNGs in a folder beside the page, referenced by relative paths.
"""

from __future__ import annotations

import html
import math
import shutil
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np

from classifiers.geometry import camera_centers

__all__ = ["ReviewClip", "render_review", "trajectory_svg"]


@dataclass
class ReviewClip:
    """What the page shows for one clip. ``images``: RGB uint8 (H, W, 3) frames (a few are shown);
    ``cam_from_worlds`` (N, 3, 4) OpenCV; ``depths`` (N, H, W) z-depth, 0 = invalid; ``masks`` (N, H, W)
    bool valid; ``features`` {name: value or None}."""

    clip_id: str
    source: str
    cam_from_worlds: np.ndarray
    images: Sequence[np.ndarray] = ()
    depths: np.ndarray | None = None
    masks: np.ndarray | None = None
    features: Mapping[str, float | None] = field(default_factory=dict)
    status: str = ""
    score: float | None = None
    reason: str | None = None


def trajectory_svg(cam_from_worlds: np.ndarray, size: int = 220) -> str:
    """Top view of the camera centres: projected on the plane orthogonal to the cameras' mean up vector,
    with each camera's viewing direction as a short tick; first frame green, last red."""
    poses = np.asarray(cam_from_worlds, dtype=np.float64)
    c = camera_centers(poses)
    up = -poses[:, 1, :3].mean(0)
    up = up / np.linalg.norm(up) if np.linalg.norm(up) > 1e-9 else np.array([0.0, 0.0, 1.0])
    a = np.cross(up, [1.0, 0, 0]) if abs(up[0]) < 0.9 else np.cross(up, [0, 1.0, 0])
    a /= np.linalg.norm(a)
    b = np.cross(up, a)
    xy = np.stack([(c - c.mean(0)) @ a, (c - c.mean(0)) @ b], axis=1)
    fwd = np.stack([poses[:, 2, :3] @ a, poses[:, 2, :3] @ b], axis=1)
    span = float(np.abs(xy).max()) or 1.0
    scale = (size / 2 - 14) / span
    p = xy * scale * np.array([1, -1]) + size / 2
    f = fwd * 10 * np.array([1, -1])
    parts = [f'<svg xmlns="http://www.w3.org/2000/svg" width="{size}" height="{size}" class="traj">']
    parts.append(f'<rect width="{size}" height="{size}" fill="#fafafa" stroke="#ccc"/>')
    pts = " ".join(f"{x:.1f},{y:.1f}" for x, y in p)
    parts.append(f'<polyline points="{pts}" fill="none" stroke="#36c" stroke-width="1.5"/>')
    for (x, y), (dx, dy) in zip(p, f, strict=True):
        parts.append(f'<line x1="{x:.1f}" y1="{y:.1f}" x2="{x + dx:.1f}" y2="{y + dy:.1f}" stroke="#999"/>')
    for (x, y), colour in ((p[0], "#2a2"), (p[-1], "#c22")):
        parts.append(f'<circle cx="{x:.1f}" cy="{y:.1f}" r="3.5" fill="{colour}"/>')
    parts.append("</svg>")
    return "".join(parts)


def _depth_png(depth: np.ndarray) -> np.ndarray:
    """Colour-mapped (turbo) inverse depth, invalid pixels black; BGR uint8."""
    ok = np.isfinite(depth) & (depth > 0)
    inv = np.zeros(depth.shape)
    inv[ok] = 1.0 / depth[ok]
    lo, hi = np.percentile(inv[ok], [2, 98]) if ok.any() else (0.0, 1.0)
    norm = np.clip((inv - lo) / max(hi - lo, 1e-12), 0, 1)
    out = cv2.applyColorMap((norm * 255).astype(np.uint8), cv2.COLORMAP_TURBO)
    out[~ok] = 0
    return out


def _thumb(img: np.ndarray, width: int) -> np.ndarray:
    h, w = img.shape[:2]
    if w <= width:
        return img
    return cv2.resize(img, (width, max(1, round(h * width / w))), interpolation=cv2.INTER_AREA)


def _fmt(v: float | None) -> str:
    if v is None or (isinstance(v, float) and math.isnan(v)):
        return "—"
    return f"{v:.4g}"


_HEAD = """<!DOCTYPE html>
<html lang="en"><head><meta charset="utf-8"><title>clip review</title>
<style>body{font-family:sans-serif;margin:1em}section{border-top:2px solid #888;padding:.5em 0}
img{margin:2px;border:1px solid #ccc}table{border-collapse:collapse;font-size:12px}
td{padding:1px 6px;border-bottom:1px solid #eee}.row{display:flex;gap:1em;align-items:flex-start}
.rejected{color:#b00}.ok{color:#070}textarea{width:40em;height:8em}</style></head><body>
<h1>Clip review</h1><p>Label each clip; the box at the end collects <code>clip_id,label</code> lines.</p>
"""
_TAIL = """<h2>Labels</h2><textarea id="labels" readonly>clip_id,label</textarea>
<script>
function setLabel(){const rows=["clip_id,label"];
document.querySelectorAll("input[type=radio]:checked").forEach(r=>rows.push(r.name+","+r.value));
document.getElementById("labels").value=rows.join("\\n");}
document.querySelectorAll("input[type=radio]").forEach(r=>r.addEventListener("change",setLabel));
</script></body></html>
"""


def render_review(clips: Sequence[ReviewClip], out_html: str | Path, n_thumbs: int = 6, width: int = 160) -> Path:
    """Write the page and its ``<stem>_files/`` image folder (replaced if present); returns the page."""
    out = Path(out_html)
    files = out.parent / f"{out.stem}_files"
    shutil.rmtree(files, ignore_errors=True)
    files.mkdir(parents=True)
    body = [_HEAD]
    for ci, clip in enumerate(clips):
        cid = html.escape(clip.clip_id)
        cls = "ok" if clip.status == "ok" else "rejected"
        body.append(f'<section id="c{ci}"><h2>{cid[:12]} <small>{html.escape(clip.source)}</small></h2>')
        verdict = f"{clip.status} · score {_fmt(clip.score)}"
        if clip.reason:
            verdict += f" · {clip.reason}"
        body.append(f'<p class="{cls}">{html.escape(verdict)}</p>')
        body.append(
            f'<p><label><input type="radio" name="{cid}" value="1"> good</label> '
            f'<label><input type="radio" name="{cid}" value="0"> bad</label></p>'
        )
        n = len(clip.images)
        pick = sorted(set(np.linspace(0, n - 1, min(n, n_thumbs)).round().astype(int).tolist())) if n else []
        imgs = []
        for i in pick:
            name = f"c{ci}_f{i:05d}.png"
            cv2.imwrite(str(files / name), cv2.cvtColor(_thumb(np.asarray(clip.images[i]), width), cv2.COLOR_RGB2BGR))
            imgs.append(f'<img src="{files.name}/{name}" alt="frame {i}">')
        body.append(f"<div>{''.join(imgs)}</div>")
        previews = [trajectory_svg(clip.cam_from_worlds)]
        mid = len(clip.cam_from_worlds) // 2
        if clip.depths is not None:
            cv2.imwrite(str(files / f"c{ci}_depth.png"), _thumb(_depth_png(clip.depths[mid]), width))
            previews.append(f'<img src="{files.name}/c{ci}_depth.png" alt="depth, frame {mid}">')
        if clip.masks is not None:
            mask = np.where(clip.masks[mid], 255, 0).astype(np.uint8)
            cv2.imwrite(str(files / f"c{ci}_mask.png"), _thumb(mask, width))
            previews.append(f'<img src="{files.name}/c{ci}_mask.png" alt="valid mask, frame {mid}">')
        rows = "".join(f"<tr><td>{html.escape(k)}</td><td>{_fmt(v)}</td></tr>" for k, v in clip.features.items())
        body.append(f'<div class="row">{"".join(previews)}<table>{rows}</table></div></section>')
    body.append(_TAIL)
    out.write_text("\n".join(body), encoding="utf-8")
    return out
