"""The training distribution standing in for ShapeNet: seeded, household-like shapes built from primitives.

Every family is made of boxes and capsules only, so that any mix of them shares one compiled batch
(`sim/object_table.py`). Round bodies (cans, bottles) are vertical capsules on a flat box foot: MJX collides
neither cylinders nor ellipsoids with the fingers' boxes. Each shape has at least one horizontal width of at most
7.5 cm where the Panda's 8 cm gripper can close (a body, a wall or a bar), a mass from a plausible density, and a
friction coefficient. All sizes in metres, masses in kilograms, objects upright in their own frame.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np

from gatac_jax.sim.object_spec import ObjectSpec, Part

MAX_GRASP_WIDTH = 0.075  # m: the widest span the 0.08 m gripper is asked to close on
DENSITY = (150.0, 700.0)  # kg/m^3, solid household goods (filled boxes, cans); walls use the same range
MASS_RANGE = (0.03, 1.0)  # kg
FRICTION = (0.6, 1.2)


def _yaw_quat(yaw: float) -> tuple[float, float, float, float]:
    return (math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2))


def capsule_foot(radius: float, bottom: float) -> Part:
    """A flat box foot under a vertical capsule of `radius` whose lowest point is at z = `bottom`: the capsule alone
    would balance on its hemisphere. Half width 0.6 r keeps the foot's top corners inside the hemisphere. (Also the
    foot of the YCB proxies' cans, `ycb.py`.)"""
    half_h = 0.2 * radius
    return Part("box", (0.6 * radius, 0.6 * radius, half_h), pos=(0.0, 0.0, bottom + half_h))


def box(rng: np.random.Generator) -> tuple[Part, ...]:
    """A carton: one narrow side (<= 7.5 cm), one side up to 16 cm, 5-20 cm tall."""
    hx = rng.uniform(0.015, MAX_GRASP_WIDTH / 2)
    hy = rng.uniform(hx, 0.08)
    hz = rng.uniform(0.025, 0.10)
    return (Part("box", (hx, hy, hz)),)


def can(rng: np.random.Generator) -> tuple[Part, ...]:
    """A can: capsule body of diameter 4-7.5 cm, at least 1.6 diameters tall, on a foot."""
    r = rng.uniform(0.02, MAX_GRASP_WIDTH / 2)
    height = rng.uniform(3.2 * r, 0.20)  # a cylindrical band of >= 1.2 r between the domes, for the pads
    half = height / 2 - r
    return (Part("capsule", (r, half, 0.0)), capsule_foot(r, -height / 2))


def bottle(rng: np.random.Generator) -> tuple[Part, ...]:
    """A bottle: capsule body, a narrow neck capsule on top, a foot."""
    r = rng.uniform(0.025, MAX_GRASP_WIDTH / 2)
    body_h = rng.uniform(2.6 * r, 0.18)
    neck_r = rng.uniform(0.008, 0.5 * r)
    neck_len = rng.uniform(0.03, 0.07)
    body_half = body_h / 2 - r
    neck_half = neck_len / 2
    neck_z = body_h / 2 - 0.5 * r + neck_half  # the neck starts inside the body's top dome
    return (Part("capsule", (r, body_half, 0.0)), Part("capsule", (neck_r, neck_half, 0.0), pos=(0, 0, neck_z)),
            capsule_foot(r, -body_h / 2))


def open_container(outer_x: float, outer_y: float, height: float, wall: float) -> tuple[Part, ...]:
    """A floor plate and four walls, `outer_x` x `outer_y` x `height` m outside with walls `wall` m thick (the open
    top a camera can look into); the frame origin at the centre. (Also the YCB proxies' bowl and mug, `ycb.py`.)"""
    hx, hy, hz, t = outer_x / 2, outer_y / 2, height / 2, wall / 2
    floor = Part("box", (hx, hy, t), pos=(0.0, 0.0, -hz + t))
    walls = (
        Part("box", (t, hy, hz), pos=(hx - t, 0.0, 0.0)),
        Part("box", (t, hy, hz), pos=(-hx + t, 0.0, 0.0)),
        Part("box", (hx - wall, t, hz), pos=(0.0, hy - t, 0.0)),
        Part("box", (hx - wall, t, hz), pos=(0.0, -hy + t, 0.0)),
    )
    return (floor,) + walls


def bowl(rng: np.random.Generator) -> tuple[Part, ...]:
    """A bowl (square, as boxes allow): 10-17 cm across, 4-8 cm tall, grasped on its rim."""
    side = rng.uniform(0.10, 0.17)
    return open_container(side, side * rng.uniform(0.85, 1.0), rng.uniform(0.04, 0.08), rng.uniform(0.004, 0.008))


def mug(rng: np.random.Generator) -> tuple[Part, ...]:
    """A mug (square cup) with a handle bar on one side."""
    side = rng.uniform(0.06, 0.09)
    height = rng.uniform(0.07, 0.11)
    cup = open_container(side, side, height, rng.uniform(0.004, 0.007))
    handle = Part("box", (0.006, 0.006, 0.3 * height), pos=(side / 2 + 0.012, 0.0, 0.05 * height))
    return cup + (handle,)


def _bar(rng: np.random.Generator) -> tuple[float, float]:
    """Half width (the grasped span) and half thickness of the bars of flat letter shapes."""
    return rng.uniform(0.012, 0.03), rng.uniform(0.012, 0.03)


def l_shape(rng: np.random.Generator) -> tuple[Part, ...]:
    w, t = _bar(rng)
    a, b = rng.uniform(0.05, 0.10), rng.uniform(0.04, 0.08)
    return (Part("box", (a, w, t), pos=(0.0, 0.0, 0.0)), Part("box", (w, b, t), pos=(a - w, b - w, 0.0)))


def t_shape(rng: np.random.Generator) -> tuple[Part, ...]:
    w, t = _bar(rng)
    a, b = rng.uniform(0.05, 0.10), rng.uniform(0.04, 0.09)
    return (Part("box", (a, w, t)), Part("box", (w, b, t), pos=(0.0, b + w * 0.5, 0.0)))


def u_shape(rng: np.random.Generator) -> tuple[Part, ...]:
    w, t = _bar(rng)
    a, b = rng.uniform(0.05, 0.09), rng.uniform(0.04, 0.08)
    return (Part("box", (a, w, t)), Part("box", (w, b, t), pos=(a - w, b - w, 0.0)),
            Part("box", (w, b, t), pos=(-a + w, b - w, 0.0)))


def cluster(rng: np.random.Generator) -> tuple[Part, ...]:
    """An irregular solid: 2-3 overlapping boxes at random yaws around a core, with an optional capsule knob.

    It stands in for the issue's random convex hulls inside the shared batch (a mesh cannot vary per env); true
    convex hull meshes go through `objects/mesh_import.py` and get a model of their own.
    """
    parts = []
    for i in range(rng.integers(2, 4)):
        half = (rng.uniform(0.015, MAX_GRASP_WIDTH / 2), rng.uniform(0.02, 0.06), rng.uniform(0.02, 0.06))
        offset = (0.0, 0.0, 0.0) if i == 0 else (rng.uniform(-0.02, 0.02), rng.uniform(-0.02, 0.02), 0.0)
        parts.append(Part("box", half, pos=offset, quat=_yaw_quat(rng.uniform(0, math.pi))))
    if rng.random() < 0.5:
        top = max(p.pos[2] + p.size[2] for p in parts)
        parts.append(Part("capsule", (rng.uniform(0.01, 0.025), rng.uniform(0.005, 0.02), 0.0), pos=(0, 0, top)))
    return tuple(parts)


FAMILIES: dict[str, Callable[[np.random.Generator], tuple[Part, ...]]] = {
    "box": box, "can": can, "bottle": bottle, "bowl": bowl, "mug": mug,
    "l_shape": l_shape, "t_shape": t_shape, "u_shape": u_shape, "cluster": cluster,
}


def generate(count: int, seed: int = 0) -> tuple[ObjectSpec, ...]:
    """`count` shapes cycling through the families; shape i depends only on (seed, i)."""
    if count < 1:
        raise ValueError(f"count must be >= 1, got {count}")
    names = list(FAMILIES)
    objects = []
    for i in range(count):
        family = names[i % len(names)]
        rng = np.random.default_rng([seed, i])
        parts = FAMILIES[family](rng)
        volume = sum(p.volume() for p in parts)
        mass = float(np.clip(volume * rng.uniform(*DENSITY), *MASS_RANGE))
        objects.append(ObjectSpec(f"{family}_{i:04d}", parts, mass, friction=float(rng.uniform(*FRICTION))))
    return tuple(objects)
