"""Why 120 Hz physics: PD playback of reference clips at several physics rates (30 Hz control).

The time until the character falls when its PD targets simply follow the reference measures
how much the integration error changes the motion; it should not depend on the rate once the
rate is high enough. Also prints control steps/s on one core at each rate.

    python benchmarks/physics_rate.py
"""

from __future__ import annotations

import time

import mujoco
import numpy as np

from pdp.character import CONTROL_DT
from pdp.motion.library import MotionLibrary
from pdp.sim import EnvConfig, HumanoidEnv

CLIPS = ("walk", "run", "dance_a", "kick")
STARTS = 6


def time_to_fall(env: HumanoidEnv, clip, t0: float, limit: int = 300) -> tuple[float, int]:
    """Seconds until the fall, and how many MuJoCo instability warnings the rollout raised."""
    env.reset(clip, t0)
    steps = 0
    while not env.fallen and steps < limit:
        env.step(clip.sample_qpos(env.time + env.config.control_dt)[7:])
        steps += 1
    return steps * env.config.control_dt, int(env.data.warning[mujoco.mjtWarning.mjWARN_BADQACC].number)


def steps_per_second(env: HumanoidEnv, clip, n: int = 2000) -> float:
    env.reset(clip, 0.0)
    start = time.perf_counter()
    for i in range(n):
        env.step(clip.joints[i % clip.num_frames])
        if env.fallen:
            env.reset(clip, 0.0)
    return n / (time.perf_counter() - start)


def main() -> None:
    lib = MotionLibrary.default()
    header = f"{'physics':>8} " + " ".join(f"{c:>9}" for c in CLIPS) + f" {'unstable':>9} {'steps/s':>9}"
    print("mean time to fall (s) under PD playback, 30 Hz control, "
          f"{STARTS} start times per clip\n{header}")
    for hz in (60, 120, 240, 480):
        cfg = EnvConfig(physics_dt=1.0 / hz, control_dt=CONTROL_DT)
        env = HumanoidEnv(cfg)
        falls, unstable = [], 0
        for name in CLIPS:
            clip = lib.get(name)
            runs = [time_to_fall(env, clip, t) for t in np.linspace(0, clip.duration, STARTS, endpoint=False)]
            falls.append(np.mean([r[0] for r in runs]))
            unstable += sum(r[1] > 0 for r in runs)
        rate = steps_per_second(env, lib.get("walk"))
        print(f"{hz:>6} Hz " + " ".join(f"{f:9.2f}" for f in falls) + f" {unstable:>9} {rate:9.0f}")


if __name__ == "__main__":
    main()
