"""Throughput of one environment on one core: control steps and raw mj_step calls per second."""

from __future__ import annotations

import os
import platform
import time

import mujoco
import numpy as np

from pdp.sim.env import EnvConfig, HumanoidEnv


def bench_env(*, seconds: float = 3.0, clip_name: str = "walk", seed: int = 0,
              config: EnvConfig | None = None) -> dict:
    """Step one env with the clip's next reference pose plus Gaussian noise (0.1 rad) as the
    action, resetting to a random clip time on a fall, as PPO rollouts do; then time bare
    ``mj_step`` calls on the same model and states."""
    from pdp.motion.library import MotionLibrary

    config = config or EnvConfig()
    clip = MotionLibrary.default().get(clip_name)
    rng = np.random.default_rng(seed)
    env = HumanoidEnv(config)
    dt = config.control_dt
    # Reference targets precomputed so the loop times the env, not clip interpolation.
    ref = clip.resample(1.0 / dt)
    targets = ref.joints
    noise = rng.normal(0.0, 0.1, size=(4096, targets.shape[1]))

    def run_control(budget: float) -> tuple[int, float, int]:
        steps, falls, frame = 0, 0, 0
        env.reset(clip, 0.0)
        start = time.perf_counter()
        while True:
            for _ in range(256):
                frame = (frame + 1) % len(targets)
                env.step(targets[frame] + noise[steps % len(noise)])
                steps += 1
                if env.fallen:
                    falls += 1
                    frame = int(rng.integers(len(targets)))
                    env.reset(ref, frame * dt)
            elapsed = time.perf_counter() - start
            if elapsed >= budget:
                return steps, elapsed, falls

    run_control(0.2)  # warm-up
    steps, elapsed, falls = run_control(seconds)
    control_rate = steps / elapsed

    model, data = env.model, env.data
    raw, frame = 0, 0
    env.reset(clip, 0.0)
    start = time.perf_counter()
    while time.perf_counter() - start < seconds:
        for _ in range(256):
            mujoco.mj_step(model, data)
            raw += 1
            if raw % config.substeps == 0:
                frame = (frame + 1) % len(targets)
                data.ctrl[:] = np.clip(targets[frame], *model.actuator_ctrlrange.T)
                if data.xpos[env.ids.root, 2] < config.fall_height:
                    env.reset(ref, float(rng.integers(len(targets))) * dt)
    raw_rate = raw / (time.perf_counter() - start)
    return {
        "control_steps_per_s": control_rate,
        "mj_steps_per_s": raw_rate,
        "physics_hz": 1.0 / config.physics_dt,
        "control_hz": 1.0 / config.control_dt,
        "substeps": config.substeps,
        "raw_ratio": control_rate * config.substeps / raw_rate,
        "falls": falls,
        "seconds": seconds,
        "clip": clip_name,
        "machine": f"{platform.processor() or platform.machine()}, {os.cpu_count()} cores, "
                   f"load {os.getloadavg()[0]:.2f}",
        "mujoco": mujoco.__version__,
    }


def format_table(r: dict) -> str:
    rows = [
        ("rates", f"{r['control_hz']:.0f} Hz control / {r['physics_hz']:.0f} Hz physics ({r['substeps']} substeps)"),
        ("control steps / s (1 env, 1 core)", f"{r['control_steps_per_s']:,.0f}"),
        ("raw mj_step / s", f"{r['mj_steps_per_s']:,.0f}"),
        ("physics steps in env / raw rate", f"{r['raw_ratio']:.2f}"),
        ("falls reset during the run", str(r["falls"])),
        ("machine", r["machine"]),
    ]
    w = max(len(k) for k, _ in rows)
    return "\n".join(f"{k:<{w}}  {v}" for k, v in rows)
