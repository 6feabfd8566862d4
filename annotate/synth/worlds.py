"""Scene layouts: an object-rich room, a street canyon, a plaza with people, and the degenerate
variants (textureless room, repetitive hall). World frame: metres, z up, ground at z = 0.

Each builder takes a seeded generator (object placement and texture choice depend on it) and the
number of movers, and returns a :class:`World`. Camera paths in :mod:`annotate.synth.presets` are
written against these layouts (the room is centred at the origin; the street runs along +y).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from annotate.synth.meshes import RGB, Mesh, as_rgb, box, cylinder, floor, sphere, wall
from annotate.synth.movers import Mover, random_people
from annotate.synth.textures import PHOTOS_GREY, PHOTOS_RGB

FACADES = (*PHOTOS_RGB, "brick", "bricks", "gravel", "camera", "moon", "text", "page", "noise", "stripes")
OBJECTS = (*PHOTOS_RGB, "brick", "grass", "coins", "camera", "checker", "noise", "stripes")
GROUNDS = ("gravel", "grass", "brick", "noise")


@dataclass(frozen=True, eq=False)
class World:
    """Static meshes plus movers; ``kind`` names the builder. ``periodic``: the textures repeat on an
    exact lattice by design (left as they are by :func:`distinct_surfaces`)."""

    kind: str
    static: list[Mesh]
    movers: list[Mover] = field(default_factory=list)
    periodic: bool = False


def _tint(rng: np.random.Generator, texture: str) -> RGB:
    """Grey photos get a random colour; colour photos stay close to their own colours."""
    lo = 0.45 if texture in PHOTOS_GREY else 0.85
    return as_rgb(rng.uniform(lo, 1.0, 3))


def _pick(rng: np.random.Generator, names: tuple[str, ...]) -> str:
    return str(rng.choice(names))


def _panels(
    rng: np.random.Generator, a: np.ndarray, b: np.ndarray, n: int, z1: float, names: tuple[str, ...]
) -> list[Mesh]:
    """A wall from ground point a to b split into n panels of different textures."""
    out = []
    for i in range(n):
        p, q = a + (b - a) * i / n, a + (b - a) * (i + 1) / n
        tex = _pick(rng, names)
        tile = None if tex in PHOTOS_RGB else 1.5
        out.append(wall(tuple(p), tuple(q), 0.0, z1, tex, tile, _tint(rng, tex)))
    return out


def _clutter(rng: np.random.Generator, n: int, radius: float, names: tuple[str, ...] = OBJECTS) -> list[Mesh]:
    """n random boxes, cylinders and spheres within ``radius`` metres of the origin, on the ground."""
    meshes: list[Mesh] = []
    for i in range(n):
        ang, rad = rng.uniform(0, 2 * np.pi), radius * np.sqrt(rng.uniform(0.05, 1.0))
        x, y = rad * np.cos(ang), rad * np.sin(ang)
        tex = _pick(rng, names)
        tint = _tint(rng, tex)
        kind = i % 3
        if kind == 0:
            size = rng.uniform([0.4, 0.4, 0.3], [1.2, 1.2, 1.4])
            meshes.append(box((x, y, 0.0), size, tex, float(rng.uniform(0, np.pi)), tint=tint))
            if rng.random() < 0.4:  # a second box stacked on top
                tex2 = _pick(rng, names)
                top = size * rng.uniform(0.4, 0.8, 3)
                meshes.append(box((x, y, size[2]), top, tex2, float(rng.uniform(0, np.pi)), tint=_tint(rng, tex2)))
        elif kind == 1:
            r, h = rng.uniform(0.15, 0.45), rng.uniform(0.5, 1.8)
            meshes.append(
                cylinder(r, h, tex, tiles=(2.0, 1.0), tint=tint).transformed(np.eye(3), np.array([x, y, 0.0]))
            )
        else:
            r = rng.uniform(0.2, 0.55)
            z = r + (rng.uniform(0.0, 0.8) if rng.random() < 0.3 else 0.0)
            meshes.append(sphere(r, tex, tint=tint).transformed(np.eye(3), np.array([x, y, z])))
    return meshes


def room(rng: np.random.Generator, n_movers: int = 0) -> World:
    """A 14 x 14 m open-topped room with panelled photo walls (4 m high) and ~12 objects within
    3 m of the centre. The sky above is the only place without depth."""
    g = _pick(rng, GROUNDS)
    static = [floor(-7, 7, -7, 7, g, 1.5, tint=_tint(rng, g))]
    c = [np.array(p, np.float64) for p in ((-7, -7), (7, -7), (7, 7), (-7, 7))]
    for i in range(4):
        static += _panels(rng, c[(i + 1) % 4], c[i], 3, 4.0, FACADES)  # reads correctly from inside
    static += _clutter(rng, 12, 3.0)
    return World("room", static, random_people(rng, n_movers, (-2.5, 2.5, -2.5, 2.5)))


def street(rng: np.random.Generator, n_movers: int = 0) -> World:
    """A 5 m wide street canyon along +y (x in [-2.5, 2.5], y from -6 to 34) between facades of
    random height, with crates and poles along the kerbs and a facade closing the far end."""
    g = _pick(rng, GROUNDS)
    static = [floor(-2.5, 2.5, -6, 34, g, 1.0, tint=_tint(rng, g))]
    y = -6.0
    while y < 34.0:
        step = float(rng.uniform(3.0, 6.0))
        for side in (-2.5, 2.5):
            h = float(rng.uniform(3.0, 8.0))
            a, b = (side, y), (side, min(y + step, 34.0))
            if side > 0:  # so that both sides read left to right from the middle of the street
                a, b = b, a
            tex = _pick(rng, FACADES)
            static.append(wall(a, b, 0.0, h, tex, None if tex in PHOTOS_RGB else 1.5, _tint(rng, tex)))
        y += step
    tex = _pick(rng, FACADES)
    static.append(wall((-2.5, 34.0), (2.5, 34.0), 0.0, 8.0, tex, None, _tint(rng, tex)))
    for _ in range(10):
        yy, side = float(rng.uniform(0.0, 30.0)), float(rng.choice([-1.0, 1.0]))
        tex = _pick(rng, OBJECTS)
        if rng.random() < 0.5:
            size = rng.uniform([0.4, 0.4, 0.4], [0.9, 1.2, 1.2])
            static.append(
                box(
                    (side * (2.45 - size[0] / 2), yy, 0.0),
                    size,
                    tex,
                    float(rng.uniform(-0.3, 0.3)),
                    tint=_tint(rng, tex),
                )
            )
        else:
            pole = cylinder(0.08, float(rng.uniform(2.5, 4.0)), tex, 12, (1.0, 4.0), _tint(rng, tex))
            static.append(pole.transformed(np.eye(3), np.array([side * 2.2, yy, 0.0])))
    return World("street", static, random_people(rng, n_movers, (-2.0, 2.0, 0.0, 8.0)))


def plaza(rng: np.random.Generator, n_movers: int = 0) -> World:
    """A 24 x 24 m square (x, y in [-12, 12]) bounded by facades, a few benches and poles, and the
    movers walking around its middle (x in [-3, 3], y in [-2, 5])."""
    g = _pick(rng, GROUNDS)
    static = [floor(-12, 12, -12, 12, g, 1.2, tint=_tint(rng, g))]
    c = [np.array(p, np.float64) for p in ((-12, -12), (12, -12), (12, 12), (-12, 12))]
    for i in range(4):
        static += _panels(rng, c[(i + 1) % 4], c[i], 5, float(rng.uniform(5.0, 9.0)), FACADES)
    for _ in range(6):
        x, y = float(rng.uniform(-8, 8)), float(rng.uniform(6, 10)) * float(rng.choice([-1.0, 1.0]))
        tex = _pick(rng, OBJECTS)
        static.append(box((x, y, 0.0), (1.6, 0.5, 0.5), tex, float(rng.uniform(0, np.pi)), tint=_tint(rng, tex)))
    for _ in range(5):
        tex = _pick(rng, OBJECTS)
        pole = cylinder(0.1, 3.0, tex, 12, (1.0, 4.0), _tint(rng, tex))
        static.append(
            pole.transformed(np.eye(3), np.array([float(rng.uniform(-8, 8)), float(rng.uniform(-1, 9)), 0.0]))
        )
    return World("plaza", static, random_people(rng, n_movers, (-3.0, 3.0, -2.0, 5.0)))


def flat_room(rng: np.random.Generator, n_movers: int = 0) -> World:
    """The room layout with every surface a single flat colour (no texture): a textureless scene."""
    base = room(rng, n_movers)
    static = [Mesh(m.vertices, m.triangles, m.uvs, "flat", as_rgb(rng.uniform(0.35, 0.9, 3))) for m in base.static]
    return World("flat_room", static, base.movers)


def repeat_hall(rng: np.random.Generator, n_movers: int = 0) -> World:
    """A hall whose floor, walls and objects all carry one exactly periodic pattern (checker or
    bricks) at a small period: every patch looks like many others."""
    tex = _pick(rng, ("checker", "bricks"))
    tint = _tint(rng, tex)
    static = [floor(-7, 7, -7, 7, tex, 1.0, tint=tint)]
    c = [np.array(p, np.float64) for p in ((-7, -7), (7, -7), (7, 7), (-7, 7))]
    for i in range(4):
        static.append(wall(tuple(c[(i + 1) % 4]), tuple(c[i]), 0.0, 4.0, tex, 1.0, tint))
    for _ in range(4):
        x, y = float(rng.uniform(-4, 4)), float(rng.uniform(2, 5))
        static.append(box((x, y, 0.0), (1.0, 1.0, 1.0), tex, 0.0, tile_m=1.0, tint=tint))
    return World("repeat_hall", static, random_people(rng, n_movers, (-2.5, 2.5, -2.5, 2.5)), periodic=True)


def _paved(m: Mesh, rng: np.random.Generator) -> Mesh:
    """A quad (2 triangles, as :func:`quad` makes it) with a repeating texture, cut into one cell per
    texture repeat; each cell shows the texture at its own random phase and quarter turn."""
    o, p1, _, p3 = m.vertices
    eu, ev = p1 - o, p3 - o
    su, sv = (float(x) for x in m.uvs.reshape(-1, 2).max(axis=0))
    verts, tris, uvs = [], [], []
    for a in range(int(np.ceil(su - 1e-9))):
        for b in range(int(np.ceil(sv - 1e-9))):
            u = np.array([a, min(a + 1.0, su), min(a + 1.0, su), a])
            v = np.array([b, b, min(b + 1.0, sv), min(b + 1.0, sv)])
            corners = o + np.outer(u / su, eu) + np.outer(v / sv, ev)
            local = np.stack([u - a, v - b], axis=1) - 0.5
            turn = int(rng.integers(4))
            c, s_ = (np.cos(turn * np.pi / 2), np.sin(turn * np.pi / 2))
            cell_uv = local @ np.array([[c, s_], [-s_, c]]) + 0.5 + rng.uniform(0.0, 1.0, 2)
            k = len(verts) * 4
            verts.append(corners)
            tris.append(np.array([[k, k + 1, k + 2], [k, k + 2, k + 3]]))
            uvs.append(cell_uv[np.array([[0, 1, 2], [0, 2, 3]])])
    return Mesh(np.concatenate(verts), np.concatenate(tris), np.concatenate(uvs), m.texture, m.tint)


def distinct_surfaces(world: World, rng: np.random.Generator) -> World:
    """Make every static surface look like no other, as in real scenes. The texture bank holds a
    handful of images, and a repeating texture tiles a floor or a wall on an exact lattice; both put
    identical copies across a scene that match each other, and lattice copies do so consistently with
    a wrong epipolar geometry. So a photo stretched once over a surface (uv within [0, 1]) shows its
    own random window of 30-50 % of its side, mirrored or not along each axis; a flat quad with a
    repeating texture is paved, one cell per repeat, each at a random phase and quarter turn; other
    tiled meshes start at a random phase. Movers, and worlds that are periodic by design, are left as
    they are."""
    if world.periodic:
        return world
    out = []
    for m in world.static:
        uv = m.uvs
        if float(uv.max()) <= 1.0 + 1e-9 and float(uv.min()) >= -1e-9:
            s = rng.uniform(0.3, 0.5, 2) * np.where(rng.random(2) < 0.5, -1.0, 1.0)  # a window, maybe mirrored
            o = np.where(s > 0, 0.0, -s) + rng.uniform(0.0, 1.0, 2) * (1.0 - np.abs(s))
            out.append(Mesh(m.vertices, m.triangles, uv * s + o, m.texture, m.tint))
        elif len(m.triangles) == 2:
            out.append(_paved(m, rng))
        else:
            out.append(Mesh(m.vertices, m.triangles, uv + rng.uniform(0.0, 1.0, 2), m.texture, m.tint))
    return World(world.kind, out, world.movers, world.periodic)


WORLDS: dict[str, Callable[[np.random.Generator, int], World]] = {
    "room": room,
    "street": street,
    "plaza": plaza,
    "flat_room": flat_room,
    "repeat_hall": repeat_hall,
}
