import numpy as np
import pytest

from pdp.eval import metrics as M


def _traj(t=20, j=15, seed=0):
    rng = np.random.default_rng(seed)
    return np.cumsum(rng.normal(0, 0.01, size=(t, j, 3)), axis=0) + rng.normal(size=(1, j, 3))


def test_a_perfect_rollout_has_zero_errors():
    gt = _traj()
    r = M.tracking_metrics(gt, gt)
    assert not r.failed and r.frames == 20
    assert r.g_mpjpe_mm == r.mpjpe_mm == r.vel_mm == r.acc_mm == 0.0


def test_a_constant_10cm_offset():
    gt = _traj()
    pred = gt + np.array([0.1, 0.0, 0.0])
    r = M.tracking_metrics(pred, gt)
    assert r.g_mpjpe_mm == pytest.approx(100.0)
    assert r.mpjpe_mm == pytest.approx(0.0, abs=1e-9)  # the root moved with the rest
    assert r.vel_mm == pytest.approx(0.0, abs=1e-9) and r.acc_mm == pytest.approx(0.0, abs=1e-9)
    # One body 15 cm off: root-relative error 10 mm on average over 15 bodies.
    pred2 = gt.copy()
    pred2[:, 3] += [0.0, 0.15, 0.0]
    assert M.tracking_metrics(pred2, gt).mpjpe_mm == pytest.approx(10.0)


def test_velocity_and_acceleration_errors_by_hand():
    gt = np.zeros((4, 1, 3))
    pred = np.zeros((4, 1, 3))
    pred[:, 0, 0] = [0.0, 0.001, 0.003, 0.006]  # velocities 1, 2, 3 mm/frame; accelerations 1, 1
    r = M.tracking_metrics(pred, gt)
    assert r.vel_mm == pytest.approx(2.0) and r.acc_mm == pytest.approx(1.0)


def test_a_fall_at_t_is_a_failure_at_t():
    gt = _traj()
    pred = gt.copy()
    pred[12:] += np.array([0.0, 0.0, -0.8])  # dropped 0.8 m from frame 12 on
    r = M.tracking_metrics(pred, gt)
    assert r.failed and r.fail_frame == 12 and r.frames == 12
    assert r.g_mpjpe_mm == 0.0  # errors count the frames before the failure
    s = M.summarize_tracking([r, M.tracking_metrics(gt + [0.01, 0, 0], gt)])
    assert s["success_rate"] == 0.5 and s["g_mpjpe_mm"] == pytest.approx(10.0)  # successful rollouts only
    with pytest.raises(ValueError, match="T, J, 3"):
        M.tracking_metrics(gt[0], gt[0])


def test_push_success_and_fpc():
    assert M.push_success(None, 1.0)
    assert not M.push_success(5.0, 1.0)
    assert M.push_success(7.5, 1.0)
    contacts = np.array([[0.1, 0.2], [0.5, -0.3]])
    assert M.foot_placement_correctness(contacts, contacts) == 0.0
    assert M.foot_placement_correctness([[0.0, 0.0]], [[3.0, 4.0], [10.0, 0.0]]) == pytest.approx(5.0)
    with pytest.raises(ValueError, match="at least one contact"):
        M.foot_placement_correctness(np.zeros((0, 2)), contacts)


def test_coverage_charges_a_policy_that_lands_on_one_mode_of_a_two_mode_truth():
    """The truth steps short (0 m) half the time and long (1 m) half the time: a policy that
    always lands short has a small FPC (each of its landings is near a truth landing) but a large
    coverage error (the long landings have none near), and one that lands like the truth has
    both small."""
    from pdp.eval.runner import placement_coverage

    truth = np.array([[0.0, 0.0], [0.02, 0.0], [1.0, 0.0], [1.04, 0.0]])
    collapsed = np.array([[0.01, 0.0]] * 4)
    varied = np.array([[0.01, 0.0], [0.0, 0.01], [1.02, 0.0], [1.0, 0.01]])
    assert M.foot_placement_correctness(collapsed, truth) == pytest.approx(0.01)
    assert M.foot_placement_coverage(collapsed, truth) == pytest.approx((0.01 + 0.01 + 0.99 + 1.03) / 4)
    assert M.foot_placement_coverage(varied, truth) < 0.02
    # Per push condition, in mm; a condition the policy never landed in is left out.
    assert placement_coverage({(0.0, 0.15): collapsed}, {(0.0, 0.15): truth, (90.0, 0.15): truth}) == \
        pytest.approx(1000 * (0.01 + 0.01 + 0.99 + 1.03) / 4)
