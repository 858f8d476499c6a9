import numpy as np
import pytest

from pdp.character import BODY_NAMES, JOINT_NAMES
from pdp.motion.amass import SMPL_JOINTS, load_amass
from pdp.motion.clip import ClipError
from pdp.motion.io import load_any
from pdp.motion.kinematics import ForwardKinematics

B = {n: i for i, n in enumerate(BODY_NAMES)}
J = {n: i for i, n in enumerate(JOINT_NAMES)}


def synth_amass(path, frames=40, joints=52):
    """An AMASS-like SMPL-H file: standing up (global orient +90 deg about x turns SMPL's
    y-up body into the z-up world, facing -y), walking 1 m towards -y, bending the left knee."""
    poses = np.zeros((frames, 3 * joints))
    poses[:, 0] = np.pi / 2
    bend = np.linspace(0.0, 1.2, frames)
    poses[:, 3 * SMPL_JOINTS.index("l_knee")] = bend  # about SMPL's x (left) axis: flexion
    trans = np.zeros((frames, 3))
    trans[:, 1] = -np.linspace(0.0, 1.0, frames)
    trans[:, 2] = 0.95
    np.savez(path, poses=poses, trans=trans, mocap_framerate=60.0, betas=np.zeros(16), gender="neutral")
    return bend


def test_amass_npz_retargets(tmp_path):
    path = tmp_path / "walk_poses.npz"
    bend = synth_amass(path)
    clip = load_any(path)  # dispatches on the npz keys
    assert clip.fps == 60.0 and clip.num_frames == 40
    knee = -np.degrees(clip.joints[:, J["left_knee"]])
    # Our knee follows the SMPL bend (plus the small rest bend of the approximate SMPL leg).
    assert np.allclose(knee - knee[0], np.degrees(bend), atol=1.0)
    assert abs(clip.joints[:, J["right_knee"]]).max() < np.radians(10)
    pos = clip.body_pos[0]
    # Standing upright, facing -y: the left side is +x; T-pose arms at shoulder height.
    assert pos[B["neck"], 2] - pos[B["pelvis"], 2] > 0.4
    assert pos[B["left_wrist"], 0] - pos[B["left_shoulder"], 0] > 0.45
    assert abs(pos[B["left_wrist"], 2] - pos[B["left_shoulder"], 2]) < 0.05
    assert clip.root_pos[0, 1] - clip.root_pos[-1, 1] > 0.9
    assert ForwardKinematics().lowest_point(clip.qpos).min() == pytest.approx(0.0, abs=1e-9)


def test_bad_amass_files(tmp_path):
    np.savez(tmp_path / "nop.npz", trans=np.zeros((3, 3)), mocap_framerate=30.0)
    with pytest.raises(ClipError, match="nop.npz.*needs 'poses'"):
        load_amass(tmp_path / "nop.npz")
    np.savez(tmp_path / "short.npz", poses=np.zeros((3, 30)), trans=np.zeros((3, 3)), mocap_framerate=30.0)
    with pytest.raises(ClipError, match="at least 22 joints"):
        load_amass(tmp_path / "short.npz")
    (tmp_path / "junk.npz").write_bytes(b"not a zip")
    with pytest.raises(ClipError, match="junk.npz"):
        load_any(tmp_path / "junk.npz")
