"""Our threaded stepper (``TrackingSim``: one ``HumanoidEnv`` per character, chunks of them in a
thread pool, ``mj_step`` releasing the GIL) against ``mjbatch`` (one C++ thread pool over a
batch of simulations), on the same model, states and PD targets.

``mjbatch`` pins its own MuJoCo (0.1.4: ``mujoco==3.14.0``), not the project's, so run this in a
separate environment that has both and this checkout on the path:

    python -m venv /tmp/mjb && /tmp/mjb/bin/pip install mjbatch scipy
    PYTHONPATH=. /tmp/mjb/bin/python benchmarks/batched_stepper.py --envs 64 --steps 300

Without ``mjbatch`` it times our stepper alone. It prints one table: control steps per second
(every env's steps together) for each stepper and thread count.
"""

from __future__ import annotations

import argparse
import os
import time
from concurrent.futures import ThreadPoolExecutor

import mujoco
import numpy as np

from pdp.motion.library import MotionLibrary
from pdp.sim.env import HumanoidEnv


def _targets(steps: int, n: int, seed: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The walk's poses at n random times (start states) and the next ``steps`` poses of each
    plus 0.1 rad of noise (PD targets), as a tracking rollout steps them."""
    clip = MotionLibrary.default().get("walk").resample(30.0)
    rng = np.random.default_rng(seed)
    start = rng.integers(len(clip.joints), size=n)
    frames = (start[None] + np.arange(1, steps + 1)[:, None]) % len(clip.joints)
    targets = clip.joints[frames] + rng.normal(0.0, 0.1, size=(steps, n, clip.joints.shape[1]))
    return clip.qpos[start], clip.qvel[start], targets


def ours(qpos, qvel, targets, threads: int) -> float:
    envs = [HumanoidEnv() for _ in range(len(qpos))]
    for e, q, v in zip(envs, qpos, qvel):
        e.reset_to(q, v)
    chunks = np.array_split(np.arange(len(envs)), threads)
    pool = ThreadPoolExecutor(threads) if threads > 1 else None

    def run(idx, a):
        for i in idx:
            envs[i].step(a[i])

    start = time.perf_counter()
    for a in targets:
        if pool is None:
            run(chunks[0], a)
        else:
            list(pool.map(run, chunks, [a] * len(chunks)))
    seconds = time.perf_counter() - start
    if pool is not None:
        pool.shutdown()
    return targets.shape[0] * targets.shape[1] / seconds


def batched(qpos, qvel, targets, threads: int) -> float | None:
    try:
        from mjbatch import Batch
    except ImportError:
        return None
    env = HumanoidEnv()
    batch = Batch(env.model, num_sims=len(qpos), num_threads=threads)
    q, v, ctrl = batch.bind("qpos"), batch.bind("qvel"), batch.bind("ctrl")
    batch.reset()
    q[:], v[:] = qpos, qvel
    lo, hi = env.model.actuator_ctrlrange.T
    substeps = env.config.substeps
    start = time.perf_counter()
    for a in targets:
        ctrl[:] = np.clip(a, lo, hi)
        batch.step(nstep=substeps)
    return targets.shape[0] * targets.shape[1] / (time.perf_counter() - start)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--envs", type=int, default=64)
    p.add_argument("--steps", type=int, default=300, help="control steps of every env")
    p.add_argument("--repeats", type=int, default=3, help="the best of this many runs is reported")
    p.add_argument("--seed", type=int, default=0)
    args = p.parse_args()
    qpos, qvel, targets = _targets(args.steps, args.envs, args.seed)
    print(f"mujoco {mujoco.__version__}, {os.cpu_count()} CPUs, {args.envs} envs x {args.steps} control steps, "
          f"load average {os.getloadavg()[0]:.2f} at the start")
    print("| stepper | threads | control steps/s (best of %d) |" % args.repeats)
    print("|---|---|---|")
    for threads in (1, 2):
        for name, fn in (("ours (TrackingSim threads)", ours), ("mjbatch", batched)):
            rates = [fn(qpos, qvel, targets, threads) for _ in range(args.repeats)]
            if rates[0] is None:
                print(f"| {name} | {threads} | mjbatch is not installed |")
                continue
            print(f"| {name} | {threads} | {max(rates):,.0f} |")


if __name__ == "__main__":
    main()
