"""Ray-cast rendering of a :class:`~annotate.synth.worlds.World` with Open3D's RaycastingScene.

Per pixel we cast the ray through the pixel centre, ``d_cam = K^-1 [u, v, 1]`` (camera frame, OpenCV
axes), rotated into the world. Because ``d_cam`` has unit z, the hit parameter ``t_hit`` (Open3D
measures it in units of the direction's length) *is* the z-depth along the optical axis. Colour is
texture (barycentric interpolation of per-corner UVs, trilinear mip-mapped lookup) times a
view-independent shade: hemispheric ambient + Lambert from one fixed directional light, with cast
shadows. Colour is anti-aliased by supersampling (ss x ss rays, box-filtered) only the pixels on
silhouettes, creases, material and shadow edges; depth and dynamic masks always come from the single
ray through each output pixel centre, so they are exact.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import open3d as o3d

from annotate.synth.meshes import Mesh, merge_same_material
from annotate.synth.textures import TextureBank
from annotate.synth.worlds import World

#: Direction *towards* the light, world frame (z up): high sun from the south-west.
LIGHT_DIR = np.array([-0.35, -0.45, 0.82]) / np.linalg.norm([-0.35, -0.45, 0.82])
SKY_HORIZON = np.array([0.80, 0.85, 0.90], np.float32)
SKY_ZENITH = np.array([0.33, 0.52, 0.83], np.float32)
_INVALID = o3d.t.geometry.RaycastingScene.INVALID_ID


@dataclass(frozen=True, eq=False)
class View:
    """One rendered view. ``image``: (H, W, 3) float32 in [0, 1]. ``depth``: (H, W) float32 z-depth in
    metres, 0 where the ray hits nothing. ``dynamic``: (H, W) bool, True where a mover is hit."""

    image: np.ndarray
    depth: np.ndarray
    dynamic: np.ndarray


def _material_arrays(meshes: list[Mesh], bank: TextureBank) -> tuple[np.ndarray, ...]:
    """Per-triangle texture id (T,), corner UVs (T, 3, 2), tint (T, 3) and texel density (T,) in
    level-0 texels per metre (for mip level selection)."""
    tex, uvs, tint, dens = [], [], [], []
    for m in meshes:
        t = bank.index[m.texture]
        n = len(m.triangles)
        p = m.vertices[m.triangles]
        area_w = 0.5 * np.linalg.norm(np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]), axis=1)
        q = m.uvs * bank.base_size[t]
        e1, e2 = q[:, 1] - q[:, 0], q[:, 2] - q[:, 0]
        area_t = 0.5 * np.abs(e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0])
        tex.append(np.full(n, t, np.int64))
        uvs.append(m.uvs)
        tint.append(np.tile(np.asarray(m.tint, np.float32), (n, 1)))
        dens.append(np.sqrt(area_t / np.maximum(area_w, 1e-12)))
    return np.concatenate(tex), np.concatenate(uvs), np.concatenate(tint), np.concatenate(dens)


class SceneGeometry:
    """A world compiled for rendering: geometry 0 is all static meshes merged, geometry k >= 1 is
    mover k-1. The static part's BVH is reused for every frame when there are no movers."""

    def __init__(self, world: World, bank: TextureBank) -> None:
        self.world = world
        self.bank = bank
        movers = [mv.mesh for mv in world.movers]
        # per-triangle materials, static meshes first, then movers (the order of the geometry ids)
        tex, uv, tint, dens = _material_arrays([*world.static, *movers], bank)
        self.tri_tex = tex
        self.tri_uv = uv.astype(np.float32)
        self.tri_tint = tint
        self.tri_density = dens.astype(np.float32)
        self._static = merge_same_material(world.static)  # geometry only: materials live in the arrays above
        counts = np.array([len(self._static.triangles), *[len(m.triangles) for m in movers]])
        self.geom_offset = np.concatenate([[0], np.cumsum(counts)[:-1]]).astype(np.int64)
        self.geom_dynamic = np.arange(len(counts)) > 0
        sizes = [len(m.triangles) for m in [*world.static, *movers]]
        self.tri_mesh = np.repeat(np.arange(len(sizes)), sizes)  # (T,) mesh index of each triangle
        self._cached: o3d.t.geometry.RaycastingScene | None = None

    def raycaster(self, t: float) -> o3d.t.geometry.RaycastingScene:
        """The Open3D scene with movers placed at time ``t`` seconds."""
        if not self.world.movers and self._cached is not None:
            return self._cached
        scene = o3d.t.geometry.RaycastingScene()
        for mesh in [self._static, *[mv.mesh_at(t) for mv in self.world.movers]]:
            scene.add_triangles(
                o3d.core.Tensor(mesh.vertices.astype(np.float32)), o3d.core.Tensor(mesh.triangles.astype(np.uint32))
            )
        if not self.world.movers:
            self._cached = scene
        return scene


def rays_through(
    k: np.ndarray, cam_from_world: np.ndarray, u: np.ndarray, v: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """World rays through image points (u, v) (any equal shapes S, pixels, pixel centres at integers).

    Returns (rays (*S, 6) float32 [origin, direction] with direction = R^T K^-1 [u, v, 1];
    dz (*S,) float64, the camera-frame z of each direction, so that z-depth = t_hit * dz)."""
    pix = np.stack([u, v, np.ones_like(u)], axis=-1).astype(np.float64)
    d_cam = pix @ np.linalg.inv(k).T
    r, t = cam_from_world[:, :3], cam_from_world[:, 3]
    d_world = d_cam @ r  # R^T d for row vectors
    origin = np.broadcast_to(-r.T @ t, d_world.shape)
    return np.concatenate([origin, d_world], axis=-1).astype(np.float32), d_cam[..., 2]


def camera_rays(k: np.ndarray, cam_from_world: np.ndarray, width: int, height: int) -> tuple[np.ndarray, np.ndarray]:
    """Rays through every pixel centre: (H, W, 6) float32 and dz (H, W), see :func:`rays_through`."""
    vv, uu = np.mgrid[0:height, 0:width].astype(np.float64)
    return rays_through(k, cam_from_world, uu, vv)


def edge_pixels(key: np.ndarray, depth: np.ndarray, normals: np.ndarray, light: np.ndarray) -> np.ndarray:
    """(H, W) bool: pixels whose 4-neighbourhood crosses a silhouette, a material, a crease, a depth
    jump or a shadow edge, i.e. where one sample per pixel would alias. ``key``: (H, W) int material
    id (-1 = sky); ``depth`` (H, W); ``normals`` (H, W, 3); ``light`` (H, W) direct-light factor."""
    edge = np.zeros(key.shape, bool)
    for axis in (0, 1):
        a = [slice(None)] * 2
        b = [slice(None)] * 2
        a[axis], b[axis] = slice(1, None), slice(None, -1)
        ta, tb = tuple(a), tuple(b)
        d1, d2 = depth[ta], depth[tb]
        jump = (
            (key[ta] != key[tb])
            | (np.abs(d1 - d2) > 0.02 * np.minimum(d1, d2))
            | (np.einsum("ijk,ijk->ij", normals[ta], normals[tb]) < 0.995)
            | (np.abs(light[ta] - light[tb]) > 0.1)
        )
        edge[ta] |= jump
        edge[tb] |= jump
    return edge


def _sky(dirs: np.ndarray) -> np.ndarray:
    """(M, 3) world directions -> (M, 3) sky colours (a vertical gradient; view-consistent)."""
    elev = dirs[:, 2] / np.linalg.norm(dirs, axis=1)
    a = np.sqrt(np.clip(elev, 0.0, 1.0)).astype(np.float32)[:, None]
    return SKY_HORIZON * (1 - a) + SKY_ZENITH * a


def _shade(
    geom: SceneGeometry, scene, rays: np.ndarray, hit: dict, focal: float, shadows: bool
) -> tuple[np.ndarray, ...]:
    """Shade flat rays (M, 6) from their cast_rays result (numpy arrays). ``focal``: pixels per unit
    tangent, sets the mip level. Returns colour (M, 3) float32, camera-facing normal (M, 3) and the
    direct-light factor (M,) (0 in shadow and for sky)."""
    t_all = hit["t_hit"]
    ok = np.isfinite(t_all)
    out = np.empty((len(rays), 3), np.float32)
    out[~ok] = _sky(rays[~ok, 3:])
    idx = np.flatnonzero(ok)
    t_hit = np.take(t_all, idx)
    tri = np.take(geom.geom_offset, np.take(hit["geometry_ids"], idx).astype(np.int64))
    tri += np.take(hit["primitive_ids"], idx)
    b = np.take(hit["primitive_uvs"], idx, axis=0)
    corner = np.take(geom.tri_uv, tri, axis=0)  # (M, 3, 2)
    uv = corner[:, 0] + b[:, :1] * (corner[:, 1] - corner[:, 0]) + b[:, 1:] * (corner[:, 2] - corner[:, 0])
    d = np.take(rays, idx, axis=0)
    o, d = d[:, :3], d[:, 3:]
    n = np.take(hit["primitive_normals"], idx, axis=0)
    dn = np.einsum("ij,ij->i", d, n)
    n[dn > 0] *= -1.0  # two-sided: shade the side facing the camera
    dlen = np.sqrt(np.einsum("ij,ij->i", d, d))
    cos_view = np.abs(dn) / dlen
    # footprint of one sample on the surface, in level-0 texels -> mip level
    dist = t_hit * dlen
    footprint = np.take(geom.tri_density, tri) * (dist / (focal * dlen)) / np.sqrt(np.maximum(cos_view, 0.05))
    lod = np.log2(np.maximum(footprint, 1.0))
    albedo = geom.bank.sample(np.take(geom.tri_tex, tri), uv, lod)
    albedo *= np.take(geom.tri_tint, tri, axis=0)
    lambert = np.maximum(n @ LIGHT_DIR.astype(np.float32), 0.0)
    if shadows and lambert.any():
        lit = np.flatnonzero(lambert > 0)
        p = o[lit] + d[lit] * t_hit[lit, None] + n[lit] * (1e-3 + 1e-4 * dist[lit, None])
        sray = np.concatenate([p, np.broadcast_to(LIGHT_DIR, p.shape)], axis=1).astype(np.float32)
        occluded = scene.test_occlusions(o3d.core.Tensor(sray)).numpy()
        lambert[lit[occluded]] = 0.0
    shade = 0.32 + 0.13 * (0.5 + 0.5 * n[:, 2]) + 0.62 * lambert
    out[idx] = np.minimum(albedo * shade[:, None], 1.0)
    normals = np.zeros((len(rays), 3), np.float32)
    normals[idx] = n
    light = np.zeros(len(rays), np.float32)
    light[idx] = lambert
    return out, normals, light


def _cast(scene, rays: np.ndarray) -> dict:
    res = scene.cast_rays(o3d.core.Tensor(np.ascontiguousarray(rays.reshape(-1, 6))))
    return {key: val.numpy() for key, val in res.items()}


def render_view(
    geom: SceneGeometry,
    t: float,
    k: np.ndarray,
    cam_from_world: np.ndarray,
    width: int,
    height: int,
    supersample: int = 2,
    shadows: bool = True,
) -> View:
    """Render the world at time ``t`` seconds from a camera with intrinsics ``k`` (3, 3, pixels) and
    ``cam_from_world`` (3, 4, OpenCV axes) at (width, height) pixels."""
    scene = geom.raycaster(t)
    focal = float(np.sqrt(k[0, 0] * k[1, 1]))
    rays, dz = camera_rays(k, cam_from_world, width, height)
    hit = _cast(scene, rays)
    t_hit = hit["t_hit"].reshape(height, width)
    valid = np.isfinite(t_hit)
    depth = np.where(valid, t_hit * dz, 0.0).astype(np.float32)
    gid = np.where(valid, hit["geometry_ids"].reshape(height, width), 0).astype(np.int64)
    dynamic = valid & geom.geom_dynamic[gid]
    col, normals, light = _shade(geom, scene, rays.reshape(-1, 6), hit, focal, shadows)
    image = col.reshape(height, width, 3)
    if supersample > 1:
        # Anti-alias only where one sample per pixel aliases; textures are already mip-filtered.
        tri = geom.geom_offset[gid] + np.where(valid, hit["primitive_ids"].reshape(height, width), 0)
        key = np.where(valid, geom.tri_mesh[tri], -1)
        edge = edge_pixels(key, depth, normals.reshape(height, width, 3), light.reshape(height, width))
        ys, xs = np.nonzero(edge)
        if len(ys):
            offs = (np.arange(supersample) + 0.5) / supersample - 0.5
            ou, ov = (g.reshape(-1) for g in np.meshgrid(offs, offs))
            sub, _ = rays_through(k, cam_from_world, xs[:, None] + ou, ys[:, None] + ov)
            sub = sub.reshape(-1, 6)
            sub_col = _shade(geom, scene, sub, _cast(scene, sub), focal, shadows)[0]
            image[ys, xs] = sub_col.reshape(len(ys), -1, 3).mean(axis=1)
    return View(image.astype(np.float32), depth, dynamic)
