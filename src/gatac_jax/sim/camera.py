"""Wrist depth camera by ray casting (`mjx.ray`), returning target-object points in the hand frame.

A pinhole grid of H x W rays (vertical FOV 90 deg, near 0.035 m, far 2.0 m; GA-DDPG's camera, `panda_params.md`
§7) starts at the camera mount (0.036, 0, 0.036) in the hand frame. Pixel (row v, column u) looks along the hand
direction ((cy - v) / f, (u - cx) / f, 1): image right is hand +y, image down is hand -x, depth is hand +z. Because
the direction's z component is 1, the ray parameter `mjx.ray` returns is the z-depth.

Rays see geom group 0 only (robot links, fingers, table, object; the floor is group 1, so it costs nothing) and skip
the hand body itself: the camera sits inside the palm capsule, which would otherwise blind it. Every other geom
occludes for real, since a ray stops at the first geom it hits; a hit counts as a point only if that geom belongs
to the target object (segmentation). The mesh slots of a shared model (`object_table.py`) are cast by
`mesh_slots.cast` instead of `mjx.ray`, and the nearer of the two hits counts.
"""

from __future__ import annotations

import dataclasses
import math

import jax
import jax.numpy as jnp
import numpy as np
from mujoco import mjx

from gatac_jax.sim import mesh_slots
from gatac_jax.sim.scene import SceneIndex

CAMERA_OFFSET = (0.036, 0.0, 0.036)  # m, in the hand frame
VISIBLE_GROUPS = (1, 0, 0, 0, 0, 0)


@dataclasses.dataclass(frozen=True)
class CameraConfig:
    height: int = 112
    width: int = 112
    fovy_deg: float = 90.0
    near: float = 0.035
    far: float = 2.0

    def __post_init__(self):
        if self.height < 1 or self.width < 1:
            raise ValueError(f"camera resolution must be positive, got {self.height}x{self.width}")

    @property
    def num_rays(self) -> int:
        return self.height * self.width


def ray_directions(config: CameraConfig) -> np.ndarray:
    """(H*W, 3) hand-frame ray directions with unit z, through the pixel centres, row-major."""
    f = 0.5 * config.height / math.tan(math.radians(config.fovy_deg) / 2.0)
    v, u = np.meshgrid(np.arange(config.height) + 0.5, np.arange(config.width) + 0.5, indexing="ij")
    dirs = np.stack([(0.5 * config.height - v) / f, (u - 0.5 * config.width) / f, np.ones_like(u)], axis=-1)
    return dirs.reshape(-1, 3).astype(np.float32)


def _cast(model: mjx.Model, data: mjx.Data, index: SceneIndex, config: CameraConfig
          ) -> tuple[jax.Array, jax.Array, jax.Array]:
    """Casts the camera's rays in the current state: (depth (H*W,) m along hand z to the first geom, -1 where
    none; geom (H*W,) its id, -1 where none; dirs (H*W, 3) the hand-frame ray directions)."""
    hand_pos, hand_rot = data.xpos[index.hand_body], data.xmat[index.hand_body]
    dirs = jnp.asarray(ray_directions(config))
    origin = hand_pos + hand_rot @ jnp.asarray(CAMERA_OFFSET)

    def cast(direction):
        vec = hand_rot @ direction
        depth, geom = mjx.ray(model, data, origin, vec, geomgroup=VISIBLE_GROUPS, bodyexclude=index.hand_body)
        if not index.mesh_slots:
            return depth, geom
        # Mesh slots are outside VISIBLE_GROUPS (mjx.ray would see their placeholder): the nearer hit wins.
        slot_depth, slot_geom = mesh_slots.cast(model, data, index.mesh_slots, origin, vec)
        slot_first = (slot_geom >= 0) & ((geom < 0) | (slot_depth < depth))
        return jnp.where(slot_first, slot_depth, depth), jnp.where(slot_first, slot_geom, geom)

    depth, geom = jax.vmap(cast)(dirs)
    return depth, geom, dirs


def capture(model: mjx.Model, data: mjx.Data, index: SceneIndex, config: CameraConfig) -> tuple[jax.Array, jax.Array]:
    """Casts the camera's rays in the current state.

    Returns (points (H*W, 3) hit points in the hand frame, m; hit (H*W,) True where the ray's first geom is the
    target object within [near, far]). Points where hit is False are undefined (zeros).
    """
    depth, geom, dirs = _cast(model, data, index, config)
    on_object = jnp.isin(geom, jnp.asarray(index.object_geoms))
    hit = on_object & (depth >= config.near) & (depth <= config.far)
    points = jnp.asarray(CAMERA_OFFSET) + jnp.where(hit, depth, 0.0)[:, None] * dirs
    return jnp.where(hit[:, None], points, 0.0), hit


def depth_image(model: mjx.Model, data: mjx.Data, index: SceneIndex, config: CameraConfig
                ) -> tuple[jax.Array, jax.Array]:
    """The camera's whole image, not only its object points (videos of episodes): (depth (H, W) m along hand z
    to the first geom of any kind, -1 where nothing lies within [near, far]; on_object (H, W) bool, the pixels
    that `capture` keeps as object points). Row 0 is the image's top (hand +x), column 0 its left (hand -y)."""
    depth, geom, _ = _cast(model, data, index, config)
    seen = (geom >= 0) & (depth >= config.near) & (depth <= config.far)
    on_object = seen & jnp.isin(geom, jnp.asarray(index.object_geoms))
    shape = (config.height, config.width)
    return jnp.where(seen, depth, -1.0).reshape(shape), on_object.reshape(shape)


def parse_camera(text: str) -> CameraConfig | None:
    """"none" -> None, "HxW" (e.g. "56x56") -> CameraConfig(H, W); anything else raises ValueError."""
    if text == "none":
        return None
    parts = text.split("x")
    if len(parts) != 2 or not all(p.isdigit() and int(p) > 0 for p in parts):
        raise ValueError(f"camera must be none or HxW (e.g. 56x56), got {text!r}")
    return CameraConfig(int(parts[0]), int(parts[1]))
