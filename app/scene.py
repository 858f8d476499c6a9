"""Drawing the character in a viser scene: its body geoms as instances of three batched unit meshes."""

from __future__ import annotations

import dataclasses

import mujoco
import numpy as np
import trimesh
import viser

from pdp.character import ModelIds
from pdp.motion.rotations import quat_mul, quat_to_mat

_BODY_COLOR = (140, 158, 199)
_FOOT_COLOR = (90, 100, 130)


_UNIT = {
    "cylinder": trimesh.creation.cylinder(radius=1.0, height=2.0, sections=16),
    "sphere": trimesh.creation.icosphere(subdivisions=2, radius=1.0),
    "box": trimesh.creation.box(extents=(2.0, 2.0, 2.0)),
}
"""The unit primitives every body geom is an instance of: a capsule is a cylinder and two
spheres, each scaled exactly (a cylinder by (r, r, half-length), a sphere by r, a box by its
half-sizes)."""


@dataclasses.dataclass
class _Instances:
    """Instances of one unit primitive, each riding on one of our bodies at a fixed offset."""

    body: list[int] = dataclasses.field(default_factory=list)  # index into BODY_NAMES
    pos: list[np.ndarray] = dataclasses.field(default_factory=list)  # in the body frame
    quat: list[np.ndarray] = dataclasses.field(default_factory=list)  # w x y z, in the body frame
    scale: list[np.ndarray] = dataclasses.field(default_factory=list)
    color: list[tuple[int, int, int]] = dataclasses.field(default_factory=list)

    def append(self, body: int, pos, quat, scale, color) -> None:
        self.body.append(body)
        self.pos.append(np.asarray(pos, dtype=float))
        self.quat.append(np.asarray(quat, dtype=float))
        self.scale.append(np.broadcast_to(np.asarray(scale, dtype=float), 3).copy())
        self.color.append(color)


def body_instances(model: mujoco.MjModel) -> dict[str, _Instances]:
    """Our bodies' geoms (BODY_NAMES) as instances of the unit primitives, feet coloured apart."""
    ids = ModelIds.of(model)
    feet = set(ids.foot_geoms.values())
    out = {kind: _Instances() for kind in _UNIT}
    for i, b in enumerate(ids.bodies):
        for g in np.flatnonzero(model.geom_bodyid == b):
            kind, size = model.geom_type[g], model.geom_size[g]
            pos, quat = model.geom_pos[g], model.geom_quat[g]
            color = _FOOT_COLOR if g in feet else _BODY_COLOR
            if kind == mujoco.mjtGeom.mjGEOM_CAPSULE:
                out["cylinder"].append(i, pos, quat, (size[0], size[0], size[1]), color)
                axis = quat_to_mat(quat[None])[0][:, 2] * size[1]
                for end in (pos + axis, pos - axis):
                    out["sphere"].append(i, end, (1.0, 0.0, 0.0, 0.0), size[0], color)
            elif kind == mujoco.mjtGeom.mjGEOM_SPHERE:
                out["sphere"].append(i, pos, quat, size[0], color)
            elif kind == mujoco.mjtGeom.mjGEOM_BOX:
                out["box"].append(i, pos, quat, size, color)
    return {kind: inst for kind, inst in out.items() if inst.body}


@dataclasses.dataclass
class _Batch:
    handle: viser.BatchedMeshHandle
    body: np.ndarray
    pos: np.ndarray
    quat: np.ndarray


@dataclasses.dataclass
class CharacterView:
    """The character in a scene (the server's, or one client's): every body geom an instance of
    one of three batched unit meshes, so that a pose is six scene messages, not two per body;
    ``update`` moves them."""

    batches: list[_Batch]

    @classmethod
    def add(cls, scene, model: mujoco.MjModel, *, prefix: str = "/character", ghost: bool = False) -> CharacterView:
        """The character's meshes in ``scene``; ``ghost`` draws a translucent one (the reference pose)."""
        batches = []
        for kind, inst in body_instances(model).items():
            unit, n = _UNIT[kind], len(inst.body)
            colors = np.full((n, 3), (120, 200, 140), dtype=np.uint8) if ghost else np.array(inst.color, dtype=np.uint8)
            handle = scene.add_batched_meshes_simple(
                f"{prefix}/{kind}", unit.vertices, unit.faces, batched_wxyzs=np.tile([1.0, 0.0, 0.0, 0.0], (n, 1)),
                batched_positions=np.zeros((n, 3)), batched_scales=np.array(inst.scale), batched_colors=colors,
                lod="off", opacity=0.35 if ghost else None, cast_shadow=not ghost, receive_shadow=not ghost)
            batches.append(_Batch(handle, np.array(inst.body), np.array(inst.pos), np.array(inst.quat)))
        return cls(batches)

    def on_click(self, callback) -> None:
        """Call ``callback(event)`` when any body is clicked (the event carries the click ray)."""
        for b in self.batches:
            b.handle.on_click(callback)

    def update(self, xpos: np.ndarray, xquat: np.ndarray) -> None:
        """Move the bodies to world positions (15, 3) and orientations (15, 4) w x y z."""
        for b in self.batches:
            q = xquat[b.body]
            b.handle.batched_positions = xpos[b.body] + np.einsum("nij,nj->ni", quat_to_mat(q), b.pos)
            b.handle.batched_wxyzs = quat_mul(q, b.quat)

    def set_visible(self, visible: bool) -> None:
        for b in self.batches:
            b.handle.visible = visible


def add_world(scene, name: str = "/world") -> viser.FrameHandle:
    """The frame everything is drawn in; moving it (``follow``) keeps the character in view
    while the floor slides underneath, without touching anyone's camera."""
    return scene.add_frame(name, show_axes=False)


def follow(world: viser.FrameHandle, pelvis: np.ndarray) -> None:
    world.position = (-float(pelvis[0]), -float(pelvis[1]), 0.0)


CAMERA_POSITION = (1.6, -2.4, 1.3)
CAMERA_LOOK_AT = (0.0, 0.0, 0.9)  # the pelvis of a standing character: a click at the view's centre hits it


def set_camera(camera) -> None:
    """Aim a camera (``server.initial_camera`` or a client's ``camera``) at a standing character."""
    camera.position = CAMERA_POSITION
    camera.look_at = CAMERA_LOOK_AT
    camera.up = (0.0, 0.0, 1.0)
    camera.fov = np.radians(50.0)


def add_ground(scene, prefix: str = "") -> None:
    """Z-up world and a floor grid."""
    scene.set_up_direction("+z")
    scene.add_grid(f"{prefix}/ground", width=400.0, height=400.0, cell_size=0.5, plane="xy",
                   plane_color=(235, 235, 235), plane_opacity=1.0, shadow_opacity=0.3)
