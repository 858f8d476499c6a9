import numpy as np
from scipy.spatial.transform import Rotation

from pdp.character import BALL_JOINTS, JOINT_NAMES
from pdp.motion.deepmimic import default_clip_path, load_deepmimic
from pdp.motion.kinematics import local_from_hinges
from pdp.motion.library import MotionLibrary
from pdp.motion.loops import MAX_CHANGE_DEG, close_winding_joints
from pdp.sim.env import HumanoidEnv

SHOULDER = [JOINT_NAMES.index(h) for h in BALL_JOINTS["right_shoulder"]]


def _change_deg(a: Rotation, b: Rotation) -> np.ndarray:
    return np.degrees((a * b.inv()).magnitude())


def test_dance_a_loops_with_its_right_arm_windmilling(monkeypatch):
    from pdp.expert.train import reference_problems
    from pdp.motion import clip as clip_module

    path = default_clip_path("dance_a")
    clip = load_deepmimic(path)
    monkeypatch.setattr(clip_module, "close_winding_joints", lambda joints: (joints, {}))
    winding = load_deepmimic(path)  # the hinge paths that follow the file's rotations continuously
    assert any("360 deg" in p and "right_shoulder_x" in p for p in reference_problems(winding))

    assert reference_problems(clip) == []  # inside the joint ranges, no jump at the loop's seam
    lo, hi = HumanoidEnv().model.actuator_ctrlrange.T
    assert np.all(clip.joints >= lo - 1e-9) and np.all(clip.joints <= hi + 1e-9)
    np.testing.assert_allclose(clip.joints[-1], clip.joints[0], atol=1e-9)
    # Only the right shoulder's angles change, and its rotations only near gimbal lock.
    changed = np.abs(clip.joints - winding.joints).max(axis=0) > 1e-9
    assert set(np.flatnonzero(changed)) == set(SHOULDER)
    now, before = local_from_hinges(clip.joints), local_from_hinges(winding.joints)
    change = _change_deg(now["right_shoulder"], before["right_shoulder"])
    assert change.max() < 15.0 and np.mean(change > 5.0) < 0.15 and np.median(change) < 1.0


def test_loops_that_close_or_pass_far_from_gimbal_lock_keep_their_angles():
    walk = MotionLibrary.default().get("walk").joints
    same, changed = close_winding_joints(walk)
    assert changed == {} and np.array_equal(same, walk)
    # An arm that windmills about the forward axis alone: its middle hinge stays at 0, 90 deg
    # from gimbal lock, so a closed path would bend the arm far from the clip.
    t = np.linspace(0.0, 1.0, 90)
    far = np.zeros((len(t), len(JOINT_NAMES)))
    far[:, SHOULDER[0]] = -2 * np.pi * t
    same, changed = close_winding_joints(far)
    assert changed == {} and np.array_equal(same, far)
    assert MAX_CHANGE_DEG < 90.0
