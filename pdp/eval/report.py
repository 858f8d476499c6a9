"""`pdp report --config FILE --out DIR`: the paper's experiments on our data, as markdown tables
and PNG figures.

A TOML config (``report_config``) names the experts, the collection, training and evaluation
settings, and which tables to make. ``Report`` asks for each table's artifacts (datasets,
policies, evaluations, the push expert's ground truth) from the config's ``work`` folder
(``report_cache``: keyed by their settings, so a stopped report picks up where it left off, a
changed setting makes its artifacts again, and two tables that need the same policy train it
once), renders them (``report_tables``, ``report_figure``, ``report_bench``; the equivalent
CLI calls: ``report_commands``) and writes the output folder: ``README.md`` (tables, commands,
checkpoints, seeds, dataset metadata, machine, date), ``results.json`` and
``foot_contacts.png``.
"""

from __future__ import annotations

import dataclasses
import datetime
import json
import os
import platform
import time
from pathlib import Path

import numpy as np

from pdp.checkpoint import CheckpointError, read_checkpoint
from pdp.data.collect import CollectConfig
from pdp.eval import report_tables as tables
from pdp.eval.report_bench import network_bench, training_seconds
from pdp.eval.report_cache import ArtifactCache, file_digest, label_of
from pdp.eval.report_commands import collect_command, eval_command, text_eval_command, train_command
from pdp.eval.report_config import ReportConfig, ReportError


def _label(*names: str, **kw) -> str:
    """An artifact's label from its settings: ``_label("push", "mlp", n=0.1)`` is push-mlp-n0.1."""
    return "-".join([*names, *(f"{k}{v:g}" if isinstance(v, float) else f"{k}{v}" for k, v in kw.items()
                              if v is not None)])


class Report:
    """One run of a report: each table's artifacts from the cache, the rendered tables, the page."""

    def __init__(self, cfg: ReportConfig, out: str | Path, *, progress: bool = False) -> None:
        self.cfg, self.out, self.progress = cfg, Path(out), progress
        self.cache = ArtifactCache(cfg.work)
        self.out.mkdir(parents=True, exist_ok=True)
        self.commands: list[str] = []
        self.datasets: dict[str, dict] = {}
        self.policies: set[Path] = set()
        self.noise = cfg.noise
        self._digests: dict[str, str] = {}
        self._push_checked = False

    # ----------------------------------------------------------------------------- artifacts
    def experts(self, task: str) -> list[str]:
        files = getattr(self.cfg.experts, task)
        if not files:
            raise ReportError(f"the config lists no experts for the {task} task ([experts] {task} = [...])")
        return list(files)

    def _digest(self, path: str) -> str:
        if path not in self._digests:
            self._digests[path] = file_digest(path)
        return self._digests[path]

    def dataset(self, task: str, strategy: str, noise: float | None = None) -> Path:
        """The dataset of ``task``'s experts under ``strategy`` (``noise``: else [collect]'s)."""
        from pdp.data.collect import collect
        from pdp.data.dataset import Dataset

        experts = self.experts(task)
        c = self.cfg.collect_config(task, strategy, noise)
        # these came after the caches of earlier reports; at their defaults they stay out of the key
        later = ("clips", "drop_failed", "caption_lead_s", "balance_clips", "entry_from", "entry_anchor_s",
                 "actor")
        settings = {"experts": experts, "expert_files": {p: self._digest(p) for p in experts},
                    **{k: v for k, v in dataclasses.asdict(c).items() if k not in later or v}}

        def make(path: Path) -> None:
            if path.exists():
                import shutil

                shutil.rmtree(path)  # a collection that stopped: start it again
            collect(experts, path, c, progress=self.progress)

        path = self.cache.fetch("data", _label(task, strategy, n=c.noise), settings, ".zarr", make)
        self.commands.append(collect_command(experts, c, path))
        ds = Dataset(path)
        self.datasets[path.name] = {"rows": ds.num_steps, "episodes": ds.num_episodes, **{
            k: ds.meta.get(k) for k in ("strategy", "noise", "experts", "clips", "control_dt")}}
        return path

    def policy(self, task: str, kind: str = "diffusion", *, strategy: str = "noisy-clean", noise: float | None = None,
               beta: float | None = None, horizon: int | None = None, net: tuple[int, int, int] | None = None) -> Path:
        """A ``kind`` policy for ``task`` on its dataset, with a table's beta, action horizon or
        network over [train]'s; its label names what differs from the task's shared settings."""
        from pdp.policy.train import BCTrainer

        data = self.dataset(task, strategy, noise)
        t = self.cfg.train_config(task, kind, beta=beta, horizon=horizon, net=net)
        shared = self.cfg.train_config(task, kind)
        t_net, shared_net = ((c.emb, c.encoder_layers, c.decoder_layers) for c in (t, shared))
        label = _label(task, kind, strategy, n=self.cfg.collect_config(task, strategy, noise).noise,
                       b=t.beta if kind == "cvae" else None,
                       h=t.action_horizon if t.action_horizon != shared.action_horizon else None,
                       e=t.emb if t_net != shared_net else None,
                       l=f"{t.encoder_layers}x{t.decoder_layers}" if t_net != shared_net else None)
        # init and text_dropout came after the caches of earlier reports; unset they stay out of the key
        settings = {"dataset": data.name,
                    **{k: v for k, v in dataclasses.asdict(t).items()
                       if k not in ("dataset", "out", "init", "text_dropout") or v}}

        def make(out: Path) -> None:
            cfg = dataclasses.replace(t, dataset=str(data), out=str(out))
            trainer = BCTrainer(cfg, resume=out.exists())
            if trainer.step < cfg.steps:
                trainer.run(progress=self.progress)
                if trainer.step < cfg.steps:  # stopped (Ctrl-C / SIGTERM): saved; the next run resumes it
                    raise KeyboardInterrupt(f"{out} stopped at step {trainer.step} of {cfg.steps}")

        out = self.cache.fetch("policies", label, settings, ".pt", make)
        self.commands.append(train_command(dataclasses.replace(t, dataset=str(data), out=str(out))))
        self.policies.add(out)
        return out

    def evaluation(self, ckpt: Path, *, pushes: str | None = None, clips: list[str] | None = None,
                   fpc: bool = False, action_noise: float = 0.0) -> dict:
        """A policy tracking its clips (or ``clips``), or under ``pushes`` ("id" / "ood"; ``fpc``:
        with the foot-placement error against the ground truth); ``action_noise`` on its actions
        (the expert's reference row)."""
        from pdp.eval.runner import evaluate

        ev = self.cfg.eval
        seconds = ev.push_seconds if pushes else ev.seconds
        truth = self.cache.path("evals", *self._truth_artifact(), ".json") if fpc else None
        settings = {"policy": ckpt.name, "episodes": ev.episodes, "seconds": seconds, "seed": self.cfg.seed,
                    "pushes": pushes, "clips": clips, "fpc_truth": truth and truth.name,
                    "sampling_steps": ev.sampling_steps, "sampler": ev.sampler, "execute": 1}
        if action_noise:  # only then: the noiseless evaluations keep the keys they were cached under
            settings["action_noise"] = action_noise
        name = label_of(ckpt)
        if not ckpt.is_relative_to(self.cache.root):  # a finished checkpoint ([tables] push_policy, an expert)
            settings["policy_file"], name = self._digest(str(ckpt)), f"file-{ckpt.stem}"
        label = _label(name, *[pushes] if pushes else [], *[c.replace(":", "_") for c in clips or []],
                       n=action_noise or None)
        r = self.cache.fetch_json("evals", label, settings, lambda: evaluate(
            ckpt, episodes=ev.episodes, seconds=seconds, seed=self.cfg.seed, pushes=pushes, clips=clips,
            fpc_truth=self.truth() if fpc else None, steps=ev.sampling_steps, sampler=ev.sampler, execute=1,
            action_noise=action_noise))
        self.commands.append(eval_command(ckpt, episodes=ev.episodes, seconds=seconds, seed=self.cfg.seed,
                                          pushes=pushes, out=self.cache.path("evals", label, settings, ".json"),
                                          action_noise=action_noise))
        return r

    def prompts(self) -> dict[str, str]:
        from pdp.eval.prompts import read_prompts

        p = self.cfg.text.prompts
        if isinstance(p, dict):
            return dict(p)
        try:
            return read_prompts(p)
        except ValueError as e:
            raise ReportError(f"[text] prompts: {e}") from None

    def text_evaluation(self, ckpt: Path) -> dict:
        """A text policy's success per prompt ([text] prompts, episodes, seconds)."""
        from pdp.eval.prompts import PROTOCOL, evaluate_text

        text, ev = self.cfg.text, self.cfg.eval
        prompts = self.prompts()
        settings = {"policy": ckpt.name, "prompts": prompts, "episodes": text.episodes, "seconds": text.seconds,
                    "seed": self.cfg.seed, "sampling_steps": ev.sampling_steps, "sampler": ev.sampler,
                    "protocol": PROTOCOL}
        label = _label(label_of(ckpt), "prompts")
        r = self.cache.fetch_json("evals", label, settings, lambda: evaluate_text(
            ckpt, prompts, episodes=text.episodes, seconds=text.seconds, seed=self.cfg.seed,
            steps=ev.sampling_steps, sampler=ev.sampler))
        self.commands.append(text_eval_command(
            ckpt, episodes=text.episodes, seconds=text.seconds, seed=self.cfg.seed,
            prompts_file=text.prompts if isinstance(text.prompts, str) else None,
            out=self.cache.path("evals", label, settings, ".json")))
        return r

    def _truth_artifact(self) -> tuple[str, dict]:
        """The ground truth's label and settings: the first push expert under the collection noise."""
        expert = self.experts("push")[0]
        return _label("truth", n=self.noise, e=self.cfg.eval.truth_episodes), {
            "expert": expert, "expert_file": self._digest(expert), "episodes": self.cfg.eval.truth_episodes,
            "noise": self.noise, "seconds": self.cfg.eval.push_seconds, "seed": self.cfg.seed + 1000}

    def truth(self) -> dict:
        """The ground-truth landings of the id push conditions (the push expert under collection noise)."""
        from pdp.eval.runner import ground_truth_touchdowns

        label, s = self._truth_artifact()

        def compute() -> list:
            t = ground_truth_touchdowns(s["expert"], episodes=s["episodes"], noise=s["noise"], seconds=s["seconds"],
                                        seed=s["seed"])
            return [[d, f, v.tolist()] for (d, f), v in t.items()]

        return {(d, f): np.array(v) for d, f, v in self.cache.fetch_json("evals", label, s, compute)}

    # ----------------------------------------------------------------------------- tables
    def strategies(self) -> str:
        rows = []
        for s in self.cfg.tables.strategies:
            track = self.evaluation(self.policy("track", strategy=s)) if self.cfg.experts.track else {}
            push = (self.evaluation(self.policy("push", strategy=s), pushes="id", fpc=True)
                    if self.cfg.experts.push else {})
            rows.append((s, track, push))
        return tables.strategies_table(rows)

    def push_checkpoint(self) -> Path | None:
        """[tables] push_policy, a finished push policy evaluated as it is beside the ones the
        report trains; checked to be trained on the report's push dataset, which the baselines
        then learn from. None where the config names none."""
        given = self.cfg.tables.push_policy
        if not given:
            return None
        if self._push_checked:
            return Path(given)
        path = Path(given)
        try:
            ckpt = read_checkpoint(path)
        except (OSError, CheckpointError) as e:
            raise ReportError(f"[tables] push_policy: {e}") from None
        if ckpt.get("format") != "pdp-policy" or ckpt.get("task") != "push":
            raise ReportError(f"[tables] push_policy: {path} is not a push policy (a `pdp train --task push` "
                              f"checkpoint); found {ckpt.get('format')!r}, task {ckpt.get('task')!r}")
        meta = ckpt.get("dataset_meta") or {}
        ours = {"experts": self.experts("push"),
                "config": json.loads(json.dumps(dataclasses.asdict(self.cfg.collect_config("push", "noisy-clean"))))}
        # a setting its recorded config lacks came after that collection, which ran with its default
        defaults = json.loads(json.dumps(dataclasses.asdict(CollectConfig())))
        theirs = {"experts": list(meta.get("experts") or []),
                  "config": {**defaults, **dict(meta.get("config") or {})}}
        differ = ([f"experts {theirs['experts']} (the report's {ours['experts']})"]
                  if theirs["experts"] != ours["experts"] else [])
        differ += [f"{k} {theirs['config'].get(k)!r} (the report's {v!r})" for k, v in ours["config"].items()
                   if theirs["config"].get(k) != v]
        if differ:
            raise ReportError(f"[tables] push_policy: {path} was trained on other data than the report's push "
                              f"dataset: {'; '.join(differ)}. Set [experts] push, [collect] and the seed as "
                              "its card's collect command, or leave push_policy out to train one")
        self.dataset("push", "noisy-clean")  # the data it learnt from, listed with the others
        self._push_checked = True  # the baselines and the figure both ask: read and check it once
        return path

    def _pushes(self, first: str, second: str, ckpt: Path, action_noise: float = 0.0) -> tuple[str, str, dict, dict]:
        return (first, second, self.covered(self.evaluation(ckpt, pushes="id", fpc=True, action_noise=action_noise)),
                self.evaluation(ckpt, pushes="ood", action_noise=action_noise))

    def covered(self, r: dict) -> dict:
        """``r`` (an id push evaluation) with its foot placement coverage against the ground truth,
        from the landings it stores (so an evaluation cached before the metric has it too)."""
        from pdp.eval.runner import placement_coverage

        mine = {tuple(float(x) for x in k.split("/")): np.array(v) for k, v in r.get("left_touchdowns", {}).items()}
        return {**r, "coverage_mm": placement_coverage(mine, self.truth())}

    def baselines(self) -> str:
        rows = [self._pushes("C-VAE", f"{b:g}", self.policy("push", "cvae", beta=b))
                for b in self.cfg.tables.baseline_betas]
        rows.append(self._pushes("MLP", "–", self.policy("push", "mlp")))
        if self.cfg.tables.train_pdp:
            rows.append(self._pushes("PDP", "–", self.policy("push")))
        shipped = self.push_checkpoint()
        if shipped is not None:
            rows.append(self._pushes(f"PDP, {shipped}", "–", shipped))
        if self.cfg.tables.expert_row:
            # the ground truth's own process on the policies' seed: what a policy reproducing the
            # truth's distribution scores (FPC pays for every landing in the sparser of its modes)
            expert = Path(self.experts("push")[0])
            rows.append(self._pushes(f"Reference: push expert {expert.name} + noise {self.noise:g} (the truth's "
                                     "process, the policies' seed)", "–", expert, action_noise=self.noise))
        return tables.baselines_table(rows)

    def ablation(self) -> str:
        rows = []
        for n in self.cfg.tables.ablation_noise:
            # noise 0 is clean-state clean-action data (the strategy table's policy)
            ckpt = self.policy("push", noise=n) if n > 0 else self.policy("push", strategy="clean-clean")
            rows.append(self._pushes(f"{n:g}", "1", ckpt))
        shared_horizon = self.cfg.train_config("push", "diffusion").action_horizon
        for h in self.cfg.tables.ablation_horizon:
            if h == shared_horizon and self.noise in self.cfg.tables.ablation_noise:
                continue  # a row above
            rows.append(self._pushes(f"{self.noise:g}", f"{h}", self.policy("push", horizon=h)))
        return tables.ablation_table(rows)

    def tracking(self) -> str:
        clips = list(self.cfg.tables.tracking_clips)
        rows = []
        for kind, method in (("mlp", "MLP"), ("diffusion", "PDP")):
            ckpt = self.policy("track", kind)
            mirrored = [f"{c}:mirrored" for c in clips]
            for clip_set, cs in (("library (trained on)", clips), ("mirrored (held out)", mirrored)):
                rows.append((method, clip_set, cs, self.evaluation(ckpt, clips=cs)))
        return tables.tracking_table(rows)

    def network_sizes(self) -> str:
        """Tracking policies of several sizes on the same data: what the smaller network costs."""
        rows = []
        for net in self.cfg.tables.network_sizes:
            ckpt = self.policy("track", net=net)
            bench = network_bench(ckpt, batch=self.cfg.train_config("track", "diffusion", net=net).batch,
                                  sampling_steps=self.cfg.eval.sampling_steps, sampler=self.cfg.eval.sampler)
            rows.append((net, bench, self.evaluation(ckpt)))
        return tables.network_sizes_table(rows)

    def text_to_motion(self) -> str:
        """PDP vs MLP success per prompt, and PDP's confusion matrix (asked clip -> judged clip)."""
        from pdp.eval.prompts import alternatives
        from pdp.motion.library import MotionLibrary

        mlp, pdp = (self.text_evaluation(self.policy("text", kind)) for kind in ("mlp", "diffusion"))
        lib = MotionLibrary.default()
        clips = {r["clip"] for r in pdp["prompts"].values()}
        return tables.text_to_motion_table(mlp, pdp, episodes=self.cfg.text.episodes, seconds=self.cfg.text.seconds,
                                           captions={c: [t for a in alternatives(c) if a in lib for t in lib.captions(a)]
                                                     for c in clips})

    def figure(self, path: Path) -> str:
        """Left-foot first landings after a 15 % push of PDP (and the first beta's C-VAE) over the
        ground truth."""
        from pdp.eval.report_figure import foot_contacts_figure

        policies = [("PDP", self.policy("push"))] if self.cfg.tables.train_pdp else []
        shipped = self.push_checkpoint()
        if shipped is not None:
            policies.append((f"PDP, {shipped.name}", shipped))
        betas = self.cfg.tables.baseline_betas
        if self.cfg.tables.baselines and betas:
            policies.append((f"C-VAE beta {betas[0]:g}", self.policy("push", "cvae", beta=betas[0])))
        panels = [(label, self.evaluation(ckpt, pushes="id", fpc=True).get("left_touchdowns", {}))
                  for label, ckpt in policies]
        return foot_contacts_figure(self.truth(), panels, path)

    # ----------------------------------------------------------------------------- run
    def run(self) -> Path:
        start = time.time()
        t = self.cfg.tables
        sections: list[tuple[str, str]] = []
        if t.strategies:
            sections.append(("Sampling strategies (tracking; pushes in distribution)", self.strategies()))
        if t.baseline_betas:
            sections.append(("Baselines on pushes (C-VAE, MLP, PDP)", self.baselines()))
        if t.ablation_noise or t.ablation_horizon:
            sections.append(("Noise level and action horizon (pushes)", self.ablation()))
        if t.tracking_clips:
            sections.append(("Tracking: MLP vs PDP on library and held-out (mirrored) clips", self.tracking()))
        if t.network_sizes:
            sections.append(("Network size (tracking, the same data and steps)", self.network_sizes()))
        if self.cfg.text is not None:
            sections.append(("Text to motion: PDP vs MLP per prompt", self.text_to_motion()))
        if t.figure and self.cfg.experts.push:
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
        train_s = sum(training_seconds(p.with_suffix(".csv")) for p in self.policies)
        lines += [f"Generated {when} on {machine}, seed {self.cfg.seed}: this run {seconds / 60:.1f} min (reused "
                  f"artifacts count zero); the {len(self.policies)} policies trained {train_s / 60:.0f} min in all "
                  "(their logs).", "",
                  "Evaluation: " + ", ".join(f"{k} {v}" for k, v in dataclasses.asdict(self.cfg.eval).items())
                  + "; policies re-plan every "
                  "step (the paper's inference); push success = no fall within 6 s after the push; tracking "
                  "errors over successful episodes (PHC style); FPC = mean distance (mm) from each pushed "
                  "rollout's first left-foot landing to the nearest landing of the push expert under the "
                  "collection noise for the same push (our ground truth: no human push data ships); "
                  "coverage = its other direction, the mean distance (mm) from each ground-truth landing to the "
                  "nearest of the policy's for the same push (FPC alone rewards a policy that always lands on "
                  "one mode of the truth; coverage charges it for the modes it never lands on).", ""]
        for title, body in sections:
            lines += [f"## {title}", "", body, ""]
        lines += ["## Experts", ""] + [f"- {task}: {', '.join(e)}" for task, e in self.cfg.experts.listed().items()]
        lines += ["", "## Datasets", "", tables.datasets_table(self.datasets)]
        lines += ["", "## Commands (equivalent CLI calls of every artifact)", "", "```"]
        lines += list(dict.fromkeys(self.commands)) + ["```", ""]
        page = self.out / "README.md"
        page.write_text("\n".join(lines))
        (self.out / "results.json").write_text(json.dumps({"config": self.cfg.as_table(),
                                                           "datasets": self.datasets, "generated": when,
                                                           "machine": machine}, indent=2, default=str))
        return page
