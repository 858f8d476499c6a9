"""The text-to-motion judge: which library clip does a rollout perform?

A motion is described frame by frame in the character frame (body positions relative to the
pelvis, rotated by its heading), plus the pelvis height, its horizontal speed along and across
the heading, and its turning rate, at 10 Hz. A rollout is labelled with the library clip whose
features match some stretch of it best under subsequence dynamic time warping (the clip may
start anywhere in the rollout and be played faster or slower within a band), normalized by
the clip's length. A prompt succeeds when the label is one of the clips the prompt names
(``MotionLibrary.find``). Validated on the reference clips themselves (``judge_library``).
"""

from __future__ import annotations

import dataclasses

import numpy as np

from pdp.character import CONTROL_DT, CONTROL_HZ
from pdp.motion.clip import MotionClip
from pdp.motion.library import MotionLibrary
from pdp.motion.rotations import heading_mat

RATE_HZ = 10.0
MAX_WARP = 2.0  # a clip may be matched at up to 2x faster or slower


def motion_features(body_pos: np.ndarray, root_quat: np.ndarray, fps: float) -> np.ndarray:
    """(T', F) features at RATE_HZ of a motion given as body positions (T, 15, 3) and pelvis
    orientations (T, 4) at ``fps``."""
    step = max(1, int(round(fps / RATE_HZ)))
    pos, quat = np.asarray(body_pos)[::step], np.asarray(root_quat)[::step]
    dt = step / fps
    h = heading_mat(quat)
    local = np.einsum("nji,nbj->nbi", h, pos - pos[:, :1])[:, 1:].reshape(len(pos), -1)
    vel = np.gradient(pos[:, 0], dt, axis=0) if len(pos) > 1 else np.zeros((1, 3))
    v_local = np.einsum("nji,nj->ni", h, vel)[:, :2]
    yaw = np.unwrap(np.arctan2(h[:, 1, 0], h[:, 0, 0]))
    turn = np.gradient(yaw, dt)[:, None] if len(yaw) > 1 else np.zeros((1, 1))
    return np.concatenate([local, pos[:, :1, 2], 0.3 * v_local, 0.3 * turn], axis=1)


def clip_features(clip: MotionClip, *, cycles: int = 1) -> np.ndarray:
    t = np.arange(0.0, clip.duration * cycles + 1e-9, CONTROL_DT)
    q = clip.sample_qpos(t)
    return motion_features(clip.sample_body_pos(t), q[:, 3:7], CONTROL_HZ)


def subsequence_dtw(query: np.ndarray, series: np.ndarray) -> float:
    """Mean per-query-frame cost of the best warping of ``query`` (n, F) onto any stretch of
    ``series`` (m, F), each step advancing the series by 0, 1 or 2 frames."""
    n, m = len(query), len(series)
    cost = np.linalg.norm(query[:, None] - series[None], axis=-1)
    acc = np.full((n, m), np.inf)
    acc[0] = cost[0]  # free start anywhere in the series
    for i in range(1, n):
        prev = acc[i - 1]
        best = prev.copy()  # stay (series advances 0)
        best[1:] = np.minimum(best[1:], prev[:-1])
        best[2:] = np.minimum(best[2:], prev[:-2])
        acc[i] = cost[i] + best
    return float(acc[-1].min() / n)


@dataclasses.dataclass
class Judge:
    """Nearest library clip by subsequence DTW."""

    names: list[str]
    templates: list[np.ndarray]

    @classmethod
    def from_library(cls, library: MotionLibrary | None = None) -> Judge:
        """Templates: every clip and its left/right mirror (a left kick is still a kick)."""
        library = library or MotionLibrary.default()
        names, templates = [], []
        for n in library.names():
            for clip in (library.get(n), library.get(n).mirrored()):
                names.append(n)
                templates.append(clip_features(clip))
        return cls(names, templates)

    def scores(self, features: np.ndarray) -> dict[str, float]:
        """Best (lowest) matching cost per clip name."""
        out: dict[str, float] = {}
        for name, tpl in zip(self.names, self.templates):
            # A rollout shorter than the clip is matched against the clip's best stretch instead.
            cost = subsequence_dtw(tpl, features) if len(features) >= len(tpl) / MAX_WARP else \
                subsequence_dtw(features, tpl)
            out[name] = min(cost, out.get(name, np.inf))
        return out

    def classify(self, features: np.ndarray) -> str:
        s = self.scores(features)
        return min(s, key=s.get)


def warped_features(clip: MotionClip, speed: float, start: float) -> np.ndarray:
    """Features of the clip played ``speed`` times as fast from phase ``start`` in [0, 1)."""
    span = clip.duration * (2 if clip.loop else 1)
    t0 = start * clip.duration if clip.loop else 0.0
    t = t0 + np.arange(0.0, span / speed + 1e-9, CONTROL_DT) * speed
    q = clip.sample_qpos(t)
    return motion_features(clip.sample_body_pos(t), q[:, 3:7], CONTROL_HZ)


def judge_library(judge: Judge, library: MotionLibrary | None = None, *, speeds=(1.0,), seed: int = 0) -> dict:
    """Classify each library clip played at each speed (cyclic clips for two cycles from a
    random phase) and return the accuracy and the confusion matrix (rows: truth, columns:
    label, in ``names`` order)."""
    library = library or MotionLibrary.default()
    rng = np.random.default_rng(seed)
    names = list(dict.fromkeys(judge.names))
    idx = {n: i for i, n in enumerate(names)}
    conf = np.zeros((len(names), len(names)), dtype=int)
    for name in names:
        for speed in speeds:
            label = judge.classify(warped_features(library.get(name), speed, float(rng.uniform()) if speed != 1.0 else 0.0))
            conf[idx[name], idx[label]] += 1
    return {"accuracy": float(np.trace(conf) / conf.sum()), "confusion": conf.tolist(), "names": names}
