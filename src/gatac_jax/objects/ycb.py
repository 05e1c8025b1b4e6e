"""Proxies of the 9 Dex-YCB objects of the GA-TAC paper's Table 1, built from primitives.

They are *proxies*: boxes and capsules at the published overall dimensions and masses, not the scanned meshes.
Dimensions and masses are those of the YCB object set paper's object table: B. Calli, A. Walsman, A. Singh,
S. Srinivasa, P. Abbeel, A. M. Dollar, "Benchmarking in Manipulation Research: The YCB Object and Model Set and
Benchmarking Protocols", IEEE Robotics & Automation Magazine 22(3), 2015, Table 1 (transcribed; this repository
ships no YCB data). Box-like goods become boxes; round ones a vertical capsule on a flat foot (MJX cannot collide
cylinders with the fingers' boxes), so a can keeps its diameter and height but has domed ends; the bowl and mug
become square open containers of the published outer size. Each proxy's overall extent (x, y, z) equals the
published dimensions, which `tests/objects` checks to 2 mm.
"""

from __future__ import annotations

from gatac_jax.objects.procedural import capsule_foot, open_container
from gatac_jax.sim.object_spec import ObjectSpec, Part

# name: (published dimensions in mm as (x, y, z) with z up, mass in g)
PUBLISHED = {
    "003_cracker_box": ((60.0, 158.0, 210.0), 411.0),
    "004_sugar_box": ((38.0, 89.0, 175.0), 514.0),
    "005_tomato_soup_can": ((66.0, 66.0, 101.0), 349.0),
    "006_mustard_bottle": ((50.0, 85.0, 175.0), 603.0),
    "010_potted_meat_can": ((50.0, 97.0, 82.0), 370.0),
    "021_bleach_cleanser": ((65.0, 98.0, 250.0), 1131.0),
    "024_bowl": ((159.0, 159.0, 53.0), 147.0),
    "025_mug": ((80.0, 80.0, 82.0), 118.0),
    "061_foam_brick": ((50.0, 75.0, 50.0), 59.0),
}


def _box(dims_m) -> tuple[Part, ...]:
    return (Part("box", tuple(d / 2 for d in dims_m)),)


def _can(dims_m) -> tuple[Part, ...]:
    r, height = dims_m[0] / 2, dims_m[2]
    return (Part("capsule", (r, height / 2 - r, 0.0)), capsule_foot(r, -height / 2))


def _bottle(dims_m, cap_height: float, cap_radius: float, cap_offset_y: float) -> tuple[Part, ...]:
    """A box body with a capsule cap standing on its top, together `dims_m` tall."""
    x, y, z = dims_m
    body_h = z - cap_height
    body = Part("box", (x / 2, y / 2, body_h / 2))
    half = cap_height / 2 - cap_radius
    cap = Part("capsule", (cap_radius, half, 0.0), pos=(0.0, cap_offset_y, body_h / 2 + cap_height / 2))
    return body, cap


def _mug(dims_m) -> tuple[Part, ...]:
    # The 80 mm include no handle in this proxy: the handle bar adds 18 mm on +x beyond the published extent.
    x, y, z = dims_m
    return open_container(x, y, z, 0.005) + (Part("box", (0.006, 0.006, 0.3 * z), pos=(x / 2 + 0.012, 0, 0)),)


def _parts(name: str, dims_m) -> tuple[Part, ...]:
    if name == "005_tomato_soup_can":
        return _can(dims_m)
    if name == "006_mustard_bottle":
        return _bottle(dims_m, cap_height=0.03, cap_radius=0.012, cap_offset_y=0.0)
    if name == "021_bleach_cleanser":
        return _bottle(dims_m, cap_height=0.05, cap_radius=0.016, cap_offset_y=0.025)
    if name == "024_bowl":
        return open_container(dims_m[0], dims_m[1], dims_m[2], 0.005)
    if name == "025_mug":
        return _mug(dims_m)
    return _box(dims_m)


def proxies() -> tuple[ObjectSpec, ...]:
    """The 9 proxies in Table 1 order, named "<id>_proxy"."""
    out = []
    for name, (dims_mm, mass_g) in PUBLISHED.items():
        dims_m = tuple(d / 1000.0 for d in dims_mm)
        out.append(ObjectSpec(f"{name}_proxy", _parts(name, dims_m), mass_g / 1000.0, friction=1.0))
    return tuple(out)
