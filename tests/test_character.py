import mujoco
import numpy as np

from pdp.character import (BODY_NAMES, FOOT_GEOMS, JOINT_NAMES, NUM_JOINTS, TOTAL_MASS, ModelIds,
                           load_model, mjcf)


def test_model_compiles_with_the_deepmimic_skeleton():
    m = mujoco.MjModel.from_xml_string(mjcf())
    assert m.nbody == 1 + len(BODY_NAMES) == 16
    assert m.njnt == 1 + NUM_JOINTS and NUM_JOINTS == 28
    assert m.jnt_type[0] == mujoco.mjtJoint.mjJNT_FREE
    assert all(m.jnt_type[j] == mujoco.mjtJoint.mjJNT_HINGE for j in range(1, m.njnt))
    assert m.nq == 35 and m.nv == 34 and m.nu == 28
    assert [m.joint(j).name for j in range(1, m.njnt)] == list(JOINT_NAMES)


def test_mass_is_human_like_and_inertia_comes_from_geoms():
    m = load_model()
    assert 45.0 <= TOTAL_MASS <= 75.0
    assert abs(m.body_subtreemass[1] - TOTAL_MASS) < 1e-9
    ids = ModelIds.of(m)
    masses = dict(zip(BODY_NAMES, m.body_mass[ids.bodies]))
    # Trunk heavier than a thigh, a thigh heavier than a shin, a shin heavier than a foot.
    assert masses["chest"] > masses["left_hip"] > masses["left_knee"] > masses["left_ankle"]
    assert np.all(m.body_inertia[ids.bodies] > 0)


def test_pd_position_actuators_with_limits():
    m = load_model()
    for a in range(m.nu):
        assert m.actuator_trntype[a] == mujoco.mjtTrn.mjTRN_JOINT
        kp = m.actuator_gainprm[a, 0]
        assert kp > 0 and m.actuator_biasprm[a, 1] == -kp and m.actuator_biasprm[a, 2] < 0  # kp, kd
        assert m.actuator_forcelimited[a]
        j = m.actuator_trnid[a, 0]
        assert np.allclose(m.actuator_ctrlrange[a], m.jnt_range[j])
    assert np.all(m.jnt_limited[1:])


def test_box_feet_and_no_self_collision():
    m = load_model()
    ids = ModelIds.of(m)
    for side, name in FOOT_GEOMS.items():
        assert m.geom_type[ids.foot_geoms[side]] == mujoco.mjtGeom.mjGEOM_BOX, name
    body = [g for g in range(m.ngeom) if m.geom_bodyid[g] != 0]
    for i in body:
        for j in body:
            assert not (m.geom_contype[i] & m.geom_conaffinity[j]), (i, j)
    # ... but every body geom collides with the floor.
    assert all(m.geom_contype[g] & m.geom_conaffinity[ids.floor_geom] for g in body)


def test_every_pd_spring_is_stable_at_the_physics_rate():
    # implicitfast integrates damping implicitly but the PD spring explicitly:
    # sqrt(kp / inertia) * dt must stay well below 2 for every hinge.
    m = load_model()
    d = mujoco.MjData(m)
    d.qpos[2], d.qpos[3] = 1.0, 1.0
    mujoco.mj_forward(m, d)
    full = np.zeros((m.nv, m.nv))
    mujoco.mj_fullM(m, d, full)
    kp = m.actuator_gainprm[: m.nu, 0]
    assert np.max(np.sqrt(kp / np.diag(full)[6:]) * m.opt.timestep) <= 0.75
