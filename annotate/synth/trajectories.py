"""Camera paths and lenses for the synthetic clips.

World frame: right-handed, metres, z up. Cameras are returned as (3, 4) camera-from-world [R | t]
matrices in OpenCV axes (x right, y down, z forward). A path is sampled at clip progress
``s`` in [0, 1] (0 = first frame, 1 = last); values slightly outside are allowed (motion-blur sub-frames).
Yaw is measured in degrees from the world +y axis towards +x; pitch is positive upwards.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

Vec3 = tuple[float, float, float]
UP = np.array([0.0, 0.0, 1.0])


def look_at(eye: np.ndarray, target: np.ndarray, up: np.ndarray = UP) -> np.ndarray:
    """(3, 4) camera-from-world for a camera at ``eye`` looking at ``target`` (world points, metres)."""
    eye = np.asarray(eye, np.float64)
    z = np.asarray(target, np.float64) - eye
    z /= np.linalg.norm(z)
    x = np.cross(z, up)
    norm = np.linalg.norm(x)
    if norm < 1e-9:
        raise ValueError("look_at: viewing direction is parallel to the up vector")
    x /= norm
    y = np.cross(z, x)
    r = np.stack([x, y, z])
    return np.concatenate([r, (-r @ eye)[:, None]], axis=1)


def forward_vector(yaw_deg: float, pitch_deg: float) -> np.ndarray:
    """Unit viewing direction in the world for a yaw (from +y towards +x) and pitch (up), degrees."""
    yaw, pitch = np.radians(yaw_deg), np.radians(pitch_deg)
    return np.array([np.sin(yaw) * np.cos(pitch), np.cos(yaw) * np.cos(pitch), np.sin(pitch)])


@dataclass(frozen=True)
class Orbit:
    """Camera on a horizontal circle around ``center`` (metres) looking at ``target``.

    The azimuth goes from ``start_deg`` to ``start_deg + arc_deg`` (counter-clockwise seen from above,
    0 = +x side of the centre). ``bob_m`` adds a gentle vertical sine (one period over the clip)."""

    center: Vec3 = (0.0, 0.0, 0.0)
    radius: float = 4.5
    height: float = 1.6
    start_deg: float = -90.0
    arc_deg: float = 120.0
    target: Vec3 = (0.0, 0.0, 0.8)
    bob_m: float = 0.15

    def cam_from_world(self, s: float) -> np.ndarray:
        a = np.radians(self.start_deg + s * self.arc_deg)
        c = np.asarray(self.center, np.float64)
        eye = c + np.array([self.radius * np.cos(a), self.radius * np.sin(a), self.height])
        eye[2] += self.bob_m * np.sin(2 * np.pi * s)
        return look_at(eye, np.asarray(self.target, np.float64))


@dataclass(frozen=True)
class Sweep:
    """Camera moving on a straight line from ``eye0`` to ``eye1`` (metres) while its yaw and pitch
    change linearly (degrees). ``eye0 == eye1`` is a pure rotation about a fixed centre; equal angles
    too give a fixed camera."""

    eye0: Vec3 = (0.0, 0.0, 1.6)
    eye1: Vec3 = (0.0, 0.0, 1.6)
    yaw0: float = 0.0
    yaw1: float = 0.0
    pitch0: float = 0.0
    pitch1: float = 0.0

    def cam_from_world(self, s: float) -> np.ndarray:
        e0, e1 = np.asarray(self.eye0, np.float64), np.asarray(self.eye1, np.float64)
        eye = e0 + s * (e1 - e0)
        fwd = forward_vector(self.yaw0 + s * (self.yaw1 - self.yaw0), self.pitch0 + s * (self.pitch1 - self.pitch0))
        return look_at(eye, eye + fwd)


CameraPath = Orbit | Sweep


@dataclass(frozen=True)
class Lens:
    """Pinhole lens with a horizontal field of view that goes from ``hfov0_deg`` to ``hfov1_deg``
    over the clip (the focal length changes geometrically, like a steady zoom)."""

    hfov0_deg: float = 65.0
    hfov1_deg: float = 65.0

    @property
    def zooms(self) -> bool:
        return self.hfov0_deg != self.hfov1_deg

    def intrinsics(self, s: float, width: int, height: int) -> np.ndarray:
        """(3, 3) K in pixels, square pixels, principal point at the image centre, pixel centres at
        integer coordinates (the centre of pixel (u, v) has the ray K^-1 [u, v, 1])."""
        f0 = (width / 2) / np.tan(np.radians(self.hfov0_deg) / 2)
        f1 = (width / 2) / np.tan(np.radians(self.hfov1_deg) / 2)
        f = f0 * (f1 / f0) ** float(np.clip(s, 0.0, 1.0))
        return np.array([[f, 0.0, (width - 1) / 2], [0.0, f, (height - 1) / 2], [0.0, 0.0, 1.0]])
