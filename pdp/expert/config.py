"""An expert's training run as one config: the network, PPO, and the three settings of its task
(how its simulator tracks, the reward weights, the training curriculum)."""

from __future__ import annotations

import dataclasses

from pdp.expert import ppo
from pdp.expert.curriculum import CurriculumConfig
from pdp.runs import setting_differences
from pdp.sim.terms import RewardWeights
from pdp.sim.tracking import DEFAULT_ACTION_SCALE, PushConfig, TrackingConfig


@dataclasses.dataclass(frozen=True)
class ExpertConfig:
    """An expert's training run."""

    clips: tuple[str, ...] = ("walk",)
    """Library clips the expert tracks."""
    num_envs: int = 64
    """Environments stepped together."""
    steps_per_iter: int = 64
    """Control steps per env per PPO iteration."""
    total_samples: int = 20_000_000
    """Stop after this many environment steps."""
    hidden: tuple[int, ...] = (256, 256)
    log_std_init: float = -1.2
    min_std: float = 0.2
    """Floor of the exploration noise (policy action units; x action_scale = rad). The expert
    trains under at least the noise that data collection adds, so it stays up under it."""
    action_scale: float = DEFAULT_ACTION_SCALE
    """PD target = reference + action_scale * action (rad)."""
    ppo: ppo.PPOConfig = ppo.PPOConfig()
    tracking: TrackingConfig = TrackingConfig()
    rewards: RewardWeights = RewardWeights()
    curriculum: CurriculumConfig = CurriculumConfig()
    sequences: int = 0
    """Random stitched sequences over ``clips`` (``pdp.motion.stitch``) the run tracks beside the
    clips themselves, so it learns the transitions between them (the universal tracker); 0: the
    clips alone."""
    sequence_seconds: float = 20.0
    """Length of each stitched sequence (s)."""
    sequence_seed: int = 1
    """Sequence i is drawn with seed ``sequence_seed * 100_000 + i``, the scheme of ``pdp
    eval-expert --stitched`` (whose ``--seed`` then names a set the run never tracked)."""
    critic_warmup: int = 0
    """Iterations at the start of the run that train the critic alone (the actor stays as it
    is), at the top of ``ppo.lr_range``; the actor then starts at ``ppo.lr``. A warm start whose
    critic never learnt this task's values (a distilled student) would otherwise follow the
    advantages of a random critic."""
    demos: tuple[str, ...] = ()
    """Demonstration files (``pdp.expert.demos``) cloned with weight ``ppo.demo_coef``; a run
    keeps them in its checkpoint, so a resume does not read the files again."""
    threads: int = 2
    seed: int = 0
    checkpoint_every_s: float = 180.0

    def __post_init__(self) -> None:
        if not self.clips:
            raise ValueError("clips: name at least one clip")
        for field in ("num_envs", "steps_per_iter", "total_samples", "threads"):
            if getattr(self, field) < 1:
                raise ValueError(f"{field} must be >= 1, got {getattr(self, field)}")
        if self.sequences < 0 or self.critic_warmup < 0:
            raise ValueError(f"sequences and critic_warmup must be >= 0, got {self.sequences}, {self.critic_warmup}")
        if self.sequences and not self.sequence_seconds > 0:
            raise ValueError(f"sequence_seconds must be positive, got {self.sequence_seconds}")
        if not self.min_std > 0:
            raise ValueError(f"min_std must be positive, got {self.min_std}")
        if not self.action_scale > 0:
            raise ValueError(f"action_scale must be positive, got {self.action_scale}")
        if self.ppo.demo_batch < 1:
            raise ValueError(f"ppo.demo_batch must be >= 1, got {self.ppo.demo_batch}")
        if bool(self.demos) != (self.ppo.demo_coef > 0) or self.ppo.demo_coef < 0:
            raise ValueError(f"demos ({len(self.demos)} files) and ppo.demo_coef ({self.ppo.demo_coef}) go together: "
                             "a positive weight with at least one file, or neither")

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, d: dict) -> ExpertConfig:
        """The config of a ``to_dict``, from this version or an older one (``migrate``)."""
        d = migrate(d)
        tup = lambda sub: {k: tuple(v) if isinstance(v, list) else v for k, v in sub.items()}  # noqa: E731
        d["ppo"] = ppo.PPOConfig(**tup(d["ppo"]))
        t = dict(d["tracking"])
        t["push"] = PushConfig(**tup(t["push"]))
        d["tracking"] = TrackingConfig(**t)
        d["rewards"] = RewardWeights(**d["rewards"])
        d["curriculum"] = CurriculumConfig(**tup(d["curriculum"]))
        d["clips"], d["hidden"] = tuple(d["clips"]), tuple(d["hidden"])
        d["demos"] = tuple(d.get("demos", ()))
        return cls(**d)


_TRACKING_FIELDS = ("horizon_s", "terminate_distance", "terminate_on", "heading", "push", "phase", "entry_anchor_s",
                    "bridge_anchor_s")
_CURRICULUM_FIELDS = ("entry_clips", "entry_fraction", "focus_fraction", "focus_lead_s", "focus_on", "blend_starts")


def migrate(d: dict) -> dict:
    """A config dict in today's layout. Files written before the split (expert format 1) hold one
    ``task`` dict: its action scale, tracking settings, reward weights and curriculum now stand
    apart (``action_scale``, ``tracking``, ``rewards``, ``curriculum``)."""
    d = dict(d)
    if "task" in d:
        task = dict(d.pop("task"))
        d.setdefault("action_scale", task.pop("action_scale", DEFAULT_ACTION_SCALE))
        d["rewards"] = dict(task.pop("rewards", {}))
        d["tracking"] = {k: task[k] for k in _TRACKING_FIELDS if k in task}
        d["curriculum"] = {k: task[k] for k in _CURRICULUM_FIELDS if k in task}
        unknown = set(task) - set(_TRACKING_FIELDS) - set(_CURRICULUM_FIELDS)
        if unknown:
            raise TypeError(f"unknown task settings {sorted(unknown)}")
    d.setdefault("tracking", {})
    d["tracking"] = {"push": {}, **d["tracking"]}
    d.setdefault("rewards", {})
    d.setdefault("curriculum", {})
    return d


RESUME_FREE = ("threads", "checkpoint_every_s", "total_samples")
"""Fields a resumed run may change: how many threads step the envs (each env steps alone, so
the result is the same), how often it saves, and how long it runs."""


def config_differences(saved: ExpertConfig, now: ExpertConfig, *, free: tuple[str, ...] = RESUME_FREE) -> dict:
    """{field: (saved value, new value)} for each setting (dotted, e.g. ``ppo.gamma``) that
    differs, leaving out the ``free`` ones."""
    return setting_differences(saved.to_dict(), now.to_dict(), free=free)
