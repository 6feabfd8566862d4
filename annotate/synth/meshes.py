"""Textured triangle meshes for the synthetic scenes: quads, boxes and surfaces of revolution.

World frame: right-handed, metres, z up (the ground is z = 0). Every mesh carries per-corner
texture coordinates (see :mod:`annotate.synth.textures` for the (u, v) convention), one texture
name and a colour tint that multiplies the texture.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

RGB = tuple[float, float, float]
WHITE: RGB = (1.0, 1.0, 1.0)


def as_rgb(values: Sequence[float] | np.ndarray) -> RGB:
    """Three floats as an RGB tint tuple."""
    r, g, b = (float(x) for x in values)
    return (r, g, b)


@dataclass(frozen=True, eq=False)
class Mesh:
    """A textured triangle mesh.

    ``vertices``: (V, 3) float64 metres. ``triangles``: (T, 3) int64 vertex indices.
    ``uvs``: (T, 3, 2) float64 texture coordinates of each triangle corner (wrapping).
    """

    vertices: np.ndarray
    triangles: np.ndarray
    uvs: np.ndarray
    texture: str
    tint: RGB = field(default=WHITE)

    def transformed(self, rotation: np.ndarray, translation: np.ndarray) -> Mesh:
        """The mesh moved by x -> R x + t (R (3, 3), t (3,))."""
        v = self.vertices @ np.asarray(rotation, np.float64).T + np.asarray(translation, np.float64)
        return Mesh(v, self.triangles, self.uvs, self.texture, self.tint)


def rot_z(angle_rad: float) -> np.ndarray:
    """(3, 3) rotation about the world z (up) axis, counter-clockwise seen from above."""
    c, s = np.cos(angle_rad), np.sin(angle_rad)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def quad(
    origin: Sequence[float],
    edge_u: Sequence[float],
    edge_v: Sequence[float],
    texture: str,
    tiles: tuple[float, float] = (1.0, 1.0),
    tint: RGB = WHITE,
) -> Mesh:
    """A parallelogram: ``origin`` is the corner at texture (0, 0); ``edge_u`` runs along the texture's
    columns (image right) and ``edge_v`` along its rows (image down), both in metres. ``tiles`` is how
    many times the texture repeats along each edge."""
    o, eu, ev = (np.asarray(x, np.float64) for x in (origin, edge_u, edge_v))
    verts = np.stack([o, o + eu, o + eu + ev, o + ev])
    su, sv = tiles
    corner_uv = np.array([[0.0, 0.0], [su, 0.0], [su, sv], [0.0, sv]])
    tris = np.array([[0, 1, 2], [0, 2, 3]], np.int64)
    return Mesh(verts, tris, corner_uv[tris], texture, tint)


def wall(
    a: Sequence[float], b: Sequence[float], z0: float, z1: float, texture: str, tile_m: float | None, tint: RGB = WHITE
) -> Mesh:
    """A vertical rectangle from ground point a=(x, y) to b=(x, y), spanning heights z0..z1 (metres).
    The texture reads left to right from a to b, upright. ``tile_m``: metres per texture repeat (None:
    the texture is stretched once over the rectangle)."""
    ax, ay = a
    bx, by = b
    length = float(np.hypot(bx - ax, by - ay))
    height = z1 - z0
    tiles = (1.0, 1.0) if tile_m is None else (length / tile_m, height / tile_m)
    return quad((ax, ay, z1), (bx - ax, by - ay, 0.0), (0.0, 0.0, -height), texture, tiles, tint)


def floor(
    x0: float, x1: float, y0: float, y1: float, texture: str, tile_m: float, z: float = 0.0, tint: RGB = WHITE
) -> Mesh:
    """A horizontal rectangle at height z with the texture repeating every ``tile_m`` metres."""
    return quad(
        (x0, y1, z), (x1 - x0, 0.0, 0.0), (0.0, y0 - y1, 0.0), texture, ((x1 - x0) / tile_m, (y1 - y0) / tile_m), tint
    )


def box(
    center: Sequence[float],
    size: Sequence[float],
    texture: str,
    yaw_rad: float = 0.0,
    tile_m: float | None = None,
    tint: RGB = WHITE,
) -> Mesh:
    """An axis-aligned box (then turned by ``yaw_rad`` about z) of ``size`` (sx, sy, sz) metres whose
    bottom face is centred at ``center`` (so a box on the ground has center z = 0). Each side shows the
    texture upright; ``tile_m`` as in :func:`wall`."""
    sx, sy, sz = (float(x) for x in size)
    hx, hy = sx / 2, sy / 2
    corners = [(-hx, -hy), (hx, -hy), (hx, hy), (-hx, hy)]
    parts = [wall(corners[i], corners[(i + 1) % 4], 0.0, sz, texture, tile_m, tint) for i in range(4)]
    top_tiles = (1.0, 1.0) if tile_m is None else (sx / tile_m, sy / tile_m)
    parts.append(quad((-hx, hy, sz), (sx, 0.0, 0.0), (0.0, -sy, 0.0), texture, top_tiles, tint))
    parts.append(quad((-hx, -hy, 0.0), (sx, 0.0, 0.0), (0.0, sy, 0.0), texture, top_tiles, tint))
    return merge_same_material(parts).transformed(rot_z(yaw_rad), np.asarray(center, np.float64))


def revolve(
    profile: np.ndarray, texture: str, segments: int = 32, tiles: tuple[float, float] = (1.0, 1.0), tint: RGB = WHITE
) -> Mesh:
    """Surface of revolution about the z axis. ``profile``: (P, 2) points (radius, z) from top to
    bottom. u follows the angle (``tiles[0]`` repeats per turn), v the arc length along the profile.
    Triangles of zero area (at the poles) are dropped."""
    prof = np.asarray(profile, np.float64)
    theta = np.linspace(0.0, 2 * np.pi, segments + 1)
    r, z = prof[:, 0][:, None], prof[:, 1][:, None]
    verts = np.stack(np.broadcast_arrays(r * np.cos(theta), r * np.sin(theta), z), axis=-1).reshape(-1, 3)
    arc = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(prof, axis=0), axis=1))])
    vcoord = arc / max(arc[-1], 1e-12) * tiles[1]
    ucoord = theta / (2 * np.pi) * tiles[0]
    uv = np.stack(np.broadcast_arrays(ucoord[None, :], vcoord[:, None]), axis=-1).reshape(-1, 2)
    n = segments + 1
    i, j = np.meshgrid(np.arange(len(prof) - 1), np.arange(segments), indexing="ij")
    a, b, c, d = i * n + j, (i + 1) * n + j, (i + 1) * n + j + 1, i * n + j + 1
    tris = np.concatenate([np.stack([a, b, c], -1).reshape(-1, 3), np.stack([a, c, d], -1).reshape(-1, 3)])
    p = verts[tris]
    area = np.linalg.norm(np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]), axis=1)
    tris = tris[area > 1e-12]
    return Mesh(verts, tris, uv[tris], texture, tint)


def cylinder(
    radius: float,
    height: float,
    texture: str,
    segments: int = 32,
    tiles: tuple[float, float] = (1.0, 1.0),
    tint: RGB = WHITE,
) -> Mesh:
    """A closed cylinder standing on z = 0 (caps included), axis z."""
    profile = np.array([[0.0, height], [radius, height], [radius, 0.0], [0.0, 0.0]])
    return revolve(profile, texture, segments, tiles, tint)


def sphere(radius: float, texture: str, rings: int = 16, segments: int = 32, tint: RGB = WHITE) -> Mesh:
    """A UV sphere centred at the origin (latitude/longitude texture mapping)."""
    phi = np.linspace(0.0, np.pi, rings + 1)
    profile = np.stack([radius * np.sin(phi), radius * np.cos(phi)], axis=-1)
    return revolve(profile, texture, segments, (1.0, 1.0), tint)


def capsule(radius: float, height: float, texture: str, rings: int = 6, segments: int = 24, tint: RGB = WHITE) -> Mesh:
    """A capsule standing on z = 0, total height ``height`` (>= 2 radius), axis z: a person stand-in."""
    phi = np.linspace(0.0, np.pi / 2, rings + 1)
    top = np.stack([radius * np.sin(phi), height - radius + radius * np.cos(phi)], -1)
    bottom = np.stack([radius * np.cos(phi), radius - radius * np.sin(phi)], -1)
    return revolve(np.concatenate([top, bottom]), texture, segments, (1.0, 1.0), tint)


def merge_same_material(meshes: Sequence[Mesh]) -> Mesh:
    """Concatenate meshes that share texture and tint (the first mesh's material is kept)."""
    offsets = np.cumsum([0] + [len(m.vertices) for m in meshes[:-1]])
    return Mesh(
        np.concatenate([m.vertices for m in meshes]),
        np.concatenate([m.triangles + o for m, o in zip(meshes, offsets, strict=True)]),
        np.concatenate([m.uvs for m in meshes]),
        meshes[0].texture,
        meshes[0].tint,
    )
