import numpy as np
import pytest

from pdp.character import CONTROL_DT, TOTAL_MASS
from pdp.motion.library import MotionLibrary
from pdp.sim import EnvConfig, HumanoidEnv


@pytest.fixture(scope="module")
def walk():
    return MotionLibrary.default().get("walk")


def test_reset_to_a_clip_frame(walk):
    env = HumanoidEnv()
    env.reset(walk, 0.4)
    assert np.allclose(env.qpos, walk.sample_qpos(0.4))
    assert np.allclose(env.qvel, walk.sample_qvel(0.4))
    assert np.allclose(env.body_pos(), walk.sample_body_pos(0.4), atol=1e-9)


def test_step_is_one_control_period_of_several_physics_steps(walk):
    env = HumanoidEnv()
    assert env.config.substeps == 4 and env.config.control_dt == CONTROL_DT
    env.reset(walk, 0.0)
    t0 = env.time
    for k in range(3):
        env.step(walk.sample_qpos(t0 + (k + 1) * CONTROL_DT)[7:])
    assert env.time == pytest.approx(t0 + 3 * CONTROL_DT)
    with pytest.raises(ValueError, match="28 joint targets"):
        env.step(np.zeros(5))
    with pytest.raises(ValueError, match="whole multiple"):
        EnvConfig(physics_dt=0.01, control_dt=0.025)


def _rollout(env, walk, steps, push=None):
    env.reset(walk, 0.0)
    for k in range(steps):
        if push is not None and k == 2:
            env.push(*push)
        env.step(walk.sample_qpos(env.time + CONTROL_DT)[7:])
    return env.body_pos()[0]


def test_a_push_moves_the_pelvis_along_the_force(walk):
    env = HumanoidEnv()
    free = _rollout(env, walk, 15)
    weight = TOTAL_MASS * 9.81
    pushed = _rollout(env, walk, 15, push=(np.array([0.0, 0.15 * weight]), 0.3))
    assert pushed[1] - free[1] > 0.04  # pushed towards +y
    assert abs(pushed[0] - free[0]) < abs(pushed[1] - free[1])
    with pytest.raises(ValueError, match="finite force"):
        env.push(np.array([np.nan, 0.0]), 0.3)


def test_push_ends_after_its_duration(walk):
    env = HumanoidEnv()
    env.reset(walk, 0.0)
    env.push_fraction(0.0, 0.1, duration=0.1)
    steps = 0
    while env.pushing:
        env.step(walk.sample_qpos(env.time + CONTROL_DT)[7:])
        steps += 1
    assert steps == 3  # 0.1 s at 30 Hz
    assert not env.data.xfrc_applied.any()


def test_contacts_and_fall_flag(walk):
    env = HumanoidEnv()
    env.reset(walk, 0.0)
    env.step(walk.sample_qpos(CONTROL_DT)[7:])
    contacts = env.contacts()
    assert contacts and {c.foot for c in contacts} <= {"left", "right"}
    for c in contacts:
        assert abs(c.pos[2]) < 0.02
    assert not env.fallen
    # Limp joints (targets fixed at zero, a strong push): the character falls.
    env.push(np.array([400.0, 0.0]), 0.5)
    for _ in range(90):
        env.step(np.zeros(28))
    assert env.fallen and env.pelvis_height < 0.5


def test_noisy_actions_on_a_fast_clip_stay_numerically_stable():
    import mujoco

    clip = MotionLibrary.default().get("spinkick").resample(30.0)
    env = HumanoidEnv()
    rng = np.random.default_rng(0)
    for _ in range(20):
        f = int(rng.integers(clip.num_frames))
        env.reset(clip, f / clip.fps)
        for _ in range(45):
            f = (f + 1) % clip.num_frames
            env.step(clip.joints[f] + rng.normal(0.0, 0.3, 28))
            assert env.data.warning[mujoco.mjtWarning.mjWARN_BADQACC].number == 0
            assert np.abs(env.qvel).max() < 100.0
            if env.fallen:
                break


def test_body_velocities_match_finite_differences(walk):
    env = HumanoidEnv()
    env.reset(walk, 0.3)
    env.step(walk.sample_qpos(env.time + CONTROL_DT)[7:])
    lin, ang = env.body_velocity()
    p0, q0 = env.body_pos(), env.data.xquat[env.ids.bodies].copy()
    import mujoco

    h = 1e-4  # integrate the current velocities for a tiny time, no forces
    qpos = env.data.qpos.copy()
    mujoco.mj_integratePos(env.model, qpos, env.data.qvel, h)
    env.data.qpos[:] = qpos
    mujoco.mj_kinematics(env.model, env.data)
    assert np.allclose((env.body_pos() - p0) / h, lin, atol=1e-2)
    from pdp.motion.rotations import angular_velocity

    assert np.allclose(angular_velocity(env.data.xquat[env.ids.bodies], q0, h), ang, atol=1e-2)
