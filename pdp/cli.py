"""`pdp <command>`: the offline pipeline's command line."""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
from pathlib import Path

from pdp.data.dataset import DatasetError
from pdp.checkpoint import CheckpointError
from pdp.motion.clip import ClipError
from pdp.eval.report import ReportError


def _clip_from_name_or_file(ref: str):
    from pdp.motion.io import load_any
    from pdp.motion.library import MotionLibrary

    if Path(ref).suffix and Path(ref).exists():
        return load_any(ref)
    lib = MotionLibrary.default()
    if ref in lib:
        return lib.get(ref)
    if Path(ref).suffix:
        raise ClipError(f"{ref}: no such file")
    return lib.get(ref)  # raises with the list of names


def cmd_clips(args: argparse.Namespace) -> int:
    from pdp.motion.library import MotionLibrary

    lib = MotionLibrary.default()
    rows = []
    for name in lib.names():
        clip = lib.get(name)
        rows.append({"name": name, "duration_s": round(clip.duration, 3), "fps": round(clip.fps, 3),
                     "loop": clip.loop, "captions": lib.captions(name)})
    if args.json:
        print(json.dumps(rows, indent=2))
        return 0
    for r in rows:
        print(f"{r['name']:<16} {r['duration_s']:6.2f} s  {'loop' if r['loop'] else 'once':<4}  {r['captions'][0]}")
        for c in r["captions"][1:]:
            print(f"{'':<16} {'':8}  {'':<4}  {c}")
    return 0


def cmd_import(args: argparse.Namespace) -> int:
    from pdp.motion.bvh import write_bvh
    from pdp.motion.io import import_file, save_npz
    from pdp.motion.skeletons import read_joint_map

    if (args.map or args.preview) and Path(args.file).suffix.lower() != ".bvh":
        raise ClipError(f"{args.file}: --map and --preview apply to .bvh files only")
    clip, inferred = import_file(args.file, mapping=read_joint_map(args.map) if args.map else None, floor=args.floor)
    if args.name:
        clip.name = args.name
    if args.fps:
        clip = clip.resample(args.fps)
    save_npz(clip, args.out)
    print(f"{args.out}: {clip.name}, {clip.num_frames} frames at {clip.fps:.2f} fps ({clip.duration:.2f} s)")
    if inferred:
        print(f"{args.file}: {inferred}")
    if args.preview:
        write_bvh(clip, args.preview)
        print(f"{args.preview}: preview on our skeleton (metres, Y up, facing +X; opens in Blender)")
    return 0


def cmd_export(args: argparse.Namespace) -> int:
    from pdp.motion.bvh import write_bvh
    from pdp.motion.io import save_npz
    from pdp.motion.render import RenderError, write_mp4

    clip = _clip_from_name_or_file(args.clip)
    fmt = args.format or Path(args.out).suffix.lstrip(".").lower()
    if fmt not in ("bvh", "npz", "mp4"):
        raise ClipError(f"{args.out}: unknown export format {fmt!r}; use --format bvh, npz or mp4")
    if fmt == "mp4":
        try:  # every frame of the clip at its own rate, as the BVH and npz keep them
            write_mp4(clip.qpos, clip.fps, args.out)
        except RenderError as e:  # no GL backend, or ffmpeg failed: one line, like the other export errors
            raise ClipError(f"{args.out}: {e}") from None
    else:
        (write_bvh if fmt == "bvh" else save_npz)(clip, args.out)
    print(f"{args.out}: {clip.name} as {fmt}, {clip.num_frames} frames")
    return 0


def cmd_stitch(args: argparse.Namespace) -> int:
    from pdp.motion.io import save_npz
    from pdp.motion.library import MotionLibrary
    from pdp.motion.stitch import StitchConfig, random_sequence, stitch

    lib = MotionLibrary.default()
    if args.plan:
        seq = stitch(lib, [(c, args.segment[1]) for c in args.clips], name=Path(args.out).stem)
    else:
        try:
            cfg = StitchConfig(seconds=args.seconds, segment_s=tuple(args.segment))
        except ValueError as e:
            raise ClipError(str(e)) from None
        seq = random_sequence(lib, args.clips, cfg, seed=args.seed, name=Path(args.out).stem)
    save_npz(seq, args.out)
    bridges = sum(s.bridge for s in seq.segments)
    print(f"{args.out}: {seq.duration:.1f} s, {len(seq.segments) - bridges} clips and {bridges} bridges: "
          + " ".join(s.clip for s in seq.segments if not s.bridge))
    return 0


def cmd_bench_env(args: argparse.Namespace) -> int:
    from pdp.sim.bench import bench_env, format_table

    result = bench_env(seconds=args.seconds)
    print(format_table(result))
    if args.json:
        Path(args.json).write_text(json.dumps(result, indent=2))
    return 0


def cmd_bench_sandbox(args: argparse.Namespace) -> int:
    from app.bench import bench_sandbox, format_table

    result = bench_sandbox(args.checkpoint, seconds=args.seconds, sessions=args.sessions,
                           load_seconds=args.load_seconds, prompts=args.prompt, batched=not args.unbatched)
    print(format_table(result))
    if args.json:
        Path(args.json).write_text(json.dumps(result, indent=2))
    return 0


DEFAULT_SAMPLES = 20e6
"""A new expert run's ``--samples``; a resumed run keeps its own unless the line sets one."""


def _reward_item(text: str) -> tuple[str, float]:
    """``--reward NAME=VALUE``: one field of RewardWeights (a weight or an exponential's scale)."""
    from pdp.sim.terms import RewardWeights

    names = [f.name for f in dataclasses.fields(RewardWeights)]
    name, sep, value = text.partition("=")
    try:
        number = float(value)
    except ValueError:
        number = float("nan")
    if not sep or name not in names or not number >= 0:
        raise argparse.ArgumentTypeError(f"{text!r}: give NAME=VALUE, VALUE >= 0, NAME one of {', '.join(names)}")
    return name, number


def _expert_config(args: argparse.Namespace, clips: tuple[str, ...]):
    """The ExpertConfig that ``pdp train-expert``'s flags describe."""
    from pdp.expert.config import ExpertConfig
    from pdp.expert.curriculum import CurriculumConfig
    from pdp.expert.ppo import PPOConfig
    from pdp.sim.terms import RewardWeights
    from pdp.sim.tracking import PushConfig, TrackingConfig

    return ExpertConfig(
        clips=clips, num_envs=args.envs, steps_per_iter=args.steps, hidden=_hidden(args),
        total_samples=int(DEFAULT_SAMPLES if args.samples is None else args.samples),
        min_std=args.min_std, seed=args.seed, threads=args.threads, checkpoint_every_s=args.checkpoint_every,
        ppo=PPOConfig(epochs=args.epochs, minibatch=args.minibatch, gamma=args.gamma, lr=args.lr,
                      demo_coef=args.demo_weight if args.demos else 0.0),
        demos=tuple(args.demos),
        sequences=args.sequences, sequence_seconds=args.sequence_seconds, sequence_seed=args.sequence_seed,
        critic_warmup=args.critic_warmup,
        tracking=TrackingConfig(push=PushConfig(enabled=args.push, fraction=tuple(args.push_fraction)), phase=args.phase,
                                entry_anchor_s=args.entry_anchor if args.entry_from else 0.0,
                                bridge_anchor_s=args.bridge_anchor,
                                terminate_distance=args.terminate_distance, terminate_on=args.terminate_on,
                                heading=args.heading),
        rewards=RewardWeights(**dict(args.reward)),
        curriculum=CurriculumConfig(entry_clips=tuple(args.entry_from),
                                    entry_fraction=args.entry_fraction if args.entry_from else 0.0,
                                    focus_fraction=args.focus_failures, focus_lead_s=args.focus_lead,
                                    focus_on=args.focus_on, blend_starts=args.blend_starts),
    )


def _hidden(args: argparse.Namespace) -> tuple[int, ...]:
    """``--hidden``, else a warm start's own layers (``--init``), else the config's default."""
    from pdp.configs import field_default
    from pdp.expert.checkpoint import load_expert
    from pdp.expert.config import ExpertConfig

    if args.hidden:
        return tuple(args.hidden)
    if args.init and not args.resume:
        return load_expert(args.init)[1].hidden
    return field_default(ExpertConfig, "hidden")


def resumed_expert_config(args: argparse.Namespace):
    """``--resume``: the run's own settings, so a later sitting needs only ``--out DIR --resume``.
    --threads, --samples (else the run's own) and --checkpoint-every apply to the new sitting;
    any other flag set to a value other than its default and the run's is an error that names it."""
    from pdp.checkpoint import load_checkpoint
    from pdp.expert.config import RESUME_FREE, ExpertConfig, config_differences
    from pdp.runs import describe_differences

    path = Path(args.out) / "checkpoint.pt"
    if not path.exists():
        raise CheckpointError(f"{path}: no run to resume here (start it without --resume)")
    saved = ExpertConfig.from_dict(load_checkpoint(path, expect="pdp-expert-run")["config"])
    clips = tuple(args.clips) if args.clips else saved.clips
    given = _expert_config(args, clips)
    flagged = config_differences(_expert_config(args.defaults, clips), given)  # the flags set on this line
    conflicts = {k: v for k, v in config_differences(saved, given).items() if k in flagged or k == "clips"}
    if conflicts:
        raise CheckpointError(f"{path}: the run was started with other settings ({describe_differences(conflicts)}); "
                              "drop those flags to continue it, or start a new --out")
    free = [f for f in RESUME_FREE if f != "total_samples" or args.samples is not None]
    return dataclasses.replace(saved, **{f: getattr(given, f) for f in free})


def cmd_train_expert(args: argparse.Namespace) -> int:
    from pdp.expert.train import Trainer, reference_problems
    from pdp.sim.reference import library_clip
    from pdp.motion.library import MotionLibrary

    if not args.resume and not args.clips:
        raise ClipError("name the --clips to train (or --resume the run in --out)")
    try:
        cfg = resumed_expert_config(args) if args.resume else _expert_config(args, tuple(args.clips))
    except ValueError as e:  # a setting out of its range (the config's own check, naming its field)
        print(f"pdp train-expert: error: {e}; see pdp train-expert --help for the flag that sets it", file=sys.stderr)
        return 2
    lib = MotionLibrary.default()
    for c in cfg.clips:
        for problem in reference_problems(library_clip(c, lib)):  # also a clear error for an unknown name
            print(f"pdp train-expert: warning: {problem}", file=sys.stderr)
    if args.init_std is not None and (not args.init or args.resume):
        print(f"pdp train-expert: error: --init-std {args.init_std} sets the exploration noise of a warm start: "
              "give --init (not --resume)", file=sys.stderr)
        return 2
    try:
        trainer = Trainer(cfg, args.out, resume=args.resume, init=args.init, init_std=args.init_std)
    except ValueError as e:
        print(f"pdp train-expert: error: {e}", file=sys.stderr)
        return 2
    if trainer.samples >= cfg.total_samples:
        print(f"pdp train-expert: {args.out} already has {trainer.samples:,} samples, its --samples is "
              f"{cfg.total_samples:,}: give a larger --samples to train it on", file=sys.stderr)
        return 0
    row = trainer.run(max_seconds=args.max_minutes * 60 if args.max_minutes else None, progress=not args.quiet)
    print(f"{args.out}: {trainer.samples:,} samples in {trainer.wall / 60:.1f} min, "
          f"episode length {row.get('episode_length', float('nan')):.0f} steps")
    return 0


def cmd_distill(args: argparse.Namespace) -> int:
    from pdp.expert.distill import DistillConfig, Distiller

    try:
        cfg = DistillConfig(teachers=tuple(args.teachers), clips=tuple(args.clips or ()), num_envs=args.envs,
                            steps_per_iter=args.steps, total_samples=int(args.samples), hidden=tuple(args.hidden),
                            action_noise=args.action_noise, teacher_iters=args.teacher_iters, buffer=args.buffer,
                            epochs=args.epochs, lr=args.lr, threads=args.threads, seed=args.seed,
                            checkpoint_every_s=args.checkpoint_every)
        if args.student and not args.demos_out:
            raise ValueError("--student goes with --demos-out (the DAgger set of that student)")
        distiller = Distiller(cfg, args.out, resume=args.resume)
        if args.student:
            distiller.take_student(args.student)
    except (ValueError, CheckpointError) as e:
        print(f"pdp distill: error: {e}", file=sys.stderr)
        return 2
    if args.demos_out:
        from pdp.expert.demos import save_demos

        obs, labels = distiller.dagger_set(args.demo_rows)
        save_demos(args.demos_out, obs, labels, {"student": args.student or str(Path(args.out) / "expert.pt"),
                                                 "samples": distiller.samples, "teachers": list(cfg.teachers),
                                                 "action_noise": cfg.action_noise, "seed": cfg.seed})
        distiller.sim.close()
        print(f"{args.demos_out}: {len(obs):,} states the student visits, labelled by their clips' teachers")
        return 0
    row = distiller.run(max_seconds=args.max_minutes * 60 if args.max_minutes else None)
    print(f"{args.out}: {distiller.samples:,} samples in {distiller.wall / 60:.1f} min, loss {row.get('loss', float('nan')):.4f}, "
          f"failures {100 * row.get('failure_share', float('nan')):.0f} % of the episodes that ended")
    return 0


def cmd_eval_expert(args: argparse.Namespace) -> int:
    from pdp.eval.experts import evaluate_expert, format_result

    if args.stitched:
        from pdp.eval.stitched import evaluate_stitched, format_stitched

        result = evaluate_stitched(args.checkpoint, sequences=args.stitched, seconds=args.seconds, seed=args.seed,
                                   clips=args.clips, action_noise=args.action_noise,
                                   bridge_anchor_s=args.bridge_anchor)
        print(format_stitched(result))
        if args.json:
            Path(args.json).write_text(json.dumps(result, indent=2))
        return 0
    if args.entry_anchor is not None and not args.entry_from:
        print("pdp eval-expert: error: --entry-anchor sets how entries are anchored; give --entry-from too",
              file=sys.stderr)
        return 2
    result = evaluate_expert(args.checkpoint, episodes=args.episodes, action_noise=args.action_noise,
                             push_fraction=args.push_fraction, seed=args.seed, clips=args.clips,
                             entry_from=args.entry_from, every_start=args.every_start, seconds=args.seconds,
                             entry_anchor_s=args.entry_anchor)
    print(format_result(result))
    if args.json:
        Path(args.json).write_text(json.dumps(result, indent=2))
    return 0


def cmd_collect(args: argparse.Namespace) -> int:
    try:
        return _collect(args)
    except ValueError as e:  # a bad setting or clip: named in the message
        print(f"pdp collect: error: {e}", file=sys.stderr)
        return 2


def collect_config(args: argparse.Namespace):
    """The ``CollectConfig`` of `pdp collect`'s arguments."""
    from pdp.data.collect import CollectConfig

    return CollectConfig(strategy=args.strategy, noise=args.noise, episodes=args.episodes,
                         episode_seconds=args.episode_seconds, recovery_fraction=args.recovery_fraction,
                         transition_fraction=args.transition_fraction,
                         transition_seconds=args.transition_seconds, entry_from=tuple(args.entry_from or ()),
                         entry_anchor_s=args.entry_anchor, sequences=args.sequences,
                         sequence_seconds=args.sequence_seconds, sequence_seed=args.sequence_seed,
                         caption_lead_s=args.caption_lead, clips=tuple(args.clips or ()),
                         drop_failed=args.drop_failed, balance_clips=args.balance_clips, num_envs=args.envs,
                         seed=args.seed, actor=args.actor or "", retime_s=args.retime,
                         anchor_actor=args.anchor_actor)


def _collect(args: argparse.Namespace) -> int:
    from pdp.data.collect import collect

    cfg = collect_config(args)
    actor = None
    if args.actor:
        from pdp.policy.controller import load_controller

        if args.ray is not None:
            print("pdp collect: error: --actor runs in this process; leave --ray out", file=sys.stderr)
            return 2
        actor = load_controller(args.actor, sampler="ddim", steps=3)  # sampled as `pdp eval` and the sandbox do
    if args.ray is not None:
        from pdp.data.shards import collect_ray

        r = collect_ray(args.experts, args.out, cfg, shards=args.shards or 2,
                        address=None if args.ray == "local" else args.ray)
        print(f"{args.out}: {r['episodes']} episodes, {r['rows']:,} steps, merged from {r['shards']} Ray shards")
        return 0
    r = collect(args.experts, args.out, cfg, progress=not args.quiet, actor=actor)
    print(f"{args.out}: {r['episodes']} episodes, {r['rows']:,} steps ({r['rows_added']:,} new in {r['seconds']:.0f} s)")
    return 0


def _train_config(args: argparse.Namespace):
    """The ``TrainConfig`` of ``pdp train``'s flags."""
    from pdp.policy.train import TrainConfig

    return TrainConfig(dataset=args.dataset, out=args.out, policy=args.policy, task=args.task,
                       obs_horizon=args.obs_horizon, action_horizon=args.action_horizon, emb=args.emb,
                       encoder_layers=args.encoder_layers, decoder_layers=args.decoder_layers, batch=args.batch,
                       steps=args.steps, lr=args.lr, text_encoder=args.text_encoder, seed=args.seed,
                       diffusion_steps=args.diffusion_steps, checkpoint_every_s=args.checkpoint_every, beta=args.beta,
                       threads=args.threads, precision=args.precision, dropout=args.dropout, init=args.init or "",
                       text_dropout=args.text_dropout)


def cmd_train(args: argparse.Namespace) -> int:
    from pdp.policy.train import BCTrainer

    try:
        cfg = _train_config(args)
        trainer = BCTrainer(cfg, resume=args.resume)
    except (ValueError, CheckpointError) as e:
        print(f"pdp train: error: {e}", file=sys.stderr)
        return 2
    r = trainer.run(progress=not args.quiet, max_seconds=args.max_minutes * 60 if args.max_minutes else None)
    if trainer.rank == 0:
        print(f"{args.out}: step {r['step']}, loss {r['loss']:.4f}, {r['samples_per_s']:.0f} samples/s")
    return 0


def cmd_eval(args: argparse.Namespace) -> int:
    from pdp.eval.runner import evaluate

    if args.guidance is not None and args.task != "text":
        print(f"pdp eval: error: --guidance {args.guidance:g} steers a text policy by its prompt; the {args.task} "
              "task has none", file=sys.stderr)
        return 2
    if args.task == "text":
        from pdp.eval.prompts import evaluate_text, read_prompts

        guide = {"guidance": args.guidance} if args.guidance is not None else {}
        walk = {"walk_after_s": args.walk_after} if args.walk_after is not None else {}
        if walk and args.chain:
            print("pdp eval: error: --walk-after is for prompts one at a time; a chain walks on until its next "
                  "prompt", file=sys.stderr)
            return 2
        try:
            prompts = read_prompts(args.prompts) if args.prompts else None
            if args.chain:
                from pdp.eval.chain import evaluate_chain, format_chain

                r = evaluate_chain(args.checkpoint, prompts, episodes=args.episodes, chain=args.chain,
                                   prompt_s=tuple(args.prompt_seconds), seed=args.seed, steps=args.sampling_steps,
                                   sampler=args.sampler, progress=not args.quiet, snap_prompts=not args.free_text,
                                   **guide)
                print(format_chain(r))
                if args.prompts:
                    r["prompts_file"] = args.prompts  # the card's command names it
                if args.json:
                    Path(args.json).write_text(json.dumps(r, indent=2))
                return 0
            r = evaluate_text(args.checkpoint, prompts, episodes=args.episodes, seconds=args.seconds, seed=args.seed,
                              steps=args.sampling_steps, sampler=args.sampler, progress=not args.quiet,
                              snap_prompts=not args.free_text, **walk, **guide)
        except ValueError as e:
            print(f"pdp eval: error: {e}", file=sys.stderr)
            return 2
        if args.prompts:
            r["prompts_file"] = args.prompts
        for prompt, v in r["prompts"].items():
            heard = "" if v["taken_as"] == prompt else f" as {v['taken_as']!r}"
            print(f"{100 * v['success_rate']:5.1f} %  {prompt!r}{heard} ({v['clip']}, {v['seconds']:.1f} s, "
                  f"{100 * v['fall_rate']:.0f} % falls): judged {v['judged']}")
        print(f"{args.checkpoint}: text-to-motion success {100 * r['success_rate']:.1f} % "
              f"({r['episodes_per_prompt']} episodes per prompt)")
        if args.json:
            Path(args.json).write_text(json.dumps(r, indent=2))
        return 0

    if args.action_noise < 0:
        print(f"pdp eval: error: --action-noise {args.action_noise:g} must be >= 0 (0: none)", file=sys.stderr)
        return 2
    pushes = args.pushes if args.task == "push" else None
    clips = [c for part in args.clips for c in part.split(",") if c] if args.clips else None
    r = evaluate(args.checkpoint, episodes=args.episodes, seed=args.seed, pushes=pushes, seconds=args.seconds,
                 steps=args.sampling_steps, sampler=args.sampler, progress=not args.quiet, clips=clips,
                 action_noise=args.action_noise)
    print(f"{args.checkpoint}: success {100 * r['success_rate']:.1f} %, survival {100 * r['survival_rate']:.1f} % "
          f"of {r['episodes']} episodes; E_g-mpjpe {r['g_mpjpe_mm']:.1f} mm, E_mpjpe {r['mpjpe_mm']:.1f} mm, "
          f"E_vel {r['vel_mm']:.2f} mm/frame, E_acc {r['acc_mm']:.2f} mm/frame^2")
    if args.json:
        Path(args.json).write_text(json.dumps(r, indent=2))
    return 0


def cmd_contacts(args: argparse.Namespace) -> int:
    from pdp.eval.contacts import attach_contacts

    c = attach_contacts(args.checkpoint, episodes=args.episodes)
    n = sum(len(k["points"]) for k in c["conditions"])
    print(f"{args.checkpoint}: carries {n} landings over {len(c['conditions'])} push conditions of {c['source']} "
          f"(noise {c['noise']:g}, {c['episodes']} episodes)")
    return 0


def cmd_card(args: argparse.Namespace) -> int:
    from pdp.eval.cards import write_card

    for path in args.checkpoints:
        try:
            written = write_card(path, args.out)
        except ValueError as e:
            raise CheckpointError(str(e)) from None
        print(" ".join(str(w) for w in written))
    return 0


def cmd_report(args: argparse.Namespace) -> int:
    from pdp.eval.report import Report, ReportConfig

    import dataclasses

    cfg = ReportConfig.load(args.config)
    if args.work:
        cfg = dataclasses.replace(cfg, work=args.work)
    try:
        page = Report(cfg, args.out, progress=not args.quiet).run()
    except KeyboardInterrupt as e:
        print(f"pdp report: stopped ({e}); run the same command again to continue", file=sys.stderr)
        return 130
    print(f"wrote {page}")
    return 0


def cmd_bench_policy(args: argparse.Namespace) -> int:
    from pdp.policy.bench import bench_policy, format_table

    result = bench_policy(args.checkpoint, repeat=args.repeat, train_steps=args.train_steps)
    print(format_table(result))
    if args.json:
        Path(args.json).write_text(json.dumps(result, indent=2))
    return 0


def build_parser() -> argparse.ArgumentParser:
    # Each stage's flags take their defaults from its config dataclass (``pdp.configs.add_field``).
    from pdp.configs import add_field, field_default
    from pdp.expert.distill import DistillConfig
    from pdp.data.collect import CollectConfig
    from pdp.expert.config import ExpertConfig
    from pdp.expert.curriculum import CurriculumConfig
    from pdp.expert.ppo import PPOConfig
    from pdp.policy.train import TrainConfig
    from pdp.sim.tracking import PushConfig, TrackingConfig

    p = argparse.ArgumentParser(prog="pdp", description="PDP Sandbox offline pipeline.")
    sub = p.add_subparsers(dest="command", required=True)

    s = sub.add_parser("clips", help="list the motion library (name, duration, loop, captions)")
    s.add_argument("--json", action="store_true", help="print JSON instead of a table")
    s.set_defaults(func=cmd_clips)

    s = sub.add_parser("import", help="convert a BVH, AMASS npz or DeepMimic file into our clip npz")
    s.add_argument("file", help="motion file: .bvh, .npz (AMASS) or .txt (DeepMimic)")
    s.add_argument("--out", required=True, help="output clip (.npz)")
    s.add_argument("--name", help="clip name (default: the file name)")
    s.add_argument("--fps", type=float, help="resample to this frame rate")
    s.add_argument("--map", metavar="MAP.json",
                   help="BVH: our body names -> the file's joints, for a skeleton no known naming fits "
                        "(see pdp/motion/skeletons.py)")
    s.add_argument("--preview", metavar="OUT.bvh", help="BVH: also write the imported clip as BVH, to check in Blender")
    s.add_argument("--floor", choices=("contacts", "lowest"), default="contacts",
                   help="BVH/AMASS: contacts puts the floor under the feet frame by frame (a capture floor that "
                        "drifts is undone); lowest shifts the whole clip once, keeping the file's heights exactly")
    s.set_defaults(func=cmd_import)

    s = sub.add_parser("export", help="write a library clip or clip file as BVH or npz")
    s.add_argument("clip", help="library clip name (see `pdp clips`) or a clip file")
    s.add_argument("--format", choices=("bvh", "npz", "mp4"),
                   help="default: from the --out suffix; mp4 renders the clip offscreen with MuJoCo")
    s.add_argument("--out", required=True, help="output file")
    s.set_defaults(func=cmd_export)

    s = sub.add_parser("stitch", help="write a reference sequence stitched from library clips through bridges")
    s.add_argument("--clips", nargs="+", required=True, metavar="CLIP",
                   help="library clips (or variants, walk:mirrored) the sequence draws from")
    s.add_argument("--seconds", type=float, default=30.0, help="length of the sequence")
    s.add_argument("--segment", type=float, nargs=2, default=(2.0, 5.0), metavar=("MIN", "MAX"),
                   help="seconds a cyclic clip plays between transitions, drawn uniformly")
    s.add_argument("--plan", action="store_true",
                   help="play --clips in the order given (each cyclic one --segment MAX seconds) instead of a "
                        "random walk through the allowed transitions")
    s.add_argument("--seed", type=int, default=0)
    s.add_argument("--out", required=True, help="sequence file (.npz; `pdp export` turns it into BVH)")
    s.set_defaults(func=cmd_stitch)

    s = sub.add_parser("train-expert", help="train a tracking expert with PPO (resumable)")
    s.add_argument("--clips", nargs="+", help="library clips the expert tracks (a --resume takes the run's)")
    s.add_argument("--out", required=True, help="run folder (checkpoint.pt, expert.pt, log.csv)")
    s.add_argument("--resume", action="store_true",
                   help="continue the run in --out exactly where it stopped, with its own settings "
                        "(--threads, --samples, --max-minutes and --checkpoint-every may change)")
    s.add_argument("--init", help="start from this expert's weights (e.g. the walk expert for the push expert)")
    s.add_argument("--init-std", type=float, metavar="S",
                   help="with --init: start the exploration noise at S (action units, not below --min-std) instead "
                        "of the source expert's (fine-tuning an expert's precision at a lower noise)")
    s.add_argument("--samples", type=float, default=None,
                   help=f"total environment steps (default {DEFAULT_SAMPLES:.0e}; a --resume keeps the run's own)")
    s.add_argument("--max-minutes", type=float, help="stop this sitting after this long (resume later)")
    add_field(s, "--envs", ExpertConfig, "num_envs", help="environments stepped together")
    add_field(s, "--steps", ExpertConfig, "steps_per_iter", help="steps per env per PPO iteration")
    s.add_argument("--hidden", nargs="+", type=int, metavar="UNITS",
                   help=f"the actor's and critic's layers (default: --init's, else "
                        f"{' '.join(map(str, field_default(ExpertConfig, 'hidden')))})")
    add_field(s, "--epochs", PPOConfig, "epochs", help="PPO epochs per iteration")
    add_field(s, "--minibatch", PPOConfig, "minibatch", help="PPO minibatch size")
    add_field(s, "--lr", PPOConfig, "lr", help="initial learning rate (then adapted to keep the KL near its target; "
                                               "a fine-tune of a good policy starts lower)")
    add_field(s, "--min-std", ExpertConfig, "min_std", help="floor of the exploration noise (action units)")
    add_field(s, "--gamma", PPOConfig, "gamma",
              help="discount per control step (0.99 weighs a fall or a drift seconds ahead)")
    add_field(s, "--push", PushConfig, "enabled", help="random pelvis pushes (the perturbation expert)")
    s.add_argument("--push-fraction", nargs=2, type=float, metavar=("LOW", "HIGH"),
                   default=field_default(PushConfig, "fraction"),
                   help="with --push: the pushes' magnitude range, fractions of body weight (default: %(default)s; "
                        "the evaluation's in-distribution pushes are 0.075 and 0.15)")
    s.add_argument("--entry-from", nargs="+", default=[], metavar="CLIP",
                   help="start --entry-fraction of the episodes in poses of these clips (a one-shot clip's reference "
                        "then starts at its beginning): the expert learns to enter its motion from theirs")
    s.add_argument("--entry-fraction", type=float, default=0.3)
    add_field(s, "--entry-anchor", TrackingConfig, "entry_anchor_s", metavar="S",
              help="for S seconds after an entry the reference's pelvis follows the character's in x, y "
                   "(a faster motion entered from a slower one)")
    s.add_argument("--bridge-anchor", type=float, metavar="S",
                   help="with --sequences: through each bridge and S seconds after it the reference's pelvis follows "
                        "the character's in x, y, so a transition is asked for the next motion's poses and speed, not "
                        "for the blend's path of the pelvis (default: off)")
    add_field(s, "--terminate-distance", TrackingConfig, "terminate_distance",
              help="metres from the reference that end an episode")
    add_field(s, "--terminate-on", TrackingConfig, "terminate_on", choices=("max", "mean"),
              help="max: any body that far; mean: the bodies' mean distance (lets hard motions train past a slip)")
    add_field(s, "--heading", TrackingConfig, "heading", choices=("forward", "twist"),
              help="character frame: the pelvis x axis's heading, or its twist about the vertical "
                   "(defined when the pelvis pitches through 90 deg: getups, rolls, spin)")
    s.add_argument("--no-phase", dest="phase", action="store_false",
                   help="the observation without the clip's phase (the reference ahead alone), as a tracker of "
                        "stitched sequences and of any clip needs")
    add_field(s, "--sequences", ExpertConfig, "sequences", metavar="N")
    add_field(s, "--sequence-seconds", ExpertConfig, "sequence_seconds", metavar="S")
    add_field(s, "--sequence-seed", ExpertConfig, "sequence_seed", metavar="K")
    add_field(s, "--critic-warmup", ExpertConfig, "critic_warmup", metavar="ITERS")
    add_field(s, "--focus-failures", CurriculumConfig, "focus_fraction", metavar="F",
              help="start this fraction of the episodes up to --focus-lead seconds before frames where "
                   "recent episodes failed, in proportion to the failures there (the rest start uniformly)")
    add_field(s, "--focus-lead", CurriculumConfig, "focus_lead_s", metavar="S")
    add_field(s, "--focus-on", CurriculumConfig, "focus_on", choices=("failure", "start"),
              help="count a failed episode at the frame where it lost the reference, or at the frame it "
                   "started from (for starts that fail however the expert gets there)")
    add_field(s, "--blend-starts", CurriculumConfig, "blend_starts", metavar="F",
              help="begin this fraction of the focused episodes between the reference's state at their start "
                   "and a state the expert itself reached there, at a random weight (starts whose reference "
                   "state the expert cannot recover from; needs --focus-failures)")
    s.add_argument("--demos", nargs="+", default=[], metavar="FILE",
                   help="demonstrations to clone beside PPO: corrected episodes from starts the expert does not "
                        "recover from, recorded by scripts/start_feasibility.py --demos")
    s.add_argument("--demo-weight", type=float, default=1.0, metavar="W",
                   help="weight of the demonstrations' behaviour-cloning loss (squared action error, summed over "
                        "the action) beside PPO's")
    s.add_argument("--reward", type=_reward_item, action="append", default=[], metavar="NAME=VALUE",
                   help="set a reward weight or scale (repeatable), e.g. --reward body=0.2 --reward pose=0.3: "
                        "body weighs the bodies' pelvis-relative positions in world axes (the MPJPE's error; "
                        "0 by default); the other weights default to pose 0.5, velocity 0.05, end_effector "
                        "0.15, root 0.2, com 0.1")
    add_field(s, "--threads", ExpertConfig, "threads", help="threads stepping the envs")
    add_field(s, "--seed", ExpertConfig, "seed")
    add_field(s, "--checkpoint-every", ExpertConfig, "checkpoint_every_s", help="seconds between checkpoints")
    s.add_argument("--quiet", action="store_true", help="no progress bar")
    s.set_defaults(func=cmd_train_expert, defaults=s.parse_args(["--out", "-"]))

    s = sub.add_parser("distill", help="distil specialist experts into one student expert with DAgger (resumable)")
    s.add_argument("--teachers", nargs="+", required=True, metavar="EXPERT",
                   help="expert files; each labels the states of its own clips")
    s.add_argument("--clips", nargs="+", help="clips to track (default: all the teachers')")
    s.add_argument("--out", required=True, help="run folder (checkpoint.pt, expert.pt: the student, log.csv)")
    s.add_argument("--resume", action="store_true", help="continue the run in --out with its own settings")
    s.add_argument("--samples", type=float, default=field_default(DistillConfig, "total_samples"),
                   help="total environment steps")
    s.add_argument("--max-minutes", type=float, help="stop this sitting after this long (resume later)")
    add_field(s, "--envs", DistillConfig, "num_envs")
    add_field(s, "--steps", DistillConfig, "steps_per_iter")
    add_field(s, "--hidden", DistillConfig, "hidden", nargs="+", type=int)
    add_field(s, "--action-noise", DistillConfig, "action_noise")
    add_field(s, "--teacher-iters", DistillConfig, "teacher_iters")
    add_field(s, "--buffer", DistillConfig, "buffer")
    add_field(s, "--epochs", DistillConfig, "epochs")
    add_field(s, "--lr", DistillConfig, "lr")
    add_field(s, "--threads", DistillConfig, "threads")
    add_field(s, "--seed", DistillConfig, "seed")
    add_field(s, "--checkpoint-every", DistillConfig, "checkpoint_every_s")
    s.add_argument("--demos-out", metavar="FILE",
                   help="instead of training: write DAgger rows of the student in --out (the states it visits, "
                        "the teachers' actions there) as demonstrations, the distillation term of a PPO fine-tune "
                        "(pdp train-expert --demos FILE)")
    s.add_argument("--demo-rows", type=int, default=50_000, help="rows --demos-out writes")
    s.add_argument("--student", metavar="EXPERT",
                   help="with --demos-out: the DAgger set of this expert (e.g. a student fine-tuned since, "
                        "checkpoints/wip/universal.pt) instead of the run's own student")
    s.set_defaults(func=cmd_distill)

    s = sub.add_parser("eval-expert", help="success rate and tracking errors of an expert")
    s.add_argument("checkpoint", help="expert.pt (or a run folder)")
    s.add_argument("--episodes", type=int, default=100)
    s.add_argument("--action-noise", type=float, default=0.0, help="Gaussian noise on the actions (action units)")
    s.add_argument("--push-fraction", type=float, default=0.0, help="one random push of F x body weight per episode")
    s.add_argument("--entry-from", nargs="+", metavar="CLIP",
                   help="start every episode in a pose of these clips (a one-shot clip's reference at its beginning)")
    s.add_argument("--entry-anchor", type=float, metavar="S",
                   help="with --entry-from: the reference's pelvis follows the character's for S seconds after the "
                        "entry (default: as the expert was trained, train-expert --entry-anchor)")
    s.add_argument("--clips", nargs="+", help="evaluate on these clips (default: the expert's)")
    s.add_argument("--every-start", action="store_true",
                   help="one episode from every start frame of each clip instead of --episodes random starts "
                        "(the JSON's failure_start_times_s then lists the starts it cannot recover from)")
    s.add_argument("--seconds", type=float, default=10.0,
                   help="episode length for cyclic clips (one-shot clips run to their end); with --stitched, "
                        "each sequence's")
    s.add_argument("--stitched", type=int, default=0, metavar="N",
                   help="track N random stitched sequences of --clips (default the expert's) instead, one episode "
                        "along each; the JSON counts the failures per transition (pdp stitch makes them alike)")
    s.add_argument("--bridge-anchor", type=float, metavar="S",
                   help="with --stitched: the reference's pelvis follows the character's through each bridge and S "
                        "seconds after it (default: as the expert was trained, train-expert --bridge-anchor)")
    s.add_argument("--seed", type=int, default=0)
    s.add_argument("--json", metavar="OUT", help="also write the result as JSON")
    s.set_defaults(func=cmd_eval_expert)

    s = sub.add_parser("collect", help="roll experts out with action noise into a dataset")
    s.add_argument("--experts", nargs="+", required=True, help="expert files or run folders")
    add_field(s, "--strategy", CollectConfig, "strategy", choices=("noisy-clean", "clean-clean", "noisy-noisy"))
    add_field(s, "--noise", CollectConfig, "noise", help="action noise (expert action units; 0.1 = 0.05 rad)")
    add_field(s, "--episodes", CollectConfig, "episodes", help="episodes in all")
    add_field(s, "--episode-seconds", CollectConfig, "episode_seconds")
    add_field(s, "--recovery-fraction", CollectConfig, "recovery_fraction",
              help="share of episodes from an offset root")
    add_field(s, "--transition-fraction", CollectConfig, "transition_fraction",
              help="share of episodes from a pose of another clip of the collection (text data)")
    add_field(s, "--transition-seconds", CollectConfig, "transition_seconds", metavar="S")
    s.add_argument("--entry-from", nargs="+", metavar="CLIP",
                   help="with --transition-fraction: the clips whose poses those episodes start from (default: "
                        "the collection's clips)")
    add_field(s, "--entry-anchor", CollectConfig, "entry_anchor_s", metavar="S", type=float,
              help="seconds the reference's pelvis follows the character's after a transition episode's start",
              shown_default="as the expert was trained")
    add_field(s, "--sequences", CollectConfig, "sequences", metavar="N")
    add_field(s, "--sequence-seconds", CollectConfig, "sequence_seconds", metavar="S")
    add_field(s, "--sequence-seed", CollectConfig, "sequence_seed", metavar="K")
    add_field(s, "--caption-lead", CollectConfig, "caption_lead_s", metavar="S")
    s.add_argument("--clips", nargs="+", metavar="CLIP",
                   help="only these of the experts' clips (an expert of several, the universal tracker: its episodes "
                        "and --sequences run along just these); default: all")
    s.add_argument("--drop-failed", action="store_true",
                   help="drop an episode in which the expert lost the reference whole (default: only the "
                        "second before the failure): data of only the motions and transitions it got through")
    s.add_argument("--balance-clips", action="store_true",
                   help="give every clip about the same recorded time (default: episodes in proportion to the "
                        "clips' start frames, so long clips get most of the data)")
    s.add_argument("--actor", metavar="POLICY",
                   help="a policy (or expert) file whose actions are executed while the experts' clean actions "
                        "are recorded (DAgger: the states it visits, labelled by the experts); a text policy is "
                        "prompted with a caption of the clip each episode's reference stands for")
    s.add_argument("--retime", type=float, default=0.0, metavar="SECONDS",
                   help="with --actor: at every step, move each reference's clock to the frame nearest the "
                        "character's state, up to this far ahead (default 0: the reference's own clock); a text "
                        "policy keeps a clock of its own")
    s.add_argument("--anchor-actor", action="store_true",
                   help="with --actor: the reference is moved and turned under the character at every step, so a "
                        "stitched sequence (--sequences) is labelled along the path of a text policy that walks "
                        "its own way")
    add_field(s, "--envs", CollectConfig, "num_envs")
    add_field(s, "--seed", CollectConfig, "seed")
    s.add_argument("--out", required=True, help="dataset folder (zarr); appends if it exists")
    s.add_argument("--ray", nargs="?", const="local", default=None, metavar="ADDRESS",
                   help="run the rollout workers as Ray tasks: on a cluster (ADDRESS: auto, ray://host:10001) or, "
                        "without ADDRESS, on a Ray instance on this machine; shards merge into --out")
    s.add_argument("--shards", type=int, default=None, help="with --ray: shards (tasks) to split into (default 2)")
    s.add_argument("--quiet", action="store_true")
    s.set_defaults(func=cmd_collect)

    s = sub.add_parser("train", help="behaviour cloning of a policy on a dataset (resumable; torchrun for DDP)")
    s.add_argument("--dataset", required=True)
    add_field(s, "--policy", TrainConfig, "policy", choices=("diffusion", "mlp", "cvae"))
    add_field(s, "--beta", TrainConfig, "beta", help="C-VAE KL weight")
    add_field(s, "--task", TrainConfig, "task", choices=("track", "push", "text"))
    s.add_argument("--out", required=True, help="checkpoint file (.pt)")
    s.add_argument("--resume", action="store_true")
    s.add_argument("--init", metavar="POLICY", help="start from this policy's weights and normalizers (a fine-tune "
                   "on more or other data; the same network and task), not at random")
    add_field(s, "--obs-horizon", TrainConfig, "obs_horizon")
    add_field(s, "--action-horizon", TrainConfig, "action_horizon", help="actions per plan (the paper: 12 for text)")
    add_field(s, "--emb", TrainConfig, "emb")
    add_field(s, "--encoder-layers", TrainConfig, "encoder_layers")
    add_field(s, "--decoder-layers", TrainConfig, "decoder_layers")
    add_field(s, "--dropout", TrainConfig, "dropout",
              help="transformer dropout (attention, feed-forward); runs before this option had 0.1")
    add_field(s, "--batch", TrainConfig, "batch")
    add_field(s, "--steps", TrainConfig, "steps")
    add_field(s, "--lr", TrainConfig, "lr")
    add_field(s, "--diffusion-steps", TrainConfig, "diffusion_steps")
    add_field(s, "--text-encoder", TrainConfig, "text_encoder", help="minilm, clip, or clip:/path/to/weights.pt")
    add_field(s, "--text-dropout", TrainConfig, "text_dropout",
              help="text task: share of windows trained on the null caption (for pdp eval --guidance)")
    add_field(s, "--seed", TrainConfig, "seed")
    add_field(s, "--checkpoint-every", TrainConfig, "checkpoint_every_s", help="seconds")
    s.add_argument("--max-minutes", type=float)
    add_field(s, "--threads", TrainConfig, "threads", help="torch threads (0: cores / processes)")
    add_field(s, "--precision", TrainConfig, "precision", choices=("fp32", "bf16"),
              help="bf16: forward pass under bfloat16 autocast (faster on CPUs with bf16 units)")
    s.add_argument("--quiet", action="store_true")
    s.set_defaults(func=cmd_train)

    s = sub.add_parser("eval", help="evaluate a policy (or an expert) with the paper's metrics")
    s.add_argument("--checkpoint", required=True)
    s.add_argument("--task", default="track", choices=("track", "push", "text"))
    s.add_argument("--episodes", type=int, default=100, help="episodes (text: per prompt)")
    s.add_argument("--prompts", help="text task: JSON {prompt: clip} or lines 'clip<TAB>prompt' "
                                     "(default: one caption per clip of the policy)")
    s.add_argument("--free-text", action="store_true",
                   help="text task: condition on each prompt's own embedding, not its nearest training caption's")
    s.add_argument("--seconds", type=float, default=10.0, help="episode length for cyclic clips")
    s.add_argument("--chain", type=int, metavar="N",
                   help="text task: episodes of N random prompts one after another, as a user types them "
                        "(no_fall_rate, success per prompt inside chains, falls per transition)")
    s.add_argument("--prompt-seconds", type=float, nargs=2, default=(4.0, 8.0), metavar=("MIN", "MAX"),
                   help="with --chain: how long each prompt is held, drawn uniformly")
    s.add_argument("--walk-after", type=float, metavar="S",
                   help="text task: seconds the character walks on after a one-shot prompt (a kick), and must not "
                        "fall, within --seconds (default: 1 s, the protocol's)")
    s.add_argument("--pushes", default="ood", choices=("id", "ood"), help="push set of the push task")
    s.add_argument("--clips", nargs="+", metavar="NAME_OR_FILE",
                   help="track/push tasks: the references (default: the policy's clips): library names, variants "
                        "(walk:mirrored, spin:x1.25) or clip files (.npz, .bvh), space- or comma-separated")
    s.add_argument("--sampler", default="ddim", choices=("ddim", "ddpm"))
    s.add_argument("--sampling-steps", type=int, default=3, help="denoising steps per action")
    s.add_argument("--action-noise", type=float, default=0.0,
                   help="track/push tasks: Gaussian noise on every action, in the experts' action units (0.1: the "
                        "collection's; an expert under it is the ground truth's own process)")
    s.add_argument("--guidance", type=float,
                   help="text task: classifier-free guidance scale (default: the checkpoint's, 1: none; above 1 "
                        "needs a policy trained with --text-dropout)")
    s.add_argument("--seed", type=int, default=0)
    s.add_argument("--json", metavar="OUT")
    s.add_argument("--quiet", action="store_true", help="no progress bar")
    s.set_defaults(func=cmd_eval)

    s = sub.add_parser("contacts", help="store the foot landings after pushes a push checkpoint learnt from "
                                        "in it (the sandbox overlays them on its contact plot)")
    s.add_argument("checkpoint", help="a push expert, or a policy trained on a push expert's data")
    s.add_argument("--episodes", type=int, default=64, help="pushed episodes of the expert (8 conditions)")
    s.set_defaults(func=cmd_contacts)

    s = sub.add_parser("card", help="write a shipped expert's or policy's card (NAME.md, NAME.json) from the "
                                    "lineage and evaluations its file carries")
    s.add_argument("checkpoints", nargs="+", metavar="CHECKPOINT")
    s.add_argument("--out", help="folder to write the cards to (default: beside each file)")
    s.set_defaults(func=cmd_card)

    s = sub.add_parser("report", help="run the experiments a config lists; write markdown tables and figures")
    s.add_argument("--config", required=True, help="TOML report config (see configs/)")
    s.add_argument("--out", required=True, help="output folder (README.md, results.json, figures)")
    s.add_argument("--work", help="artifact cache (datasets, policies, evaluations; default: the config's work)")
    s.add_argument("--quiet", action="store_true", help="no progress bars")
    s.set_defaults(func=cmd_report)

    s = sub.add_parser("bench", help="benchmarks")
    bench = s.add_subparsers(dest="what", required=True)
    b = bench.add_parser("env", help="control steps/s of one env and raw mj_step/s, one core")
    b.add_argument("--seconds", type=float, default=3.0, help="time per measurement")
    b.add_argument("--json", metavar="OUT", help="also write the figures as JSON")
    b.set_defaults(func=cmd_bench_env)
    b = bench.add_parser("policy", help="ms per action (1 core) at 1-100 denoising steps, training samples/s")
    b.add_argument("checkpoint")
    b.add_argument("--repeat", type=int, default=20, help="predictions timed per row")
    b.add_argument("--train-steps", type=int, default=40, help="training steps timed per precision and thread count")
    b.add_argument("--json", metavar="OUT")
    b.set_defaults(func=cmd_bench_policy)
    b = bench.add_parser("sandbox", help="real-time factor and ms per stage of one sandbox session (1 core); "
                                         "optionally several paced sessions at once")
    b.add_argument("checkpoint", nargs="?", default=None, help="expert or policy (none: the kinematic viewer)")
    b.add_argument("--seconds", type=float, default=10.0, help="wall time of the unpaced one-session run")
    b.add_argument("--sessions", type=int, default=0, help="then run this many paced sessions at once")
    b.add_argument("--load-seconds", type=float, default=60.0, help="for this long")
    b.add_argument("--unbatched", action="store_true",
                   help="each session runs its policy's forward passes itself (the server batches them per tick)")
    b.add_argument("--prompt", action="append", help="text policies: how soon this prompt changes the motion "
                                                     "(repeatable)")
    b.add_argument("--json", help="write the measurements here")
    b.set_defaults(func=cmd_bench_sandbox)
    return p


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return args.func(args)
    except (ClipError, CheckpointError, DatasetError, ReportError, OSError) as e:
        print(f"pdp {args.command}: error: {e}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
