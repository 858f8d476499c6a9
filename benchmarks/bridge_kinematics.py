"""How followable the bridges of stitched sequences are, against the clips' own frames.

Over random sequences of the library's clips (``pdp.motion.stitch.random_sequences``), per frame:
the horizontal speed of the lower foot while it is on the floor (a standing foot that slides),
and the pelvis's horizontal acceleration (how fast the reference asks to speed up or brake). A
bridge that a person could walk has values like the clips'.

    python benchmarks/bridge_kinematics.py --sequences 30 --seconds 20 --seed 90
"""

from __future__ import annotations

import argparse

import numpy as np

from pdp.motion.library import MotionLibrary
from pdp.motion.stitch import FEET, FOOT_CONTACT_M, FPS, _fk, random_sequences

CLIPS = ("walk", "run", "jump", "kick", "punch", "spin", "spinkick", "dance_a", "dance_b")
"""The standing clips (crawl stitches only with itself, getups only start a sequence)."""


def frame_measures(q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(F-1,) the lower foot's horizontal speed (m/s; NaN where it is off the floor) and (F-2,)
    the pelvis's horizontal acceleration (m/s^2) between frames."""
    fk = _fk()
    heights = fk.foot_heights(q)
    feet = fk.body_pos(q)[:, FEET, :2]
    lower = np.argmin(heights, axis=1)
    idx = np.arange(len(q) - 1)
    slide = np.linalg.norm(feet[idx + 1, lower[idx + 1]] - feet[idx, lower[idx + 1]], axis=1) * FPS
    down = (heights[idx, lower[idx + 1]] < FOOT_CONTACT_M) & (heights[idx + 1, lower[idx + 1]] < FOOT_CONTACT_M)
    slide[~down] = np.nan
    vel = np.diff(q[:, :2], axis=0) * FPS
    acc = np.linalg.norm(np.diff(vel, axis=0), axis=1) * FPS
    return slide, acc


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--sequences", type=int, default=30)
    ap.add_argument("--seconds", type=float, default=20.0)
    ap.add_argument("--seed", type=int, default=90)
    args = ap.parse_args()
    seqs = random_sequences(MotionLibrary.default(), list(CLIPS), args.sequences, seconds=args.seconds,
                            seed=args.seed)
    rows = {True: ([], []), False: ([], [])}
    for seq in seqs:
        slide, acc = frame_measures(seq.qpos)
        bridge = np.zeros(seq.num_frames, dtype=bool)
        for s in seq.segments:
            bridge[s.start:s.end] = s.bridge
        rows[True][0].append(slide[bridge[1:]])
        rows[False][0].append(slide[~bridge[1:]])
        rows[True][1].append(acc[bridge[1:-1]])
        rows[False][1].append(acc[~bridge[1:-1]])
    print(f"{args.sequences} random sequences of {args.seconds:g} s (seed {args.seed}) over {', '.join(CLIPS)}\n")
    print("| frames | standing foot's speed, median / 90th pct (m/s) | pelvis acceleration, median / 90th pct / max (m/s^2) |")
    print("|---|---|---|")
    for where, label in ((True, "bridges"), (False, "inside the clips")):
        slide = np.concatenate(rows[where][0])
        slide = slide[~np.isnan(slide)]
        acc = np.concatenate(rows[where][1])
        print(f"| {label} | {np.median(slide):.2f} / {np.percentile(slide, 90):.2f} | "
              f"{np.median(acc):.1f} / {np.percentile(acc, 90):.1f} / {acc.max():.1f} |")


if __name__ == "__main__":
    main()
