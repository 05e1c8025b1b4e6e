"""The description of a target object: `ObjectSpec`, a union of primitive `Part`s (boxes, capsules, spheres, convex
meshes), with constructors of one-part objects and the two test shapes.

MJX collides and ray-casts these primitives cheaply against the gripper's boxes and capsules and the table
(`mjx_notes.md` §4-5); cylinders are avoided because MJX has neither cylinder-box collisions nor cylinder rays.
An object is described in its own frame, upright: its parts' lowest point defines how high its origin sits when it
rests on the table.
"""

from __future__ import annotations

import dataclasses
from typing import Literal

import numpy as np
import scipy.spatial

PartKind = Literal["box", "capsule", "sphere", "mesh"]


@dataclasses.dataclass(frozen=True)
class Part:
    """One primitive of an object, in the object frame.

    kind: "box" (size = half extents x, y, z), "capsule" (size = radius, half-length of the segment along the part's
    z, unused), "sphere" (size = radius, unused, unused), "mesh" (a convex polytope: `vertices` (V, 3) in the part
    frame; size unused). Sizes and positions in metres; quat is wxyz.
    """

    kind: PartKind
    size: tuple[float, float, float] = (0.0, 0.0, 0.0)
    pos: tuple[float, float, float] = (0.0, 0.0, 0.0)
    quat: tuple[float, float, float, float] = (1.0, 0.0, 0.0, 0.0)
    vertices: tuple[tuple[float, float, float], ...] = ()

    def volume(self) -> float:
        """Volume in m^3 (overlaps between parts are not subtracted)."""
        if self.kind == "box":
            return 8.0 * self.size[0] * self.size[1] * self.size[2]
        if self.kind == "capsule":
            r, h = self.size[0], self.size[1]
            return np.pi * r**2 * 2.0 * h + 4.0 / 3.0 * np.pi * r**3
        if self.kind == "mesh":
            return float(scipy.spatial.ConvexHull(np.asarray(self.vertices)).volume)
        return 4.0 / 3.0 * np.pi * self.size[0] ** 3

    def lowest_z(self) -> float:
        """Lowest z (m) of the part in the object frame."""
        rot = quat_to_matrix(np.asarray(self.quat, dtype=np.float64))
        pos = np.asarray(self.pos, dtype=np.float64)
        if self.kind == "box":
            # The lowest corner: project the half extents onto world z.
            return float(pos[2] - np.abs(rot[2, :]) @ np.asarray(self.size))
        if self.kind == "capsule":
            return float(pos[2] - abs(rot[2, 2]) * self.size[1] - self.size[0])
        if self.kind == "mesh":
            return float(pos[2] + np.min(np.asarray(self.vertices) @ rot[2, :]))
        return float(pos[2] - self.size[0])


@dataclasses.dataclass(frozen=True)
class ObjectSpec:
    """A rigid target object: named parts plus mass (kg) and sliding friction coefficient."""

    name: str
    parts: tuple[Part, ...]
    mass: float
    friction: float = 1.0

    def __post_init__(self):
        if not self.parts:
            raise ValueError(f"object {self.name!r}: no parts")
        if self.mass <= 0:
            raise ValueError(f"object {self.name!r}: mass must be positive, got {self.mass}")

    @property
    def rest_height(self) -> float:
        """Height (m) of the object origin above the table top when it stands upright on it."""
        return -min(p.lowest_z() for p in self.parts)

    @property
    def density(self) -> float:
        """Uniform density (kg/m^3) that gives `mass` over the parts' summed volume."""
        return self.mass / sum(p.volume() for p in self.parts)


def quat_to_matrix(q: np.ndarray) -> np.ndarray:
    """(4,) wxyz quaternion (need not be unit) -> (3, 3) rotation matrix, in numpy float64: the host-side twin of
    `geometry.quat_wxyz_to_matrix`, for parts' and objects' quaternions outside jitted code."""
    w, x, y, z = q / np.linalg.norm(q)
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )


def box(name: str, half_extents: tuple[float, float, float], mass: float, friction: float = 1.0) -> ObjectSpec:
    """A single box standing on its z face."""
    return ObjectSpec(name, (Part("box", half_extents),), mass, friction)


def capsule(name: str, radius: float, half_length: float, mass: float, friction: float = 1.0) -> ObjectSpec:
    """An upright capsule (a can-like round object): segment of half-length `half_length` along z."""
    return ObjectSpec(name, (Part("capsule", (radius, half_length, 0.0)),), mass, friction)


def prism_vertices(radius: float, half_height: float, sides: int = 12) -> tuple[tuple[float, float, float], ...]:
    """Vertices of an upright regular prism (a faceted cylinder) centred on the origin: (2 * sides, 3)."""
    angles = np.arange(sides) * (2 * np.pi / sides)
    ring = np.stack([radius * np.cos(angles), radius * np.sin(angles)], axis=-1)
    verts = [(x, y, z) for z in (-half_height, half_height) for x, y in ring]
    return tuple((float(x), float(y), float(z)) for x, y, z in verts)


def cylinder(name: str, radius: float, half_height: float, mass: float, friction: float = 1.0,
             sides: int = 12) -> ObjectSpec:
    """An upright can: a convex `sides`-gon prism mesh (MJX has no cylinder-box collision, `mjx_notes.md` §4.1)."""
    return ObjectSpec(name, (Part("mesh", vertices=prism_vertices(radius, half_height, sides)),), mass, friction)


# The two shapes the environment issue asks physics tests for: a 5 x 5 x 10 cm box (grasped from the top) and a
# can the size of YCB's 005 tomato soup can, 6.6 cm across and 10.1 cm tall (grasped from the side).
TEST_BOX = box("box_5x5x10", (0.025, 0.025, 0.05), mass=0.2)
TEST_CAN = cylinder("can_d66_h101", radius=0.033, half_height=0.0505, mass=0.35)
