"""The paper's metrics as pure functions on trajectories (positions in metres, world frame).

Tracking (as PHC evaluates): a rollout fails at the first frame where the mean distance
between its bodies and the reference's exceeds 0.5 m. Errors are means over bodies and frames
in millimetres: global MPJPE on world positions, root-relative MPJPE after subtracting each
frame's root (body 0), velocity error on first differences (mm/frame) and acceleration error
on second differences (mm/frame^2). ``summarize_tracking`` averages the errors over the
successful rollouts, as PHC reports them, and the success rate over all rollouts.

Perturbation: a push trial succeeds when the character does not fall within 6 s after the
push. FPC (foot placement correctness) is the mean, over trials, of the distance from the
first foot contact after the push to the nearest ground-truth contact of the same push
condition.
"""

from __future__ import annotations

import dataclasses

import numpy as np

FAIL_DISTANCE = 0.5
RECOVERY_WINDOW_S = 6.0
FALL_HEIGHT = 0.5
FALL_MIN_S = 0.5
"""A fall: the pelvis below FALL_HEIGHT, where the reference's is above it, for this long (a
getup's reference lies on the floor at first, and the character rises a few frames behind it)."""


def down(pelvis_z, ref_pelvis_z):
    """The pelvis below FALL_HEIGHT where the reference's is not (arrays or floats)."""
    return (pelvis_z < FALL_HEIGHT) & (ref_pelvis_z >= FALL_HEIGHT)


def fall_time(pelvis_z: np.ndarray, ref_pelvis_z: np.ndarray, dt: float) -> float | None:
    """When the character fell (the start of the first FALL_MIN_S-long stretch of frames
    ``down``, or one that lasts to the episode's end), or None."""
    down_now = down(pelvis_z, ref_pelvis_z)
    need = max(1, round(FALL_MIN_S / dt))
    run = 0
    for i, d in enumerate(down_now):
        run = run + 1 if d else 0
        if run == need or (d and i == len(down_now) - 1):
            return float((i - run + 1) * dt)
    return None


@dataclasses.dataclass(frozen=True)
class TrackingResult:
    failed: bool
    fail_frame: int | None
    g_mpjpe_mm: float
    mpjpe_mm: float
    vel_mm: float
    acc_mm: float
    frames: int


def failure_frame(pred: np.ndarray, gt: np.ndarray, threshold: float = FAIL_DISTANCE) -> int | None:
    """First frame (T, J, 3) where the mean body distance exceeds ``threshold``, or None."""
    d = np.linalg.norm(pred - gt, axis=-1).mean(-1)
    over = np.flatnonzero(d > threshold)
    return int(over[0]) if len(over) else None


def g_mpjpe(pred: np.ndarray, gt: np.ndarray) -> float:
    return float(1000.0 * np.linalg.norm(pred - gt, axis=-1).mean())


def mpjpe(pred: np.ndarray, gt: np.ndarray) -> float:
    return g_mpjpe(pred - pred[:, :1], gt - gt[:, :1])


def velocity_error(pred: np.ndarray, gt: np.ndarray) -> float:
    if len(pred) < 2:
        return 0.0
    return g_mpjpe(np.diff(pred, axis=0), np.diff(gt, axis=0))


def acceleration_error(pred: np.ndarray, gt: np.ndarray) -> float:
    if len(pred) < 3:
        return 0.0
    return g_mpjpe(np.diff(pred, n=2, axis=0), np.diff(gt, n=2, axis=0))


def tracking_metrics(pred: np.ndarray, gt: np.ndarray, threshold: float = FAIL_DISTANCE) -> TrackingResult:
    """Metrics of one rollout (T, J, 3) against its reference, over the frames before a failure."""
    pred, gt = np.asarray(pred, dtype=np.float64), np.asarray(gt, dtype=np.float64)
    if pred.shape != gt.shape or pred.ndim != 3:
        raise ValueError(f"pred and gt must both be (T, J, 3), got {pred.shape} and {gt.shape}")
    fail = failure_frame(pred, gt, threshold)
    end = len(pred) if fail is None else fail
    p, g = pred[:end], gt[:end]
    if end == 0:
        return TrackingResult(True, 0, float("nan"), float("nan"), float("nan"), float("nan"), 0)
    return TrackingResult(fail is not None, fail, g_mpjpe(p, g), mpjpe(p, g), velocity_error(p, g),
                          acceleration_error(p, g), end)


def summarize_tracking(results: list[TrackingResult]) -> dict:
    """Success rate over all rollouts; errors averaged (frame-weighted) over the successful ones."""
    ok = [r for r in results if not r.failed]
    out = {"success_rate": len(ok) / max(1, len(results)), "rollouts": len(results)}
    for key in ("g_mpjpe_mm", "mpjpe_mm", "vel_mm", "acc_mm"):
        frames = sum(r.frames for r in ok)
        out[key] = float(sum(getattr(r, key) * r.frames for r in ok) / frames) if frames else float("nan")
    return out


def push_success(fall_time: float | None, push_time: float, window: float = RECOVERY_WINDOW_S) -> bool:
    """No fall within ``window`` seconds after the push (a fall before the push also fails)."""
    return fall_time is None or fall_time > push_time + window


def foot_placement_correctness(first_contacts: np.ndarray, ground_truth: np.ndarray) -> float:
    """Mean over trials (N, 2 or 3) of the distance (m) to the nearest ground-truth contact (M, ...)."""
    a = np.atleast_2d(np.asarray(first_contacts, dtype=np.float64))
    b = np.atleast_2d(np.asarray(ground_truth, dtype=np.float64))
    if len(a) == 0 or len(b) == 0:
        raise ValueError("FPC needs at least one contact on each side")
    d = np.linalg.norm(a[:, None] - b[None], axis=-1)
    return float(d.min(axis=1).mean())


def foot_placement_coverage(first_contacts: np.ndarray, ground_truth: np.ndarray) -> float:
    """The other direction of FPC: the mean over ground-truth contacts (M, ...) of the distance (m)
    to the nearest of the policy's (N, ...). FPC alone rewards a policy that always lands on one
    mode of the truth; a policy that leaves a mode of the truth unvisited pays for it here."""
    return foot_placement_correctness(ground_truth, first_contacts)
