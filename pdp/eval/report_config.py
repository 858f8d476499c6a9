"""The settings of a `pdp report` config: one frozen dataclass per TOML section.

``ReportConfig`` holds the top-level keys (title, note, work, seed) and the sections
``[experts]`` (``ExpertsSection``), ``[collect]`` (``CollectSection``), ``[train]``
(``TrainSection``), ``[eval]`` (``EvalSection``), ``[tables]`` (``TablesSection``) and
``[text]`` (``TextSection``, with ``[text.collect]`` and ``[text.train]`` over the shared
collect and train settings). Each field's default is written once: in its section here, or,
for the collect and train fields (None: unset), in ``CollectConfig`` / ``TrainConfig``, which
``ReportConfig.collect_config`` and ``ReportConfig.train_config`` fill in per artifact.

A section checks its values when it is made (a bad one is a ``ReportError`` naming the
section, the field and the value) and takes a table (dict) for a nested section, so
``ReportConfig(collect={"episodes": 4})`` works as the TOML does. ``ReportConfig.load`` reads
a TOML file; an unknown key is one ``ReportError`` naming the file, the section and the key.
"""

from __future__ import annotations

import dataclasses
import tomllib
import types
import typing
from pathlib import Path
from typing import ClassVar

STRATEGIES = ("clean-clean", "noisy-noisy", "noisy-clean")
"""The sampling strategies, in the order of the paper's table."""

TASKS = ("track", "push", "text")


class ReportError(ValueError):
    """A report config that cannot run; the message names the file and the key."""


# ----------------------------------------------------------------------------- checks
def _describe(hint) -> str:
    """What a value of ``hint`` is, in a TOML user's words."""
    origin, args = typing.get_origin(hint), typing.get_args(hint)
    if origin in (types.UnionType, typing.Union):
        return " or ".join(_describe(a) for a in args if a is not type(None))
    if origin is tuple:
        if len(args) == 2 and args[1] is Ellipsis:
            return f"a list (each {_describe(args[0])})"
        return f"a list [{', '.join(_describe(a) for a in args)}]"
    if isinstance(hint, type) and issubclass(hint, _Section):
        return f"a [{hint.SECTION}] table"
    return {bool: "true or false", int: "an integer", float: "a number", str: "a string", dict: "a table",
            type(None): "unset"}.get(origin or hint, str(hint))


def _coerce(value, hint):
    """``value`` as a ``hint`` (an int as a float, a list as a tuple, a table as its section);
    TypeError where it is none."""
    origin, args = typing.get_origin(hint), typing.get_args(hint)
    if origin in (types.UnionType, typing.Union):
        for arm in args:
            try:
                return _coerce(value, arm)
            except TypeError:
                pass
        raise TypeError
    if hint is type(None):
        if value is not None:
            raise TypeError
        return value
    if isinstance(hint, type) and issubclass(hint, _Section):
        if isinstance(value, hint):
            return value
        if isinstance(value, dict):
            return hint.from_table(value)
        raise TypeError
    if origin is tuple:
        if not isinstance(value, (list, tuple)):
            raise TypeError
        if len(args) == 2 and args[1] is Ellipsis:
            return tuple(_coerce(v, args[0]) for v in value)
        if len(value) != len(args):
            raise TypeError
        return tuple(_coerce(v, a) for v, a in zip(value, args))
    if origin is dict:
        if not isinstance(value, dict):
            raise TypeError
        return {_coerce(k, args[0]): _coerce(v, args[1]) for k, v in value.items()}
    if hint is float and isinstance(value, int) and not isinstance(value, bool):
        return float(value)
    if (isinstance(value, bool) and hint is not bool) or not isinstance(value, hint):
        raise TypeError
    return value


def _at_least(section: _Section, bound: float, *names: str, strict: bool = False) -> None:
    for name in names:
        v = getattr(section, name)
        if v is not None and (v <= bound if strict else v < bound):
            raise section.error(f"{name} must be {'>' if strict else '>='} {bound:g}, got {v!r}")


class _Section:
    """A config section: a frozen dataclass whose fields are its TOML keys. ``__post_init__``
    brings each value to its field's type (or says which field holds what) and runs ``check``."""

    SECTION: ClassVar[str] = ""

    def __post_init__(self) -> None:
        hints = typing.get_type_hints(type(self))
        for f in dataclasses.fields(self):
            value = getattr(self, f.name)
            try:
                object.__setattr__(self, f.name, _coerce(value, hints[f.name]))
            except TypeError:
                raise self.error(f"{f.name} must be {_describe(hints[f.name])}, got {value!r}") from None
        self.check()

    def check(self) -> None:
        """The section's own checks of its values (beyond their types)."""

    @classmethod
    def error(cls, message: str) -> ReportError:
        return ReportError(f"[{cls.SECTION}] {message}" if cls.SECTION else message)

    @classmethod
    def from_table(cls, table: dict):
        """The section of a TOML table: an unknown key or a missing one is a ReportError."""
        known = [f.name for f in dataclasses.fields(cls)]
        place = f"in [{cls.SECTION}]" if cls.SECTION else "at the top level"
        for key in table:
            if key not in known:
                raise ReportError(f"unknown key {key!r} {place}; known: {', '.join(known)}")
        for f in dataclasses.fields(cls):
            if f.name not in table and f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING:
                raise ReportError(f"{place[3:] if cls.SECTION else 'the config'} needs {f.name!r}")
        return cls(**table)

    def check_by(self, make) -> None:
        """The checks of the config the set fields feed (``make(**given)``, whose errors name
        their field and value), as this section's errors."""
        try:
            make(**self.given())
        except ValueError as e:
            raise self.error(str(e)) from None

    def given(self) -> dict:
        """The fields set (not None), as keyword arguments."""
        return {f.name: getattr(self, f.name) for f in dataclasses.fields(self) if getattr(self, f.name) is not None}


# ----------------------------------------------------------------------------- sections
@dataclasses.dataclass(frozen=True)
class ExpertsSection(_Section):
    """[experts]: the expert files per task; a task without experts has no tables."""

    SECTION: ClassVar[str] = "experts"
    track: tuple[str, ...] = ()
    push: tuple[str, ...] = ()
    text: tuple[str, ...] = ()

    def listed(self) -> dict[str, tuple[str, ...]]:
        """The tasks with experts, and their files."""
        return {task: getattr(self, task) for task in TASKS if getattr(self, task)}


@dataclasses.dataclass(frozen=True)
class CollectSection(_Section):
    """[collect]: ``CollectConfig`` fields for every dataset; unset (None) is its default. The
    strategy is each table's, the seed the report's; ``noise`` is the tables' default noise."""

    SECTION: ClassVar[str] = "collect"
    noise: float | None = None
    episodes: int | None = None
    episode_seconds: float | None = None
    num_envs: int | None = None
    """The datasets: their action noise (where a table sets none), episodes (over the
    experts), episode length (s) and environments stepped at once."""
    recovery_fraction: float | None = None
    recovery_offset_m: float | None = None
    recovery_yaw_deg: float | None = None
    recovery_seconds: float | None = None
    """Recovery episodes, from an offset root: their share of the episodes, the offset (m),
    the turn (degrees) and their length (s)."""
    transition_fraction: float | None = None
    transition_seconds: float | None = None
    entry_from: tuple[str, ...] | None = None
    entry_anchor_s: float | None = None
    failure_margin_s: float | None = None
    """Transition episodes, from another clip's pose: their share and length (s), the clips
    whose poses they start from, the seconds the reference's pelvis follows the character's
    after their start; and the seconds of rows dropped before a failure."""
    sequences: int | None = None
    sequence_seconds: float | None = None
    sequence_seed: int | None = None
    caption_lead_s: float | None = None
    """Episodes along this many stitched sequences of each expert's clips (a universal tracker),
    their length (s), the seed of the set, and the caption lead (s) before each transition."""
    clips: tuple[str, ...] | None = None
    """Only these clips (an expert of several clips, the universal tracker, tracks any library
    clip; unset: each expert's own clips)."""
    drop_failed: bool | None = None
    """Drop every episode in which the expert lost the reference (instead of its last second)."""
    balance_clips: bool | None = None
    """Every clip about the same recorded time (instead of in proportion to its start frames)."""

    def check(self) -> None:
        from pdp.data.collect import CollectConfig

        _at_least(self, 1, "episodes", "num_envs")
        _at_least(self, 0, "sequences")
        _at_least(self, 0, "episode_seconds", "recovery_seconds", "transition_seconds", strict=True)
        self.check_by(CollectConfig)
        named = {k: getattr(self, k) for k in ("clips", "entry_from") if getattr(self, k)}
        if named:
            from pdp.motion.library import MotionLibrary

            library = MotionLibrary.default()
            for key, clips in named.items():
                unknown = [c for c in clips if c not in library]
                if unknown:
                    raise self.error(f"{key}: {', '.join(unknown)} is not a clip of the motion library "
                                     f"(`pdp clips` lists them)")


@dataclasses.dataclass(frozen=True)
class TextCollectSection(CollectSection):
    """[text.collect]: collect settings of the text data over [collect]'s."""

    SECTION: ClassVar[str] = "text.collect"


@dataclasses.dataclass(frozen=True)
class TrainSection(_Section):
    """[train]: ``TrainConfig`` fields for every policy; unset (None) is its default. The
    dataset, checkpoint, policy kind and task are each artifact's, the seed the report's; a
    table may set beta, action_horizon and the network (emb, layers) per policy."""

    SECTION: ClassVar[str] = "train"
    obs_horizon: int | None = None
    action_horizon: int | None = None
    """The past observations the policy sees; the actions it plans, and executes, at a
    time (the ablation table sets it per row)."""
    emb: int | None = None
    encoder_layers: int | None = None
    decoder_layers: int | None = None
    heads: int | None = None
    """The transformer: its width, its encoder and decoder layers, its attention heads
    (the network-size table sets emb and the layers per row)."""
    dropout: float | None = None
    diffusion_steps: int | None = None
    text_encoder: str | None = None
    beta: float | None = None
    """Dropout in the transformer, denoising steps, the text policies' encoder, and the
    C-VAE's KL weight (the baselines table sets it per row)."""
    batch: int | None = None
    steps: int | None = None
    lr: float | None = None
    """Samples per training step, the steps in all (a stopped policy resumes its
    checkpoint), the learning rate."""
    weight_decay: float | None = None
    warmup: int | None = None
    ema_decay: float | None = None
    """The optimiser's weight decay and warmup steps; the decay of the weights' moving
    average (the policy acts with the average)."""
    checkpoint_every_s: float | None = None
    threads: int | None = None
    precision: str | None = None
    """Seconds between checkpoints, torch threads (0: the cores over the processes), and
    fp32 or bf16 (the forward pass under bfloat16 autocast)."""

    def check(self) -> None:
        from pdp.policy.train import TrainConfig

        _at_least(self, 1, "emb", "encoder_layers", "decoder_layers", "heads", "diffusion_steps")
        _at_least(self, 0, "lr", "checkpoint_every_s", strict=True)
        _at_least(self, 0, "warmup", "threads", "weight_decay", "beta")
        self.check_by(lambda **given: TrainConfig(dataset="", out="", **given))


@dataclasses.dataclass(frozen=True)
class TextTrainSection(TrainSection):
    """[text.train]: training settings of the text policies over [train]'s."""

    SECTION: ClassVar[str] = "text.train"


@dataclasses.dataclass(frozen=True)
class EvalSection(_Section):
    """[eval]: episodes per evaluation row, their length (pushes: ``push_seconds``), the
    episodes of the push expert's ground-truth landings, and the policies' sampling."""

    SECTION: ClassVar[str] = "eval"
    episodes: int = 30
    seconds: float = 10.0
    push_seconds: float = 8.0
    truth_episodes: int = 64
    sampler: str = "ddim"
    sampling_steps: int = 3

    def check(self) -> None:
        _at_least(self, 1, "episodes", "truth_episodes", "sampling_steps")
        _at_least(self, 0, "seconds", "push_seconds", strict=True)
        if self.sampler not in ("ddim", "ddpm"):
            raise self.error(f"sampler must be ddim or ddpm, got {self.sampler!r}")


@dataclasses.dataclass(frozen=True)
class TablesSection(_Section):
    """[tables]: which tables to make, and their rows. An empty list makes no table: the
    strategies table (all three by default), the baselines (C-VAE betas, then MLP and PDP),
    the ablation (a row per noise level at horizon 1, one per horizon at the [collect] noise),
    tracking on library and mirrored clips, and network sizes ([emb, encoder layers, decoder
    layers] each). ``figure``: the foot-contact figure, with a C-VAE panel (the first beta)
    unless ``baselines`` is false. ``push_policy``: a finished push checkpoint (e.g.
    ``checkpoints/push.pt``), a row of the baselines and a panel of the figure as it is, beside
    the PDP the report trains; the report's push dataset must be the one it was trained on
    (the same experts and collect settings), so the baselines learn from its data.
    ``train_pdp``: false, with ``push_policy``: that policy is the baselines' and the figure's
    PDP and the report trains none of its own (the shipped policy trained as many steps as the
    baselines are: the table compares the shipped network without training it again).
    ``expert_row``: a last row of the baselines, the push expert under the collection noise on the
    policies' pushes and seed: the ground truth's own process sampled again, so the FPC and
    coverage a policy that reproduced the truth's landing distribution exactly would get."""

    SECTION: ClassVar[str] = "tables"
    strategies: tuple[str, ...] = STRATEGIES
    baseline_betas: tuple[float, ...] = ()
    baselines: bool = True
    ablation_noise: tuple[float, ...] = ()
    ablation_horizon: tuple[int, ...] = ()
    tracking_clips: tuple[str, ...] = ()
    network_sizes: tuple[tuple[int, int, int], ...] = ()
    figure: bool = True
    push_policy: str = ""
    train_pdp: bool = True
    expert_row: bool = False

    def check(self) -> None:
        if not self.train_pdp and not self.push_policy:
            raise self.error("train_pdp = false needs push_policy: the finished PDP policy the baselines are set "
                             "against (e.g. \"checkpoints/push.pt\"); or leave train_pdp out to train one")
        for s in self.strategies:
            if s not in STRATEGIES:
                raise self.error(f"strategies must be among {', '.join(STRATEGIES)}, got {s!r}")
        for name, bound in (("baseline_betas", 0), ("ablation_noise", 0), ("ablation_horizon", 1)):
            bad = [v for v in getattr(self, name) if v < bound]
            if bad:
                raise self.error(f"{name} must be >= {bound}, got {bad[0]!r}")
        bad = [net for net in self.network_sizes if min(net) < 1]
        if bad:
            raise self.error(f"network_sizes must be [emb, encoder layers, decoder layers] >= 1, got {list(bad[0])}")


@dataclasses.dataclass(frozen=True)
class TextSection(_Section):
    """[text]: text to motion. ``prompts``: a file as ``pdp eval --prompts`` reads, or a table
    {prompt = clip}; ``episodes`` and ``seconds`` per prompt; ``collect`` and ``train`` over
    the shared settings (e.g. transition_fraction, steps)."""

    SECTION: ClassVar[str] = "text"
    prompts: str | dict[str, str]
    episodes: int = 10
    seconds: float = 6.0
    collect: TextCollectSection = dataclasses.field(default_factory=TextCollectSection)
    train: TextTrainSection = dataclasses.field(default_factory=TextTrainSection)

    def check(self) -> None:
        if not self.prompts:
            raise self.error("prompts must be a prompts file or a table {prompt = clip}, got nothing")
        _at_least(self, 1, "episodes")
        _at_least(self, 0, "seconds", strict=True)


@dataclasses.dataclass(frozen=True)
class ReportConfig(_Section):
    """A report: its title and note, the ``work`` folder of its artifacts, the seed of every
    artifact, and the sections."""

    title: str = "PDP results"
    note: str = ""
    work: str = "runs/report"
    seed: int = 0
    experts: ExpertsSection = dataclasses.field(default_factory=ExpertsSection)
    collect: CollectSection = dataclasses.field(default_factory=CollectSection)
    train: TrainSection = dataclasses.field(default_factory=TrainSection)
    eval: EvalSection = dataclasses.field(default_factory=EvalSection)
    tables: TablesSection = dataclasses.field(default_factory=TablesSection)
    text: TextSection | None = None

    def check(self) -> None:
        if self.text is not None:
            if not self.experts.text:
                raise ReportError("a [text] section needs its experts ([experts] text = [...])")
            try:
                self.collect_config("text", "noisy-clean")
            except ValueError as e:  # the shared settings and the text's together
                raise ReportError(f"[text.collect] over [collect]: {e}") from None
            try:
                self.train_config("text", "diffusion")
            except ValueError as e:
                raise ReportError(f"[text.train] over [train]: {e}") from None

    @classmethod
    def load(cls, path: str | Path) -> ReportConfig:
        path = Path(path)
        try:
            raw = tomllib.loads(path.read_text())
        except (OSError, tomllib.TOMLDecodeError) as e:
            raise ReportError(f"{path}: not a readable TOML report config ({e})") from None
        try:
            return cls.from_table(raw)
        except ReportError as e:
            raise ReportError(f"{path}: {e}") from None

    def as_table(self) -> dict:
        """The config as its TOML gives it: the sections as tables, unset fields left out."""

        def set_only(v):
            return {k: set_only(x) for k, x in v.items() if x is not None} if isinstance(v, dict) else v

        return set_only(dataclasses.asdict(self))

    @property
    def noise(self) -> float:
        """The datasets' action noise where a table sets none."""
        from pdp.data.collect import CollectConfig

        return CollectConfig.noise if self.collect.noise is None else self.collect.noise

    def collect_config(self, task: str, strategy: str, noise: float | None = None):
        """The ``CollectConfig`` of a dataset for ``task``: [collect] (and [text.collect] for
        text) over CollectConfig's defaults, with the strategy, the noise (else the section's)
        and the report's seed."""
        from pdp.data.collect import CollectConfig

        c = {**self.collect.given(), **(self.text.collect.given() if task == "text" and self.text else {})}
        if noise is not None:
            c["noise"] = noise
        return CollectConfig(**c, strategy=strategy, seed=self.seed)

    def train_config(self, task: str, kind: str, *, beta: float | None = None, horizon: int | None = None,
                     net: tuple[int, int, int] | None = None, dataset: str = "", out: str = ""):
        """The ``TrainConfig`` of a ``kind`` policy for ``task``: [train] (and [text.train] for
        text) over TrainConfig's defaults, with a table's beta, action horizon or network, and
        the report's seed."""
        from pdp.policy.train import TrainConfig

        t = {**self.train.given(), **(self.text.train.given() if task == "text" and self.text else {})}
        if net is not None:
            t.update(emb=int(net[0]), encoder_layers=int(net[1]), decoder_layers=int(net[2]))
        if beta is not None:
            t["beta"] = float(beta)
        if horizon is not None:
            t["action_horizon"] = int(horizon)
        return TrainConfig(dataset=dataset, out=out, policy=kind, task=task, seed=self.seed, **t)
