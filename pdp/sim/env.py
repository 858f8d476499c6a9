"""The physics environment: our character under PD control, reset from clips, pushable.

One ``step`` is one control step: the action (28 PD joint targets, rad, ``JOINT_NAMES``
order) is held for ``substeps`` physics steps. The default rates are 30 Hz control over
120 Hz physics with MuJoCo's implicitfast integrator (see README, "Rates"): the PD damping is
integrated implicitly, so 120 Hz is stable with the stiff gains, and 4 physics steps per
action keep one control step near 0.15 ms on one core.
"""

from __future__ import annotations

import dataclasses

import mujoco
import numpy as np

from pdp.character import CONTROL_DT, NUM_JOINTS, PHYSICS_DT, TOTAL_MASS, ModelIds, load_model
from pdp.motion.clip import MotionClip

GRAVITY = 9.81


def push_force(direction_rad: float, fraction: float) -> np.ndarray:
    """(2,) N: the horizontal force of a push of ``fraction`` of body weight along the world
    yaw ``direction_rad``."""
    return fraction * TOTAL_MASS * GRAVITY * np.array([np.cos(direction_rad), np.sin(direction_rad)])


@dataclasses.dataclass(frozen=True)
class EnvConfig:
    """Rates and thresholds of the environment."""

    physics_dt: float = PHYSICS_DT
    """Physics step (s)."""
    control_dt: float = CONTROL_DT
    """Control step (s); a whole multiple of physics_dt."""
    fall_height: float = 0.5
    """The character has fallen when its pelvis is below this height (m)."""

    def __post_init__(self) -> None:
        if not self.physics_dt > 0:
            raise ValueError(f"physics_dt must be positive, got {self.physics_dt}")
        ratio = self.control_dt / self.physics_dt
        if ratio < 1 or abs(ratio - round(ratio)) > 1e-6:
            raise ValueError(f"control_dt ({self.control_dt}) must be a whole multiple of physics_dt ({self.physics_dt})")

    @property
    def substeps(self) -> int:
        return int(round(self.control_dt / self.physics_dt))


@dataclasses.dataclass(frozen=True)
class FootContact:
    """A foot touching the floor: which foot and where (world, metres)."""

    foot: str  # "left" | "right"
    pos: np.ndarray


class HumanoidEnv:
    """Our character in MuJoCo, stepped at the control rate."""

    def __init__(self, config: EnvConfig | None = None) -> None:
        self.config = config = config or EnvConfig()
        self.model = load_model(timestep=config.physics_dt)
        self.data = mujoco.MjData(self.model)
        self.ids = ModelIds.of(self.model)
        self._foot_of_geom = {g: side for side, g in self.ids.foot_geoms.items()}
        self._ctrl_lo, self._ctrl_hi = self.model.actuator_ctrlrange.T.copy()
        self._push_force = np.zeros(3)
        self._push_left = 0  # physics steps of push still to apply
        self.reset()

    # ----------------------------------------------------------------------------- state
    @property
    def time(self) -> float:
        return float(self.data.time)

    @property
    def qpos(self) -> np.ndarray:
        return self.data.qpos.copy()

    @property
    def qvel(self) -> np.ndarray:
        return self.data.qvel.copy()

    def body_pos(self) -> np.ndarray:
        """(15, 3) world body positions, BODY_NAMES order."""
        return self.data.xpos[self.ids.bodies].copy()

    def body_velocity(self) -> tuple[np.ndarray, np.ndarray]:
        """(15, 3) linear velocity of each body origin and (15, 3) angular velocity, world."""
        cvel = self.data.cvel[self.ids.bodies]  # [angular, linear at the subtree centre of mass]
        arm = self.data.xpos[self.ids.bodies] - self.data.subtree_com[self.ids.root]
        return cvel[:, 3:] + np.cross(cvel[:, :3], arm), cvel[:, :3].copy()

    def com(self) -> np.ndarray:
        """(3,) world centre of mass of the character."""
        return self.data.subtree_com[self.ids.root].copy()

    @property
    def pelvis_height(self) -> float:
        return float(self.data.xpos[self.ids.root, 2])

    @property
    def fallen(self) -> bool:
        return self.pelvis_height < self.config.fall_height

    @property
    def pushing(self) -> bool:
        return self._push_left > 0

    @property
    def push_force(self) -> np.ndarray:
        """The force (N, world x y z) on the pelvis now; zero when it is not pushed."""
        return self._push_force.copy() if self._push_left > 0 else np.zeros(3)

    def push_state(self) -> dict:
        """The push in progress (for snapshots): its force (3,) and physics steps left."""
        return {"push_force": self._push_force.copy(), "push_left": int(self._push_left)}

    def set_push_state(self, state: dict) -> None:
        self._push_force = np.asarray(state["push_force"], dtype=float).copy()
        self._push_left = int(state["push_left"])

    # ----------------------------------------------------------------------------- control
    def reset(self, clip: MotionClip | None = None, time: float = 0.0) -> None:
        """Start from the clip's pose and velocities at ``time`` (s), or stand in the rest pose."""
        mujoco.mj_resetData(self.model, self.data)
        if clip is None:
            self.data.qpos[2] = 0.92  # rest pose, feet just above the floor
        else:
            self.data.qpos[:] = clip.sample_qpos(time)
            self.data.qvel[:] = clip.sample_qvel(time)
        self.data.ctrl[:] = np.clip(self.data.qpos[7:], self._ctrl_lo, self._ctrl_hi)
        self._push_left = 0
        self.data.xfrc_applied[:] = 0.0
        mujoco.mj_forward(self.model, self.data)

    def reset_to(self, qpos: np.ndarray, qvel: np.ndarray | None = None) -> None:
        """Start from an explicit state (qpos (35,), qvel (34,))."""
        mujoco.mj_resetData(self.model, self.data)
        self.data.qpos[:] = qpos
        self.data.qvel[:] = 0.0 if qvel is None else qvel
        self.data.ctrl[:] = np.clip(self.data.qpos[7:], self._ctrl_lo, self._ctrl_hi)
        self._push_left = 0
        mujoco.mj_forward(self.model, self.data)

    def push(self, force: np.ndarray, duration: float) -> None:
        """Push the pelvis with a horizontal ``force`` (N, world (x, y) or (x, y, z) with z
        ignored) for ``duration`` seconds, starting at the next step."""
        f = np.zeros(3)
        f[:2] = np.asarray(force, dtype=np.float64).reshape(-1)[:2]
        if not np.all(np.isfinite(f)) or not np.isfinite(duration) or duration < 0:
            raise ValueError(f"a push needs a finite force and a duration >= 0, got {force} for {duration} s")
        self._push_force = f
        self._push_left = int(round(duration / self.config.physics_dt))

    def push_fraction(self, direction_rad: float, fraction: float, duration: float) -> None:
        """Push horizontally along ``direction_rad`` (world yaw) with ``fraction`` of body weight."""
        self.push(push_force(direction_rad, fraction), duration)

    def step(self, action: np.ndarray) -> None:
        """Hold the PD targets ``action`` (28,) rad for one control step."""
        action = np.asarray(action, dtype=np.float64)
        if action.shape != (NUM_JOINTS,):
            raise ValueError(f"an action is {NUM_JOINTS} joint targets, got shape {action.shape}")
        np.clip(action, self._ctrl_lo, self._ctrl_hi, out=self.data.ctrl)
        n = self.config.substeps
        if self._push_left > 0:
            k = min(n, self._push_left)
            self.data.xfrc_applied[self.ids.root, :3] = self._push_force
            mujoco.mj_step(self.model, self.data, nstep=k)
            self.data.xfrc_applied[self.ids.root, :3] = 0.0
            self._push_left -= k
            n -= k
        if n:
            mujoco.mj_step(self.model, self.data, nstep=n)
        # mj_step leaves body poses at the start of its last step; refresh them (and the
        # centre of mass and body velocities) so that body_pos(), com() and body_velocity()
        # describe the state in qpos and qvel.
        mujoco.mj_kinematics(self.model, self.data)
        mujoco.mj_comPos(self.model, self.data)
        mujoco.mj_comVel(self.model, self.data)

    def contacts(self) -> list[FootContact]:
        """Feet touching the floor now (one entry per contact point)."""
        ncon = self.data.ncon
        if ncon == 0:
            return []
        geoms = self.data.contact.geom[:ncon]
        out = []
        for (g1, g2), pos in zip(geoms, self.data.contact.pos[:ncon]):
            other = g2 if g1 == self.ids.floor_geom else g1 if g2 == self.ids.floor_geom else -1
            side = self._foot_of_geom.get(int(other))
            if side is not None:
                out.append(FootContact(side, pos.copy()))
        return out
