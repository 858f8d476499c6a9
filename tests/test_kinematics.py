import mujoco
import numpy as np
from scipy.spatial.transform import Rotation

from pdp.character import BALL_JOINTS, BODY_NAMES, JOINT_NAMES, load_model
from pdp.motion.kinematics import ForwardKinematics, hinges_from_local, local_from_hinges

B = {n: i for i, n in enumerate(BODY_NAMES)}
J = {n: i for i, n in enumerate(JOINT_NAMES)}


def rest_qpos(z=1.0):
    q = np.zeros(35)
    q[2], q[3] = z, 1.0
    return q


def test_forward_kinematics_against_a_hand_computed_pose():
    q = rest_qpos()
    q[7 + J["left_knee"]] = -np.pi / 2  # knee flexion: the shin swings backwards (-x)
    q[7 + J["right_elbow"]] = np.pi / 2  # elbow flexion: the forearm swings forwards (+x)
    pos = ForwardKinematics().body_pos(q)[0]
    hip = np.array([0.0, 0.084887, 1.0])
    assert np.allclose(pos[B["left_hip"]], hip, atol=1e-9)
    assert np.allclose(pos[B["left_knee"]], hip + [0, 0, -0.421546], atol=1e-9)
    assert np.allclose(pos[B["left_ankle"]], hip + [-0.40987, 0, -0.421546], atol=1e-9)
    shoulder = np.array([-0.02405, -0.18311, 1.0 + 0.236151 + 0.2435])
    elbow = shoulder + [0, 0, -0.274788]
    assert np.allclose(pos[B["right_elbow"]], elbow, atol=1e-9)
    assert np.allclose(pos[B["right_wrist"]], elbow + [0.258947, 0, 0], atol=1e-9)


def test_root_rotation_moves_the_whole_body():
    q = rest_qpos()
    q[3:7] = [np.cos(np.pi / 4), 0, 0, np.sin(np.pi / 4)]  # 90 deg yaw: facing +y
    pos = ForwardKinematics().body_pos(q)[0]
    # The left hip (+y at rest) is now at -x.
    assert np.allclose(pos[B["left_hip"]], [-0.084887, 0, 1.0], atol=1e-9)


def test_hinge_angles_compose_like_mujoco():
    rng = np.random.default_rng(0)
    joints = rng.uniform(-0.8, 0.8, size=(5, len(JOINT_NAMES)))
    local = local_from_hinges(joints)
    m = load_model()
    d = mujoco.MjData(m)
    for k in range(5):
        d.qpos[:] = rest_qpos()
        d.qpos[7:] = joints[k]
        mujoco.mj_kinematics(m, d)
        for body in BALL_JOINTS:
            bid = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, body)
            parent = m.body_parentid[bid]
            rel = Rotation.from_quat(d.xquat[parent][[1, 2, 3, 0]]).inv() * Rotation.from_quat(d.xquat[bid][[1, 2, 3, 0]])
            assert (rel * local[body][k].inv()).magnitude() < 1e-9, body
    assert np.allclose(hinges_from_local(local), joints, atol=1e-9)
