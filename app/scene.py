"""Drawing the character in a viser scene: one trimesh mesh per body, built from its geoms."""

from __future__ import annotations

import dataclasses

import mujoco
import numpy as np
import trimesh
import viser

from pdp.character import BODY_NAMES, ModelIds

_BODY_COLOR = (140, 158, 199)
_FOOT_COLOR = (90, 100, 130)


def _geom_mesh(model: mujoco.MjModel, g: int) -> trimesh.Trimesh | None:
    """The geom as a mesh in its body's frame, or None for types we do not draw."""
    kind, size = model.geom_type[g], model.geom_size[g]
    if kind == mujoco.mjtGeom.mjGEOM_CAPSULE:
        mesh = trimesh.creation.capsule(height=2 * size[1], radius=size[0], count=[12, 12])
    elif kind == mujoco.mjtGeom.mjGEOM_SPHERE:
        mesh = trimesh.creation.icosphere(subdivisions=2, radius=size[0])
    elif kind == mujoco.mjtGeom.mjGEOM_BOX:
        mesh = trimesh.creation.box(extents=2 * size)
    else:
        return None
    tf = np.eye(4)
    rot = np.zeros(9)
    mujoco.mju_quat2Mat(rot, model.geom_quat[g])
    tf[:3, :3] = rot.reshape(3, 3)
    tf[:3, 3] = model.geom_pos[g]
    mesh.apply_transform(tf)
    return mesh


def body_meshes(model: mujoco.MjModel) -> dict[str, trimesh.Trimesh]:
    """One mesh per body of ours (BODY_NAMES), in the body frame, coloured per part."""
    ids = ModelIds.of(model)
    feet = set(ids.foot_geoms.values())
    out = {}
    for name, b in zip(BODY_NAMES, ids.bodies):
        parts = []
        for g in range(model.ngeom):
            if model.geom_bodyid[g] != b:
                continue
            mesh = _geom_mesh(model, g)
            if mesh is not None:
                mesh.visual.vertex_colors = (*(_FOOT_COLOR if g in feet else _BODY_COLOR), 255)
                parts.append(mesh)
        out[name] = trimesh.util.concatenate(parts)
    return out


@dataclasses.dataclass
class CharacterView:
    """The character's body frames in a scene (the server's, or one client's); ``update`` moves them."""

    frames: list[viser.FrameHandle]
    meshes: list

    @classmethod
    def add(cls, scene, model: mujoco.MjModel, *, prefix: str = "/character", ghost: bool = False) -> CharacterView:
        """The character's meshes in ``scene``; ``ghost`` draws a translucent one (the reference pose)."""
        frames, meshes = [], []
        for name, mesh in body_meshes(model).items():
            frame = scene.add_frame(f"{prefix}/{name}", show_axes=False)
            if ghost:
                handle = scene.add_mesh_simple(f"{prefix}/{name}/mesh", mesh.vertices, mesh.faces, color=(120, 200, 140),
                                               opacity=0.35, cast_shadow=False, receive_shadow=False)
            else:
                handle = scene.add_mesh_trimesh(f"{prefix}/{name}/mesh", mesh)
            frames.append(frame)
            meshes.append(handle)
        return cls(frames, meshes)

    def on_click(self, callback) -> None:
        """Call ``callback(event)`` when any body is clicked (the event carries the click ray)."""
        for mesh in self.meshes:
            mesh.on_click(callback)

    def update(self, xpos: np.ndarray, xquat: np.ndarray) -> None:
        """Move the bodies to world positions (15, 3) and orientations (15, 4) w x y z."""
        for frame, p, q in zip(self.frames, xpos, xquat):
            frame.position = p
            frame.wxyz = q

    def set_visible(self, visible: bool) -> None:
        for frame in self.frames:
            frame.visible = visible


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
