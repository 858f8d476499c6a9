"""The character drawn in viser: three batched unit meshes whose instances sit exactly where
MuJoCo puts the body geoms, in six scene messages a pose."""

from __future__ import annotations

from types import SimpleNamespace

import mujoco
import numpy as np

from app.scene import CharacterView
from pdp.character import ModelIds
from pdp.motion.library import MotionLibrary
from pdp.sim.env import HumanoidEnv


class _Scene:
    """Records what the view adds and what it sets on each handle."""

    def __init__(self):
        self.handles, self.sets = {}, []

    def add_batched_meshes_simple(self, name, vertices, faces, **props):
        scene = self

        class Handle(SimpleNamespace):
            def __setattr__(self, key, value):
                scene.sets.append((name, key))
                super().__setattr__(key, value)

        handle = Handle(vertices=vertices, **props)
        scene.handles[name.rsplit("/", 1)[1]] = handle
        scene.sets.clear()
        return handle


def _rot(q):
    m = np.zeros(9)
    mujoco.mju_quat2Mat(m, q)
    return m.reshape(3, 3)


def test_every_body_geom_is_drawn_where_mujoco_puts_it_in_six_messages():
    env = HumanoidEnv()
    model, data = env.model, mujoco.MjData(env.model)
    data.qpos[:] = MotionLibrary.default().get("dance_a").sample_qpos(0.7)  # a pose with every joint bent
    mujoco.mj_kinematics(model, data)
    ids = ModelIds.of(model)
    scene = _Scene()
    view = CharacterView.add(scene, model)
    view.update(data.xpos[ids.bodies], data.xquat[ids.bodies])
    assert len(scene.sets) == 6  # positions and orientations of three batches, whatever the bodies

    want = {"cylinder": [], "sphere": [], "box": []}  # (centre, rotation, scale) of each primitive, MuJoCo's
    for g in range(model.ngeom):
        if model.geom_bodyid[g] not in ids.bodies:
            continue
        kind, size, pos, rot = model.geom_type[g], model.geom_size[g], data.geom_xpos[g], data.geom_xmat[g].reshape(3, 3)
        if kind == mujoco.mjtGeom.mjGEOM_CAPSULE:
            want["cylinder"].append((pos, rot, [size[0], size[0], size[1]]))
            want["sphere"] += [(pos + s * size[1] * rot[:, 2], None, [size[0]] * 3) for s in (1, -1)]
        elif kind == mujoco.mjtGeom.mjGEOM_SPHERE:
            want["sphere"].append((pos, None, [size[0]] * 3))
        elif kind == mujoco.mjtGeom.mjGEOM_BOX:
            want["box"].append((pos, rot, size))
    for kind, geoms in want.items():
        h = scene.handles[kind]
        assert len(h.batched_positions) == len(geoms)
        for k, (pos, rot, scale) in enumerate(geoms):
            assert np.allclose(h.batched_positions[k], pos, atol=1e-9)
            assert np.allclose(h.batched_scales[k], scale)
            if rot is not None:  # a sphere looks the same turned any way
                assert np.allclose(_rot(h.batched_wxyzs[k]), rot, atol=1e-9)
    feet, limbs = ({tuple(c) for c in scene.handles[k].batched_colors} for k in ("box", "cylinder"))
    assert len(feet) == 1 and not feet & limbs  # the feet (the two boxes) stand out
