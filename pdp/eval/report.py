"""`pdp report --config FILE --out DIR`: the paper's experiments on our data, as markdown tables
and PNG figures.

A TOML config names the experts, the collection, training and evaluation settings, and which
tables to make. Every artifact (dataset, policy, evaluation, ground truth) lands in the
config's ``work`` folder under a name made of its settings and is reused when it exists, so
a stopped report picks up where it left off and two tables that need the same policy train it
once. The output folder gets ``README.md`` (tables, commands, checkpoints, seeds, dataset
metadata, machine, date), ``results.json`` and ``foot_contacts.png``.
"""

from __future__ import annotations

import dataclasses
import datetime
import json
import os
import platform
import time
import tomllib
from pathlib import Path

import numpy as np

STRATEGIES = ("clean-clean", "noisy-noisy", "noisy-clean")


class ReportError(ValueError):
    """A report config that cannot run; the message names the file and the key."""


@dataclasses.dataclass
class ReportConfig:
    title: str = "PDP results"
    note: str = ""
    work: str = "runs/report"
    seed: int = 0
    experts: dict = dataclasses.field(default_factory=dict)  # task (track, push, text) -> expert files
    collect: dict = dataclasses.field(default_factory=dict)  # CollectConfig fields
    train: dict = dataclasses.field(default_factory=dict)  # TrainConfig fields
    eval: dict = dataclasses.field(default_factory=dict)  # episodes, seconds, push_seconds, truth_episodes, ...
    tables: dict = dataclasses.field(default_factory=dict)
    text: dict = dataclasses.field(default_factory=dict)
    """Text to motion: ``prompts`` (a file as ``pdp eval --prompts`` reads, or a table
    {prompt = clip}), ``episodes`` and ``seconds`` per prompt, and ``collect`` / ``train``
    settings over the shared ones (e.g. transition_fraction, steps)."""

    @classmethod
    def load(cls, path: str | Path) -> ReportConfig:
        path = Path(path)
        try:
            raw = tomllib.loads(path.read_text())
        except (OSError, tomllib.TOMLDecodeError) as e:
            raise ReportError(f"{path}: not a readable TOML report config ({e})") from None
        known = {f.name for f in dataclasses.fields(cls)}
        unknown = set(raw) - known
        if unknown:
            raise ReportError(f"{path}: unknown keys {sorted(unknown)}; known: {sorted(known)}")
        cfg = cls(**raw)
        for task in cfg.experts:
            if task not in ("track", "push", "text"):
                raise ReportError(f"{path}: experts are listed per task (track, push, text), got {task!r}")
        unknown = set(cfg.text) - {"prompts", "episodes", "seconds", "collect", "train"}
        if unknown:
            raise ReportError(f"{path}: unknown [text] keys {sorted(unknown)}; known: collect, episodes, prompts, "
                              "seconds, train")
        if cfg.text and "text" not in cfg.experts:
            raise ReportError(f"{path}: a [text] section needs its experts ([experts] text = [...])")
        return cfg


def _fmt(v, digits: int = 1, pct: bool = False) -> str:
    if v is None or (isinstance(v, float) and not np.isfinite(v)):
        return "–"
    return f"{100 * v:.{digits}f}" if pct else f"{v:.{digits}f}"


def _last_wall(log: Path) -> float:
    """Training seconds in a policy's CSV log (the sittings' last wall_s, summed)."""
    import csv

    if not log.exists():
        return 0.0
    total, prev = 0.0, 0.0
    with log.open() as f:
        for row in csv.DictReader(f):
            wall = float(row["wall_s"])
            if wall < prev:  # a new sitting restarts the clock
                total += prev
            prev = wall
    return total + prev


def _digest(path: str | Path) -> str:
    """A file's content, in short (an expert retrained under the same name is another expert)."""
    import hashlib

    return hashlib.sha256(Path(path).read_bytes()).hexdigest()[:16]


def _trained_steps(path: Path) -> int:
    from pdp.checkpoint import load_checkpoint
    from pdp.policy.checkpoint import FORMAT

    return int(load_checkpoint(path, expect=FORMAT)["train"]["step"])


def _same_settings(stamp: str, settings: str) -> bool:
    """Whether an artifact stamped ``stamp`` was made with ``settings`` (JSON). Older reports'
    stamps are read as what they meant: an empty one is trusted once, a dataset's without its
    experts' digests trusts the files as they are, a policy's training config is upgraded as a
    resumed run's is (``upgrade_config``)."""
    from pdp.policy.train import upgrade_config

    if stamp in ("", settings):
        return True
    try:
        old, new = json.loads(stamp), json.loads(settings)
    except json.JSONDecodeError:
        return False
    if "expert_files" in new:
        old.setdefault("expert_files", new["expert_files"])
    if "task" in old:  # both sides: fields added since are their defaults in either
        old, new = upgrade_config(old), upgrade_config(new)
    if "dataset_settings" in old and _same_settings(old["dataset_settings"], new.get("dataset_settings", "")):
        old["dataset_settings"] = new["dataset_settings"]
    return old == new


def _key(*names: str, **kw) -> str:
    """An artifact's file name from its settings: ``_key("push", "mlp", n=0.1)`` is push-mlp-n0.1."""
    return "-".join([*names, *(f"{k}{v:g}" if isinstance(v, float) else f"{k}{v}" for k, v in kw.items()
                              if v is not None)])


class Report:
    def __init__(self, cfg: ReportConfig, out: str | Path, *, progress: bool = False) -> None:
        self.cfg, self.out, self.progress = cfg, Path(out), progress
        self.work = Path(cfg.work)
        for d in ("data", "policies", "evals"):
            (self.work / d).mkdir(parents=True, exist_ok=True)
        self.out.mkdir(parents=True, exist_ok=True)
        self.commands: list[str] = []
        self.datasets: dict[str, dict] = {}
        self.policies: set[Path] = set()
        self.ev = {"episodes": 30, "seconds": 10.0, "push_seconds": 8.0, "truth_episodes": 64, "sampler": "ddim",
                   "sampling_steps": 3, **cfg.eval}
        self.noise = float(cfg.collect.get("noise", 0.1))

    # ----------------------------------------------------------------------------- artifacts
    def experts(self, task: str) -> list[str]:
        if task not in self.cfg.experts:
            raise ReportError(f"the config lists no experts for the {task} task ([experts] {task} = [...])")
        return list(self.cfg.experts[task])

    def dataset(self, task: str, strategy: str, noise: float | None = None) -> Path:
        from pdp.data.collect import CollectConfig, collect
        from pdp.data.dataset import Dataset

        noise = self.noise if noise is None else noise
        path = self.work / "data" / f"{_key(task, strategy, n=noise)}.zarr"
        done = path.with_suffix(".done")
        c = {**self.cfg.collect, **(self.cfg.text.get("collect", {}) if task == "text" else {}),
             "strategy": strategy, "noise": noise, "seed": self.cfg.seed}
        self.commands.append(f"pdp collect --experts {' '.join(self.experts(task))} --strategy {strategy} "
                             f"--noise {noise:g} --episodes {c.get('episodes', 100)}"
                             + "".join(f" --{flag} {c[key]:g}" for key, flag in (
                                 ("episode_seconds", "episode-seconds"), ("recovery_fraction", "recovery-fraction"),
                                 ("transition_fraction", "transition-fraction")) if key in c)
                             + (f" --envs {c['num_envs']}" if "num_envs" in c else "") + f" --seed {c['seed']}"
                             + f" --out {path}")
        settings = json.dumps({"experts": self.experts(task), **c,
                               "expert_files": {p: _digest(p) for p in self.experts(task)}}, sort_keys=True)
        if done.exists() and not _same_settings(done.read_text(), settings):
            done.unlink()  # the config or an expert file changed since this dataset was collected: collect it again
        if not done.exists():
            if path.exists():
                import shutil

                shutil.rmtree(path)  # interrupted, or collected with other settings: start it again
            collect(self.experts(task), path, CollectConfig(**c), progress=self.progress)
        done.write_text(settings)
        ds = Dataset(path)
        self.datasets[path.name] = {"rows": ds.num_steps, "episodes": ds.num_episodes, **{
            k: ds.meta.get(k) for k in ("strategy", "noise", "experts", "clips", "control_dt")}}
        return path

    def policy(self, task: str, kind: str = "diffusion", *, strategy: str = "noisy-clean", noise: float | None = None,
               beta: float | None = None, horizon: int | None = None, net: tuple[int, int, int] | None = None) -> Path:
        from pdp.policy.train import BCTrainer, TrainConfig

        data = self.dataset(task, strategy, noise)
        t = {**self.cfg.train, **(self.cfg.text.get("train", {}) if task == "text" else {}), "seed": self.cfg.seed}
        if net is not None and tuple(net) == self.default_net():
            net = None  # the shared network: the same policy as the other tables'
        name = _key(task, kind, strategy, n=self.noise if noise is None else noise, b=beta, h=horizon,
                    e=None if net is None else net[0], l=None if net is None else f"{net[1]}x{net[2]}")
        out = self.work / "policies" / f"{name}.pt"
        if net is not None:
            t.update(emb=int(net[0]), encoder_layers=int(net[1]), decoder_layers=int(net[2]))
        if beta is not None:
            t["beta"] = beta
        if horizon is not None:
            t["action_horizon"] = horizon
        cfg = TrainConfig(dataset=str(data), out=str(out), policy=kind, task=task, **t)
        extra = "".join(f" --{k.replace('_', '-')} {v:g}" if isinstance(v, float) else f" --{k.replace('_', '-')} {v}"
                        for k, v in t.items())
        self.commands.append(f"pdp train --dataset {data} --policy {kind} --task {task}{extra} --out {out}")
        self.policies.add(out)
        stamp = out.with_suffix(".settings.json")
        settings = json.dumps({"dataset": data.name, "dataset_settings": data.with_suffix(".done").read_text(),
                               **dataclasses.asdict(cfg)}, sort_keys=True)
        if out.exists() and stamp.exists() and not _same_settings(stamp.read_text(), settings):
            out.unlink()  # trained on other data or settings: train it again
            out.with_suffix(".csv").unlink(missing_ok=True)
        stamp.write_text(settings)
        if out.exists() and _trained_steps(out) >= cfg.steps:
            return out
        trainer = BCTrainer(cfg, resume=out.exists())
        if trainer.step < cfg.steps:
            trainer.run(progress=self.progress)
            if trainer.step < cfg.steps:  # stopped (Ctrl-C / SIGTERM): saved; the next run resumes it
                raise KeyboardInterrupt(f"{out} stopped at step {trainer.step} of {cfg.steps}")
        return out

    def default_net(self) -> tuple[int, int, int]:
        from pdp.policy.train import TrainConfig

        d = TrainConfig(dataset="", out="")
        t = self.cfg.train
        return (int(t.get("emb", d.emb)), int(t.get("encoder_layers", d.encoder_layers)),
                int(t.get("decoder_layers", d.decoder_layers)))

    def evaluation(self, ckpt: Path, *, pushes: str | None = None, clips: list[str] | None = None,
                   fpc: bool = False) -> dict:
        from pdp.eval.runner import evaluate

        tag = _key(*[pushes] if pushes else [], *[c.replace(":", "_") for c in clips or []])
        path = self.work / "evals" / f"{ckpt.stem}{'-' + tag if tag else ''}.json"
        seconds = self.ev["push_seconds"] if pushes else self.ev["seconds"]
        self.commands.append(f"pdp eval --checkpoint {ckpt} --task {'push' if pushes else 'track'} --episodes "
                             f"{self.ev['episodes']} --seconds {seconds:g} --seed {self.cfg.seed}"
                             f"{' --pushes ' + pushes if pushes else ''} --json {path}")
        return self._cached(path, ckpt, lambda: evaluate(
            ckpt, episodes=self.ev["episodes"], seconds=seconds, seed=self.cfg.seed, pushes=pushes, clips=clips,
            fpc_truth=self.truth() if fpc else None, steps=self.ev["sampling_steps"], sampler=self.ev["sampler"],
            execute=1))

    def _cached(self, path: Path, ckpt: Path, compute, protocol: int | None = None) -> dict:
        """An evaluation of ``ckpt`` stored at ``path``, reused only for the very file it evaluated
        under the same ``protocol`` (the evaluation's own version, when it has one)."""
        stamp = ckpt.stat().st_mtime_ns
        if path.exists():
            cached = json.loads(path.read_text())
            if cached.get("checkpoint_mtime_ns") == stamp and cached.get("protocol") == protocol:
                return cached
        r = compute()
        r["checkpoint_mtime_ns"] = stamp
        tmp = path.with_suffix(".tmp")
        tmp.write_text(json.dumps(r, indent=2))
        tmp.replace(path)
        return r

    def prompts(self) -> dict[str, str]:
        from pdp.eval.prompts import read_prompts

        p = self.cfg.text.get("prompts")
        if isinstance(p, dict):
            return {str(k): str(v) for k, v in p.items()}
        if isinstance(p, str):
            return read_prompts(p)
        raise ReportError("[text] prompts must be a prompts file or a table {prompt = clip}")

    def text_evaluation(self, ckpt: Path) -> dict:
        from pdp.eval.prompts import PROTOCOL, evaluate_text

        episodes, seconds = int(self.cfg.text.get("episodes", 10)), float(self.cfg.text.get("seconds", 6.0))
        path = self.work / "evals" / f"{ckpt.stem}-prompts.json"
        src = self.cfg.text.get("prompts")
        self.commands.append(f"pdp eval --checkpoint {ckpt} --task text --episodes {episodes} --seconds {seconds:g} "
                             f"--seed {self.cfg.seed}{' --prompts ' + src if isinstance(src, str) else ''} --json {path}")
        return self._cached(path, ckpt, lambda: evaluate_text(
            ckpt, self.prompts(), episodes=episodes, seconds=seconds, seed=self.cfg.seed,
            steps=self.ev["sampling_steps"], sampler=self.ev["sampler"]), protocol=PROTOCOL)

    def truth(self) -> dict:
        """The ground-truth landings of the id push conditions (the push expert under collection noise)."""
        from pdp.eval.runner import ground_truth_touchdowns

        path = self.work / "evals" / f"truth-{_key(n=self.noise, e=self.ev['truth_episodes'])}.json"
        if not path.exists():
            t = ground_truth_touchdowns(self.experts("push")[0], episodes=self.ev["truth_episodes"], noise=self.noise,
                                        seconds=self.ev["push_seconds"], seed=self.cfg.seed + 1000)
            path.write_text(json.dumps([[d, f, v.tolist()] for (d, f), v in t.items()]))
        return {(d, f): np.array(v) for d, f, v in json.loads(path.read_text())}

    # ----------------------------------------------------------------------------- tables
    def strategies(self) -> str:
        rows = ["| State | Action | Success (%) ↑ | E_g-mpjpe ↓ | E_mpjpe ↓ | E_vel ↓ | E_acc ↓ | Success ID (%) ↑ | FPC (mm) ↓ |",
                "|---|---|---|---|---|---|---|---|---|"]
        for s in self.cfg.tables.get("strategies", STRATEGIES):
            state, action = s.split("-")
            tr = self.evaluation(self.policy("track", strategy=s)) if "track" in self.cfg.experts else {}
            pu = self.evaluation(self.policy("push", strategy=s), pushes="id", fpc=True) if "push" in self.cfg.experts else {}
            rows.append(f"| {state} | {action} | {_fmt(tr.get('success_rate'), pct=True)} | "
                        f"{_fmt(tr.get('g_mpjpe_mm'))} | {_fmt(tr.get('mpjpe_mm'))} | {_fmt(tr.get('vel_mm'), 2)} | "
                        f"{_fmt(tr.get('acc_mm'), 2)} | {_fmt(pu.get('survival_rate'), pct=True)} | "
                        f"{_fmt(pu.get('fpc_mm'))} |")
        return "\n".join(rows)

    def _push_row(self, label: str, beta: str, ckpt: Path) -> str:
        i = self.evaluation(ckpt, pushes="id", fpc=True)
        o = self.evaluation(ckpt, pushes="ood")
        return (f"| {label} | {beta} | {_fmt(i['survival_rate'], pct=True)} | {_fmt(o['survival_rate'], pct=True)} | "
                f"{_fmt(i.get('fpc_mm'))} |")

    def baselines(self) -> str:
        rows = ["| Method | Beta | Success ID (%) ↑ | Success OOD (%) ↑ | FPC (mm) ↓ |", "|---|---|---|---|---|"]
        for b in self.cfg.tables.get("baseline_betas", [1e-4, 1e-3, 1e-2, 1e-1, 1.0]):
            rows.append(self._push_row("C-VAE", f"{b:g}", self.policy("push", "cvae", beta=float(b))))
        rows.append(self._push_row("MLP", "–", self.policy("push", "mlp")))
        rows.append(self._push_row("PDP", "–", self.policy("push")))
        return "\n".join(rows)

    def ablation(self) -> str:
        rows = ["| Noise level | Horizon | Success ID (%) ↑ | Success OOD (%) ↑ | FPC (mm) ↓ |", "|---|---|---|---|---|"]
        for n in self.cfg.tables.get("ablation_noise", [0.0, 0.05, 0.1, 0.2]):
            n = float(n)  # noise 0 is clean-state clean-action data (the strategy table's policy)
            ckpt = self.policy("push", noise=n) if n > 0 else self.policy("push", strategy="clean-clean")
            rows.append(self._push_row(f"{n:g}", "1", ckpt))
        for h in self.cfg.tables.get("ablation_horizon", [1, 4, 8]):
            if int(h) == 1:
                continue  # the row above at the default noise
            rows.append(self._push_row(f"{self.noise:g}", f"{int(h)}", self.policy("push", horizon=int(h))))
        return "\n".join(rows)

    def tracking(self) -> str:
        clips = list(self.cfg.tables.get("tracking_clips", []))
        held_out = [f"{c}:mirrored" for c in clips]
        rows = ["| Method | Clips | Success (%) ↑ | E_g-mpjpe ↓ | E_mpjpe ↓ | E_vel ↓ | E_acc ↓ |",
                "|---|---|---|---|---|---|---|"]
        for kind, label in (("mlp", "MLP"), ("diffusion", "PDP")):
            ckpt = self.policy("track", kind)
            for name, cs in (("library (trained on)", clips), ("mirrored (held out)", held_out)):
                r = self.evaluation(ckpt, clips=cs)
                rows.append(f"| {label} | {name}: {', '.join(cs)} | {_fmt(r['success_rate'], pct=True)} | "
                            f"{_fmt(r['g_mpjpe_mm'])} | {_fmt(r['mpjpe_mm'])} | {_fmt(r['vel_mm'], 2)} | "
                            f"{_fmt(r['acc_mm'], 2)} |")
        return "\n".join(rows)

    def network_sizes(self) -> str:
        """Tracking policies of several sizes on the same data: what the smaller network costs."""
        import csv

        import torch

        from pdp.policy.bench import _time
        from pdp.policy.checkpoint import load_policy

        rows = ["| Network (emb, encoder + decoder layers) | Parameters | Training samples/s (2 cores) | "
                "Final training loss ↓ | ms per action (1 core, DDIM 3) ↓ | Success (%) ↑ | E_mpjpe ↓ | E_g-mpjpe ↓ |",
                "|---|---|---|---|---|---|---|---|"]
        threads = torch.get_num_threads()
        for net in self.cfg.tables["network_sizes"]:
            ckpt = self.policy("track", net=tuple(int(v) for v in net))
            with ckpt.with_suffix(".csv").open() as f:
                log = list(csv.DictReader(f))
            batch = int(self.cfg.train.get("batch", 256))
            steps, wall = float(log[-1]["step"]), _last_wall(ckpt.with_suffix(".csv"))
            loss = float(np.mean([float(r["loss"]) for r in log[-10:]]))
            model, _ = load_policy(ckpt)
            cfg = model.net_cfg
            obs = torch.zeros(1, cfg.obs_horizon, cfg.obs_dim)
            torch.set_num_threads(1)
            with torch.no_grad():
                ms = 1e3 * _time(lambda: model.predict(obs, None, steps=self.ev["sampling_steps"],
                                                       sampler=self.ev["sampler"]), 20) / cfg.action_horizon
            torch.set_num_threads(threads)
            r = self.evaluation(ckpt)
            rows.append(f"| {net[0]}, {net[1]} + {net[2]} | {sum(p.numel() for p in model.parameters()) / 1e6:.2f} M | "
                        f"{steps * batch / max(wall, 1e-9):,.0f} | {loss:.4f} | {ms:.2f} | "
                        f"{_fmt(r['success_rate'], pct=True)} | {_fmt(r['mpjpe_mm'])} | {_fmt(r['g_mpjpe_mm'])} |")
        return "\n".join(rows)

    def text_to_motion(self) -> str:
        """PDP vs MLP success per prompt, and PDP's confusion matrix (asked clip -> judged clip)."""
        results = {label: self.text_evaluation(self.policy("text", kind)) for kind, label in
                   (("mlp", "MLP"), ("diffusion", "PDP"))}
        episodes, seconds = int(self.cfg.text.get("episodes", 10)), float(self.cfg.text.get("seconds", 6.0))
        rows = [f"{episodes} episodes of {seconds:g} s per prompt (a one-shot clip's prompt lasts the clip's length, "
                "then the walking caption 1 s more), each from a random time of the walk clip; success = no fall and "
                "the judge (nearest library clip under subsequence DTW of character-frame joint positions) names the "
                "prompted clip (judged while the prompt lasts). Prompts "
                "marked * are not among the training captions; a prompt conditions the policies through its nearest "
                "training caption (text-embedding cosine), shown as \"taken as\".", "",
                "| Prompt | Taken as | Clip | MLP success (%) ↑ | PDP success (%) ↑ | PDP falls (%) | PDP judged as |",
                "|---|---|---|---|---|---|---|"]
        from pdp.motion.library import MotionLibrary

        lib = MotionLibrary.default()
        pdp_r, mlp_r = results["PDP"]["prompts"], results["MLP"]["prompts"]
        for prompt, r in pdp_r.items():
            seen = prompt in lib.captions(r["clip"]) if r["clip"] in lib else False
            judged = ", ".join(f"{c} {n}" for c, n in sorted(r["judged"].items(), key=lambda kv: -kv[1]))
            taken = r.get("taken_as", prompt)
            rows.append(f"| {prompt}{'' if seen else ' *'} | {'=' if taken == prompt else taken} | {r['clip']} | "
                        f"{_fmt(mlp_r.get(prompt, {}).get('success_rate'), pct=True)} | "
                        f"{_fmt(r['success_rate'], pct=True)} | {_fmt(r['fall_rate'], pct=True)} | {judged} |")
        rows.append(f"| **all** | | | {_fmt(results['MLP']['success_rate'], pct=True)} | "
                    f"{_fmt(results['PDP']['success_rate'], pct=True)} | | |")
        conf = results["PDP"]["confusion"]
        judged = sorted({j for row in conf.values() for j in row})
        rows += ["", "PDP's confusion matrix (episodes; rows: the prompted clip, columns: what the judge saw):", "",
                 "| prompted → judged | " + " | ".join(judged) + " |", "|---" * (len(judged) + 1) + "|"]
        rows += [f"| {c} | " + " | ".join(str(row.get(j, 0)) for j in judged) + " |" for c, row in conf.items()]
        return "\n".join(rows)

    def figure(self, path: Path) -> str:
        """Left-foot first landings after a 15 % push, one colour per direction, over the
        ground-truth distribution (the paper's Figure 5)."""
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        truth = self.truth()
        policies = [("PDP", self.policy("push"))]
        if self.cfg.tables.get("baselines", True) and "baseline_betas" in self.cfg.tables:
            policies.append(("C-VAE beta " + f"{self.cfg.tables['baseline_betas'][0]:g}",
                             self.policy("push", "cvae", beta=float(self.cfg.tables["baseline_betas"][0]))))
        colours = {0.0: "tab:blue", 90.0: "tab:orange", 180.0: "tab:green", 270.0: "tab:red"}
        words = {0.0: "push forward", 90.0: "push to the left", 180.0: "push backward", 270.0: "push to the right"}
        fig, axes = plt.subplots(1, len(policies), figsize=(5 * len(policies), 5), squeeze=False)
        for ax, (label, ckpt) in zip(axes[0], policies):
            landings = self.evaluation(ckpt, pushes="id", fpc=True).get("left_touchdowns", {})
            for (d, f), pts in truth.items():
                if abs(f - 0.15) > 1e-9 or not len(pts):
                    continue
                # Plotted as the paper does: +x right, +y forward.
                ax.scatter(-pts[:, 1], pts[:, 0], s=90, color=colours[d], alpha=0.15, edgecolors="none")
                got = np.array(landings.get(f"{d:g}/{f:g}", []))
                if len(got):
                    ax.scatter(-got[:, 1], got[:, 0], s=22, color=colours[d], label=words[d])
            for d, colour in colours.items():
                a = np.radians(d)  # from the facing: 0 forward (+y here), 90 left (-x here)
                ax.annotate("", xytext=(0.0, 0.0), xy=(-0.3 * np.sin(a), 0.3 * np.cos(a)),
                            arrowprops={"arrowstyle": "->", "color": colour, "lw": 2})
            ax.set_xlim(-1.0, 1.0)
            ax.set_ylim(-0.8, 1.6)
            ax.set_title(f"{label}: left-foot landings after a 15 % push")
            ax.set_xlabel("right (m)")
            ax.set_ylabel("forward (m)")
            ax.set_aspect("equal")
            ax.grid(alpha=0.3)
            ax.legend(loc="lower right", fontsize=8)
        fig.text(0.5, 0.005, "shaded: the push expert's landings under the collection noise (our ground truth); "
                             "dots: the policy; arrows: push directions; origin: the pelvis at the push",
                 ha="center", fontsize=8)
        fig.tight_layout(rect=(0, 0.03, 1, 1))
        fig.savefig(path, dpi=110)
        plt.close(fig)
        return f"![Left-foot landings after a 15 % push]({path.name})"

    # ----------------------------------------------------------------------------- run
    def run(self) -> Path:
        start = time.time()
        t = self.cfg.tables
        sections: list[tuple[str, str]] = []
        if t.get("strategies") is not False:
            sections.append(("Sampling strategies (tracking; pushes in distribution)", self.strategies()))
        if "baseline_betas" in t:
            sections.append(("Baselines on pushes (C-VAE, MLP, PDP)", self.baselines()))
        if "ablation_noise" in t or "ablation_horizon" in t:
            sections.append(("Noise level and action horizon (pushes)", self.ablation()))
        if t.get("tracking_clips"):
            sections.append(("Tracking: MLP vs PDP on library and held-out (mirrored) clips", self.tracking()))
        if t.get("network_sizes"):
            sections.append(("Network size (tracking, the same data and steps)", self.network_sizes()))
        if self.cfg.text:
            sections.append(("Text to motion: PDP vs MLP per prompt", self.text_to_motion()))
        if t.get("figure", True) and "push" in self.cfg.experts:
            sections.append(("Foot placement (the paper's Figure 5)", self.figure(self.out / "foot_contacts.png")))
        return self._write(sections, time.time() - start)

    def _write(self, sections: list[tuple[str, str]], seconds: float) -> Path:
        import torch

        when = datetime.datetime.now(datetime.UTC).strftime("%Y-%m-%d %H:%M UTC")
        machine = (f"{platform.machine()}, {os.cpu_count()} cores, torch {torch.__version__}, "
                   f"load {os.getloadavg()[0]:.2f} at the end")
        lines = [f"# {self.cfg.title}", ""]
        if self.cfg.note:
            lines += [self.cfg.note, ""]
        train_s = sum(_last_wall(p.with_suffix(".csv")) for p in self.policies)
        lines += [f"Generated {when} on {machine}, seed {self.cfg.seed}: this run {seconds / 60:.1f} min (reused "
                  f"artifacts count zero); the {len(self.policies)} policies trained {train_s / 60:.0f} min in all "
                  "(their logs).", "",
                  "Evaluation: " + ", ".join(f"{k} {v}" for k, v in self.ev.items()) + "; policies re-plan every "
                  "step (the paper's inference); push success = no fall within 6 s after the push; tracking "
                  "errors over successful episodes (PHC style); FPC = mean distance (mm) from each pushed "
                  "rollout's first left-foot landing to the nearest landing of the push expert under the "
                  "collection noise for the same push (our ground truth: no human push data ships).", ""]
        for title, body in sections:
            lines += [f"## {title}", "", body, ""]
        lines += ["## Experts", ""] + [f"- {task}: {', '.join(map(str, e))}" for task, e in self.cfg.experts.items()]
        lines += ["", "## Datasets", "", "| dataset | rows | episodes | strategy | noise |", "|---|---|---|---|---|"]
        lines += [f"| {k} | {v['rows']:,} | {v['episodes']} | {v['strategy']} | {v['noise']} |"
                  for k, v in self.datasets.items()]
        lines += ["", "## Commands (equivalent CLI calls of every artifact)", "", "```"]
        lines += list(dict.fromkeys(self.commands)) + ["```", ""]
        page = self.out / "README.md"
        page.write_text("\n".join(lines))
        (self.out / "results.json").write_text(json.dumps({"config": dataclasses.asdict(self.cfg),
                                                           "datasets": self.datasets, "generated": when,
                                                           "machine": machine}, indent=2, default=str))
        return page
