"""Independently moving objects (people stand-ins) and their paths.

A mover is a mesh in its own object frame (standing on z = 0, facing +x) and a path that gives its
object-to-world rigid transform at time ``t`` seconds from the start of the shot. World frame:
metres, z up.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from annotate.synth.meshes import Mesh, as_rgb, box, capsule, rot_z

Vec2 = tuple[float, float]
PERSON_TEXTURES = ("astronaut", "chelsea", "coffee", "motorcycle", "rocket", "immunohistochemistry", "noise")


@dataclass(frozen=True)
class Walk:
    """Straight walk from ``start`` (x, y metres) with ``velocity`` (m/s), swaying sideways by
    ``sway_m`` at ``step_hz`` and bobbing up and down by ``bob_m``; the object faces its heading."""

    start: Vec2
    velocity: Vec2
    sway_m: float = 0.05
    bob_m: float = 0.03
    step_hz: float = 1.8
    phase: float = 0.0

    def pose(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        """(R (3, 3), p (3,)) object-to-world at time t seconds."""
        v = np.asarray(self.velocity, np.float64)
        heading = float(np.arctan2(v[1], v[0]))
        side = np.array([-np.sin(heading), np.cos(heading)])
        w = 2 * np.pi * self.step_hz * t + self.phase
        xy = np.asarray(self.start, np.float64) + v * t + side * self.sway_m * np.sin(w / 2)
        z = self.bob_m * (0.5 - 0.5 * np.cos(w))
        return rot_z(heading), np.array([xy[0], xy[1], z])


@dataclass(frozen=True)
class Circle:
    """Walk around a circle of ``radius`` metres about ``center`` at ``omega`` rad/s (sign = direction)."""

    center: Vec2
    radius: float
    omega: float
    phase: float = 0.0

    def pose(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        a = self.phase + self.omega * t
        c = np.asarray(self.center, np.float64)
        xy = c + self.radius * np.array([np.cos(a), np.sin(a)])
        heading = a + np.sign(self.omega) * np.pi / 2
        return rot_z(heading), np.array([xy[0], xy[1], 0.0])


MoverPath = Walk | Circle


@dataclass(frozen=True, eq=False)
class Mover:
    """A rigid moving object: ``mesh`` in its object frame, moved along ``path``."""

    mesh: Mesh
    path: MoverPath

    def mesh_at(self, t: float) -> Mesh:
        r, p = self.path.pose(t)
        return self.mesh.transformed(r, p)


def person_mesh(rng: np.random.Generator) -> Mesh:
    """A person-sized textured object: a capsule (0.5 m wide, ~1.8 m tall) or a box of similar size."""
    texture = str(rng.choice(PERSON_TEXTURES))
    height = float(rng.uniform(1.6, 1.9))
    tint = as_rgb(rng.uniform(0.75, 1.0, 3))
    if rng.random() < 0.6:
        return capsule(0.25, height, texture, tint=tint)
    return box((0.0, 0.0, 0.0), (0.35, 0.5, height), texture, tint=tint)


def random_people(
    rng: np.random.Generator, n: int, area: tuple[float, float, float, float], speed: tuple[float, float] = (0.8, 1.5)
) -> list[Mover]:
    """``n`` people walking independently inside ``area`` = (x0, x1, y0, y1) metres (they start inside
    and, for clips of a few seconds, stay near it): alternately straight walks and circles."""
    x0, x1, y0, y1 = area
    movers = []
    for i in range(n):
        mesh = person_mesh(rng)
        if i % 3 == 2:
            r = float(rng.uniform(0.8, 1.6))
            c = (float(rng.uniform(x0 + r, x1 - r)), float(rng.uniform(y0 + r, y1 - r)))
            omega = float(rng.uniform(*speed)) / r * float(rng.choice([-1.0, 1.0]))
            path: MoverPath = Circle(c, r, omega, float(rng.uniform(0, 2 * np.pi)))
        else:
            start = (float(rng.uniform(x0, x1)), float(rng.uniform(y0, y1)))
            centre = np.array([(x0 + x1) / 2, (y0 + y1) / 2])
            heading = np.arctan2(*(centre - start)[::-1]) + rng.uniform(-0.8, 0.8)
            sp = float(rng.uniform(*speed))
            vel = (sp * float(np.cos(heading)), sp * float(np.sin(heading)))
            path = Walk(start, vel, phase=float(rng.uniform(0, 2 * np.pi)))
        movers.append(Mover(mesh, path))
    return movers
