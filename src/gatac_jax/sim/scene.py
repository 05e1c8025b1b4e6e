"""Scene assembly: the Panda + table MJCF plus one target object, compiled to MjModel and mjx.Model.

The robot and table live in `assets/panda_mjcf/` (a wheel ships the folder inside the package, see `asset_dir`);
the object is added here with MjSpec so that any `ObjectSpec` (procedural shape, YCB proxy, imported mesh) drops
into the same scene.
"""

from __future__ import annotations

import dataclasses
import importlib.resources
from pathlib import Path

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from mujoco import mjx

from gatac_jax.sim.object_spec import ObjectSpec


def asset_dir() -> Path:
    """The Panda MJCF folder: `gatac_jax/assets/panda_mjcf` inside an installed wheel (setup.py maps the
    repository's folder there), else the repository's top-level `assets/panda_mjcf` (an editable install, or
    `src` on the path)."""
    packaged = importlib.resources.files("gatac_jax") / "assets" / "panda_mjcf"
    if isinstance(packaged, Path) and packaged.is_dir():
        return packaged
    return Path(__file__).resolve().parents[3] / "assets" / "panda_mjcf"


ASSET_DIR = asset_dir()
SCENE_XML = ASSET_DIR / "scene.xml"

# GA-DDPG's world has the robot base 5 cm behind the world origin; object positions (x in [0.40, 0.45]) are given
# in that world frame. The table top is the plane z = 0, level with the robot base.
ROBOT_BASE_POS = (-0.05, 0.0, 0.0)
TABLE_TOP_Z = 0.0

ARM_JOINTS = tuple(f"joint{i}" for i in range(1, 8))
FINGER_JOINTS = ("finger_joint1", "finger_joint2")
ARM_ACTUATORS = tuple(f"actuator{i}" for i in range(1, 8))

# Collision bits (see the MJCF headers): table 1, object 2, hand/fingers 4, floor 8.
OBJECT_CONTYPE = 2
OBJECT_CONAFFINITY = 1 | 4 | 8

# A comfortable configuration used as the seed of every inverse-kinematics solve at reset: the hand 0.5 m in front
# of the base, pointing down (the Franka "ready" pose).
READY_QPOS = np.array([0.0, -0.3, 0.0, -2.2, 0.0, 2.0, 0.785398])


@dataclasses.dataclass(frozen=True)
class SceneIndex:
    """Static indices into the compiled model (plain Python ints, safe to close over in jitted code)."""

    arm_qpos: tuple[int, ...]
    arm_dof: tuple[int, ...]
    finger_qpos: tuple[int, ...]
    object_qpos: int  # first of 7 (xyz + wxyz)
    object_dof: int  # first of 6
    arm_actuators: tuple[int, ...]
    gripper_actuator: int
    hand_body: int
    object_body: int
    object_geoms: tuple[int, ...]
    tcp_site: int
    camera: int
    arm_lower: tuple[float, ...]
    arm_upper: tuple[float, ...]
    # Object geoms whose convex hull varies per env (the mesh slots of a shared model, `object_table.mark_mesh_slots`):
    # the camera casts at them itself, since `mjx.ray` reads mesh vertices from static model data.
    mesh_slots: tuple[int, ...] = ()


def build_model(obj: ObjectSpec) -> tuple[mujoco.MjModel, SceneIndex]:
    """Compiles the tabletop scene with `obj` as its free-floating target object (see `build_spec`)."""
    model = build_spec(obj).compile()
    return model, index_model(model)


def build_spec(obj: ObjectSpec) -> mujoco.MjSpec:
    """The tabletop scene as an MjSpec, with `obj` as its free-floating target object (see `add_object_body`)."""
    spec = mujoco.MjSpec.from_file(str(SCENE_XML))
    spec.body("link0").pos = ROBOT_BASE_POS
    add_object_body(spec, obj, pos=(0.45, 0.0, TABLE_TOP_Z + obj.rest_height))
    return spec


def add_object_body(spec: mujoco.MjSpec, obj: ObjectSpec, pos: tuple[float, float, float]) -> mujoco.MjsBody:
    """Adds `obj` to `spec`'s world as a free body named "object" at `pos` (m); returns the body.

    Its parts become geoms "object_part{i}" with the uniform density that gives `obj.mass`, so MuJoCo derives the
    centre of mass and inertia from the parts.
    """
    body = spec.worldbody.add_body(name="object", pos=list(pos))
    body.add_freejoint(name="object_free")
    for i, part in enumerate(obj.parts):
        geom_type = {
            "box": mujoco.mjtGeom.mjGEOM_BOX,
            "capsule": mujoco.mjtGeom.mjGEOM_CAPSULE,
            "sphere": mujoco.mjtGeom.mjGEOM_SPHERE,
            "mesh": mujoco.mjtGeom.mjGEOM_MESH,
        }[part.kind]
        mesh_name = ""
        if part.kind == "mesh":
            mesh_name = f"object_mesh{i}"
            spec.add_mesh(name=mesh_name, uservert=np.asarray(part.vertices, dtype=np.float64).ravel().tolist())
        body.add_geom(
            name=f"object_part{i}",
            type=geom_type,
            meshname=mesh_name,
            size=list(part.size),
            pos=list(part.pos),
            quat=list(part.quat),
            density=obj.density,
            friction=[obj.friction, 0.005, 0.0001],
            contype=OBJECT_CONTYPE,
            conaffinity=OBJECT_CONAFFINITY,
            condim=3,
            solref=[0.01, 1.0],
            solimp=[0.95, 0.99, 0.001, 0.5, 2.0],
            rgba=[0.85, 0.35, 0.2, 1.0],
            group=0,
        )
    return body


def index_model(model: mujoco.MjModel) -> SceneIndex:
    """Static indices of a model compiled from `build_spec`."""
    def jid(name):
        return mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, name)

    arm = [jid(n) for n in ARM_JOINTS]
    obj_joint = jid("object_free")
    obj_body = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, "object")
    return SceneIndex(
        arm_qpos=tuple(int(model.jnt_qposadr[j]) for j in arm),
        arm_dof=tuple(int(model.jnt_dofadr[j]) for j in arm),
        finger_qpos=tuple(int(model.jnt_qposadr[jid(n)]) for n in FINGER_JOINTS),
        object_qpos=int(model.jnt_qposadr[obj_joint]),
        object_dof=int(model.jnt_dofadr[obj_joint]),
        arm_actuators=tuple(mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_ACTUATOR, n) for n in ARM_ACTUATORS),
        gripper_actuator=mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_ACTUATOR, "gripper"),
        hand_body=mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, "hand"),
        object_body=obj_body,
        object_geoms=tuple(int(g) for g in np.flatnonzero(model.geom_bodyid == obj_body)),
        tcp_site=mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SITE, "tcp"),
        camera=mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_CAMERA, "wrist"),
        arm_lower=tuple(float(model.jnt_range[j, 0]) for j in arm),
        arm_upper=tuple(float(model.jnt_range[j, 1]) for j in arm),
    )


def put_model(model: mujoco.MjModel) -> mjx.Model:
    """The pure-JAX MJX model of `model`, its arrays uncommitted to any device.

    `mjx.put_model` commits every array to the default device. A jitted function that closes over such an array
    (an env whose object is compiled into the scene closes over its hull, `_impl.mesh_convex`) then cannot lay
    its batch over several devices (`jax_setup.shard_batch`): JAX refuses a constant on device 0 beside a
    sharding over devices 0 and 1. Uncommitted arrays follow the computation instead."""
    return jax.tree.map(lambda x: jnp.asarray(np.asarray(x)) if isinstance(x, jax.Array) else x,
                        mjx.put_model(model, impl="jax"))
