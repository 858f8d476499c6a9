import numpy as np
import pytest
import torch

from pdp.checkpoint import CheckpointError, load_checkpoint
from pdp.eval.experts import evaluate_expert
from pdp.expert import ppo
from pdp.expert.checkpoint import load_expert
from pdp.expert.config import ExpertConfig
from pdp.expert.curriculum import CurriculumConfig, FailureFocus, TrainingStarts, VisitedStates, blend_state
from pdp.expert.train import Trainer
from pdp.motion.rotations import quat_to_mat
from pdp.sim import terms as task
from pdp.sim.reference import ENTRY_STEPS, build_tables, library_clip
from pdp.sim.tracking import PushConfig, TrackingConfig, TrackingSim


def _playback(sim, residual=None):
    """PD targets on the reference's next pose, plus ``residual`` x 0.5 rad (expert units)."""
    ref = sim.reference("qpos", 1)[:, 7:]
    return ref if residual is None else ref + 0.5 * residual


def _training_sim(tables, n, curriculum, *, entry_tables=(), config=TrackingConfig(), seed=0, **kw):
    starts = TrainingStarts(curriculum, tables, list(entry_tables), dt=1.0 / 30.0, nq=35, nv=34)
    return TrackingSim(tables, n, config=config, starts=starts, threads=1, seed=seed, **kw), starts


# ----------------------------------------------------------------------------- PPO pieces
def test_gae_by_hand():
    gamma, lam = 0.9, 0.8
    r = np.array([[1.0], [2.0], [3.0]])
    v = np.array([[0.5], [1.0], [1.5]])
    nv = np.array([[1.0], [1.5], [4.0]])
    # Step 2 truncated (bootstrap from V(final)=4), no termination.
    term = np.zeros((3, 1))
    done = np.array([[0.0], [0.0], [1.0]])
    adv, ret = ppo.gae(r, v, nv, term, done, gamma, lam)
    d2 = 3 + 0.9 * 4.0 - 1.5
    d1 = 2 + 0.9 * 1.5 - 1.0
    d0 = 1 + 0.9 * 1.0 - 0.5
    assert adv[2, 0] == pytest.approx(d2)
    assert adv[1, 0] == pytest.approx(d1 + gamma * lam * d2)
    assert adv[0, 0] == pytest.approx(d0 + gamma * lam * (d1 + gamma * lam * d2))
    assert np.allclose(ret, adv + v)
    # A termination neither bootstraps nor carries the next episode's advantage back.
    adv_t, _ = ppo.gae(r, v, nv, np.array([[0.0], [1.0], [0.0]]), np.array([[0.0], [1.0], [0.0]]), gamma, lam)
    assert adv_t[1, 0] == pytest.approx(2 - 1.0)


def test_clipped_loss_value_loss_entropy_and_normalization():
    adv = torch.tensor([1.0, -1.0])
    old = torch.zeros(2)
    inside = torch.log(torch.tensor([1.1, 0.9]))
    assert ppo.clipped_policy_loss(inside, old, adv, 0.2).item() == pytest.approx(-(1.1 - 0.9) / 2)
    outside = torch.log(torch.tensor([2.0, 0.5]))  # clipped at 1.2 (adv > 0) and at 0.5 (adv < 0 keeps min)
    assert ppo.clipped_policy_loss(outside, old, adv, 0.2).item() == pytest.approx(-(1.2 - 0.8) / 2)
    assert ppo.value_loss(torch.tensor([1.0, 3.0]), torch.tensor([0.0, 0.0])).item() == pytest.approx(2.5)
    dist = torch.distributions.Normal(torch.zeros(1, 3), torch.ones(1, 3))
    assert ppo.entropy(dist).item() == pytest.approx(3 * 0.5 * np.log(2 * np.pi * np.e))
    z = ppo.normalize(torch.tensor([1.0, 2.0, 3.0, 4.0]))
    assert z.mean().item() == pytest.approx(0.0, abs=1e-6) and z.std().item() == pytest.approx(1.0, abs=1e-5)


def test_the_actor_critics_elu_is_torchs_elu_in_value_and_gradient():
    x = torch.cat([torch.linspace(-30.0, 30.0, 601), torch.tensor([0.0, 1e-7, -1e-7, 100.0, -100.0])])
    a, b = x.clone().requires_grad_(), x.clone().requires_grad_()
    ya, yb = ppo.ELU()(a), torch.nn.functional.elu(b)
    torch.testing.assert_close(ya, yb, atol=1e-6, rtol=1e-6)
    (ya * torch.cos(x)).sum().backward()
    (yb * torch.cos(x)).sum().backward()
    torch.testing.assert_close(a.grad, b.grad, atol=1e-6, rtol=1e-6)
    assert torch.isfinite(a.grad).all()
    torch.autograd.gradcheck(ppo.ELU(), (torch.randn(32, dtype=torch.float64, requires_grad=True),))
    # the same parameters as nn.ELU networks (none): an expert saved with either loads in the other
    theirs = torch.nn.Sequential(torch.nn.Linear(5, 8), torch.nn.ELU(), torch.nn.Linear(8, 3))
    ours = ppo.mlp([5, 8, 3])
    ours.load_state_dict(theirs.state_dict())
    obs = torch.randn(16, 5)
    torch.testing.assert_close(ours(obs), theirs(obs), atol=1e-6, rtol=1e-6)


def test_running_norm_matches_the_data_and_lives_in_the_state_dict():
    norm = ppo.RunningNorm(3)
    data = torch.randn(1000, 3, generator=torch.Generator().manual_seed(0)) * 4 + 2
    for chunk in data.split(100):
        norm.update(chunk)
    assert torch.allclose(norm.mean.float(), data.mean(0), atol=1e-3)
    assert torch.allclose(norm.var.float(), data.var(0, unbiased=False), rtol=1e-3)
    model = ppo.ActorCritic(3, 2)
    assert {"obs_norm.mean", "obs_norm.var", "obs_norm.count"} <= set(model.state_dict())


# ----------------------------------------------------------------------------- task terms
def test_reward_terms_are_one_when_tracking_perfectly_and_drop_with_error():
    j = np.zeros((2, 28))
    assert np.allclose(task.pose_reward(j, j, 2.0), 1.0)
    off = j.copy()
    off[:, 0] = 0.5
    assert np.allclose(task.pose_reward(off, j, 2.0), np.exp(-2.0 * 0.25))
    assert np.allclose(task.velocity_reward(off, j, 0.1), np.exp(-0.1 * 0.25))
    ee = np.zeros((2, 5, 3))
    ee2 = ee.copy()
    ee2[:, 0, 2] = 0.1
    assert np.allclose(task.end_effector_reward(ee2, ee, 40.0), np.exp(-40 * 0.01))
    q = np.tile([1.0, 0, 0, 0], (2, 1))
    q90 = np.tile([np.cos(np.pi / 4), 0, 0, np.sin(np.pi / 4)], (2, 1))
    p = np.zeros((2, 3))
    assert np.allclose(task.root_reward(p, p, q, q, 20, 5), 1.0)
    assert np.allclose(task.root_reward(p, p + [0.1, 0, 0], q, q90, 20, 5), np.exp(-20 * 0.01 - 5 * (np.pi / 2) ** 2))
    assert np.allclose(task.com_reward(p, p + [0, 0.2, 0], 10), np.exp(-10 * 0.04))


def test_body_position_reward_sees_a_pelvis_turned_away_that_the_heading_frame_terms_do_not():
    rng = np.random.default_rng(0)
    ref = rng.normal(size=(2, 15, 3))
    assert np.allclose(task.body_position_reward(ref + [1.0, 2.0, 0.0], ref, 100.0), 1.0)  # moved: root-relative
    turn = np.radians(14.0)
    rz = np.array([[np.cos(turn), -np.sin(turn), 0], [np.sin(turn), np.cos(turn), 0], [0, 0, 1]])
    turned = ref[:, :1] + (ref - ref[:, :1]) @ rz.T  # the same pose, turned 14 degrees about the pelvis
    q = np.tile([1.0, 0, 0, 0], (2, 1))
    qt = np.tile([np.cos(turn / 2), 0, 0, np.sin(turn / 2)], (2, 1))
    assert np.allclose(task.local_body_pos(turned, qt), task.local_body_pos(ref, q))  # the end-effector term's view
    err = np.mean(np.sum(((turned - turned[:, :1]) - (ref - ref[:, :1])) ** 2, axis=-1), axis=-1)
    assert np.all(err > 0.01)
    assert np.allclose(task.body_position_reward(turned, ref, 100.0), np.exp(-100.0 * err))
    # Weighted only when asked for: the default reward (and its logged terms) is unchanged.
    qpos, qvel = np.zeros((2, 35)), np.zeros((2, 34))
    qpos[:, 3:7] = q
    args = (qpos, qvel, turned, np.zeros((2, 3)), qpos, qvel, ref, np.zeros((2, 3)))
    total, terms = task.tracking_reward(task.RewardWeights(), *args)
    assert "body" not in terms
    weighted = task.RewardWeights(pose=0.3, body=0.2)
    total2, terms2 = task.tracking_reward(weighted, *args)
    assert np.allclose(terms2["body"], np.exp(-100.0 * err))
    assert np.allclose(total2, total - 0.2 * terms["pose"] + 0.2 * terms2["body"])


def _world_state(rng, n=3):
    qpos = np.zeros((n, 35))
    qpos[:, :3] = rng.normal(size=(n, 3))
    quat = rng.normal(size=(n, 4))
    qpos[:, 3:7] = quat / np.linalg.norm(quat, axis=1, keepdims=True)
    qpos[:, 7:] = rng.normal(size=(n, 28))
    return qpos, rng.normal(size=(n, 34)), rng.normal(size=(n, 15, 3))


@pytest.mark.parametrize("heading", sorted(task.HEADINGS))
def test_observation_is_invariant_to_moving_the_whole_scene_about_z(heading):
    rng = np.random.default_rng(0)
    qpos, qvel, body = _world_state(rng)
    ref_q = np.stack([_world_state(rng)[0] for _ in task.LOOKAHEAD], 1)
    ref_b = np.stack([_world_state(rng)[2] for _ in task.LOOKAHEAD], 1)
    phase = np.array([0.1, 0.5, 0.9])
    obs = task.observation(qpos, qvel, body, ref_q, ref_b, phase, heading=heading)
    assert obs.shape == (3, task.observation_size())
    yaw, shift = 1.1, np.array([3.0, -2.0, 0.0])
    rz = quat_to_mat(np.array([np.cos(yaw / 2), 0, 0, np.sin(yaw / 2)]))
    qz = np.array([np.cos(yaw / 2), 0, 0, np.sin(yaw / 2)])

    def move(qp, bp):
        qp = qp.copy()
        qp[..., :3] = qp[..., :3] @ rz.T + shift
        w1, v1 = qz[0], qz[1:]
        w2, v2 = qp[..., 3:4].copy(), qp[..., 4:7].copy()
        qp[..., 3:4] = w1 * w2 - (v2 @ v1)[..., None]
        qp[..., 4:7] = w1 * v2 + w2 * v1 + np.cross(v1, v2)
        return qp, bp @ rz.T + shift

    qpos2, body2 = move(qpos, body)
    qvel2 = qvel.copy()
    qvel2[:, :3] = qvel[:, :3] @ rz.T  # world linear velocity turns; local angular velocity does not
    ref_q2, ref_b2 = move(ref_q, ref_b)
    obs2 = task.observation(qpos2, qvel2, body2, ref_q2, ref_b2, phase, heading=heading)
    assert np.allclose(obs, obs2, atol=1e-5)


def test_the_twist_frame_stays_put_where_the_pelvis_pitches_through_90_deg():
    from scipy.spatial.transform import Rotation

    from pdp.motion.rotations import heading_mat, twist_heading_mat

    yaw = 0.7
    def quats(pitch_deg, roll_deg=0.0):  # wxyz of yaw, then pitch about the pelvis' y, then roll
        r = Rotation.from_euler("ZYX", np.stack([np.full_like(pitch_deg, np.degrees(yaw)), pitch_deg,
                                                 np.full_like(pitch_deg, roll_deg)], -1), degrees=True)
        return r.as_quat()[:, [3, 0, 1, 2]]

    upright = quats(np.array([-30.0, 0.0, 30.0]))
    np.testing.assert_allclose(twist_heading_mat(upright), heading_mat(upright), atol=1e-12)
    # Bent forward through 90 deg with a little roll, as spin's airborne turn: the x axis points
    # down and its heading swings round, while the twist's barely moves.
    through = quats(np.linspace(80.0, 100.0, 41), roll_deg=10.0)
    def turn_deg(m):
        return np.degrees(np.abs(np.diff(np.unwrap(np.arctan2(m[:, 1, 0], m[:, 0, 0])))).max())
    assert turn_deg(heading_mat(through)) > 60.0
    assert turn_deg(twist_heading_mat(through)) < 1.0
    with pytest.raises(ValueError, match="heading"):
        TrackingConfig(heading="pelvis")


def test_the_env_observes_and_rewards_in_its_configured_heading_frame():
    tables = build_tables(("spin",), 1.0 / 30.0, 1.0)  # spin tilts the pelvis far from upright
    out = {}
    for heading in ("forward", "twist"):
        sim = TrackingSim(tables, 8, config=TrackingConfig(heading=heading), rewards=task.RewardWeights(), threads=1,
                          seed=5)
        obs = sim.observe()
        rows = sim.state_rows()
        ahead = [k - 1 for k in task.LOOKAHEAD]
        np.testing.assert_array_equal(obs, task.observation(rows["qpos"], rows["qvel"], rows["body_pos"],
                                                            rows["ref_qpos"][:, ahead], rows["ref_body_pos"][:, ahead],
                                                            rows["phase"], heading=heading))
        out[heading] = obs, sim.step(_playback(sim)).terms["end_effector"]
        sim.close()
    assert not np.allclose(out["forward"][0], out["twist"][0])
    assert not np.allclose(out["forward"][1], out["twist"][1])


# ----------------------------------------------------------------------------- training
SMALL = dict(clips=("kick",), num_envs=8, steps_per_iter=16, total_samples=8 * 16 * 3, hidden=(32, 32),
             threads=2, checkpoint_every_s=1e9, seed=3)


def _params(model):
    return torch.cat([p.detach().flatten() for p in model.state_dict().values() if p.dtype.is_floating_point])


def test_a_few_iterations_train_finite_and_the_expert_reloads(tmp_path):
    cfg = ExpertConfig(**SMALL)
    trainer = Trainer(cfg, tmp_path / "run")
    row = trainer.run(progress=False)
    for key in ("reward", "policy_loss", "value_loss", "reward_pose", "reward_com"):
        assert np.isfinite(row[key]), key
    assert (tmp_path / "run" / "log.csv").read_text().count("\n") == 4  # header + 3 iterations
    # The same curve as TensorBoard scalars beside the CSV, at the samples trained.
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    tb = EventAccumulator(str(tmp_path / "run" / "log.tb"))
    tb.Reload()
    rewards = tb.Scalars("reward")
    assert [e.step for e in rewards] == [128, 256, 384] and rewards[-1].value == pytest.approx(row["reward"], rel=1e-5)
    model, cfg2 = load_expert(tmp_path / "run" / "expert.pt")
    assert cfg2 == cfg
    lineage = torch.load(tmp_path / "run" / "expert.pt", weights_only=True)["lineage"]
    assert lineage["parent"] is None  # trained from scratch, in one sitting of 3 iterations
    assert [(x["counter"], x["from"], x["to"]) for x in lineage["sittings"]] == [("samples", 0, 384)]
    assert lineage["sittings"][0]["config"] == cfg.to_dict()
    obs = torch.from_numpy(trainer.obs)
    assert torch.allclose(model.act(obs), trainer.model.act(obs))
    r = evaluate_expert(tmp_path / "run", episodes=4, seed=0)
    assert r["episodes"] == 4 and r["mpjpe_mm"] > 0
    failed = r["failure_clip_times_s"].get(cfg.clips[0], [])
    assert len(failed) == round(4 * (1 - r["success_rate"]))


def test_a_rollouts_next_values_are_the_critic_on_the_state_after_each_step(tmp_path):
    # The rollout takes V(s') from the next step's forward pass where the episode goes on and
    # runs the critic only on the final observations of the episodes that ended (and after the
    # last step); the values must be those of the critic on every step's final observation.
    trainer = Trainer(ExpertConfig(**SMALL), tmp_path / "run")
    trainer.sim.step_count[:4] = trainer.sim.episode_limit[:4] - np.array([3, 6, 9, 16])
    finals, step = [], trainer.sim.step

    def recording(*args, **kwargs):
        r = step(*args, **kwargs)
        finals.append(r.final_obs.copy())
        return r

    trainer.sim.step = recording
    roll = trainer.collect()
    assert roll["done"][:, :4].any(axis=0).all() and not roll["done"][-1, :4].any()
    with torch.no_grad():
        want = np.stack([trainer.model(torch.from_numpy(f))[1].numpy() for f in finals])
    np.testing.assert_allclose(roll["next_values"], want, rtol=1e-5, atol=1e-6)


def test_resume_continues_exactly(tmp_path):
    cfg = ExpertConfig(**SMALL)
    straight = Trainer(cfg, tmp_path / "a")
    straight.run(progress=False)
    interrupted = Trainer(cfg, tmp_path / "b")
    for _ in range(2):
        interrupted.iterate()
    interrupted.save()  # what a periodic checkpoint leaves before a kill
    interrupted.sim.close()
    # The next sitting may step the envs in another number of threads: the result is the same.
    resumed = Trainer(ExpertConfig(**{**SMALL, "threads": 1}), tmp_path / "b", resume=True)
    assert resumed.iteration == 2
    resumed.run(progress=False)
    assert resumed.samples == straight.samples
    assert torch.equal(_params(resumed.model), _params(straight.model))
    with pytest.raises(ValueError, match=r"another configuration \(ppo.gamma 0.95 \(now 0.99\); seed 3 \(now 4\)\)"):
        Trainer(ExpertConfig(**{**SMALL, "seed": 4, "ppo": ppo.PPOConfig(gamma=0.99)}), tmp_path / "b", resume=True)


def test_bad_checkpoints_give_clear_errors(tmp_path):
    bad = tmp_path / "bad.pt"
    torch.save({"format": "pdp-expert", "model": torch.zeros(1000)}, bad)
    bad.write_bytes(bad.read_bytes()[:2000])  # a checkpoint cut short, as by a full disk
    with pytest.raises(CheckpointError, match="bad.pt: not a readable checkpoint"):
        load_checkpoint(bad, expect="pdp-expert")
    torch.save({"format": "something-else"}, tmp_path / "other.pt")
    with pytest.raises(CheckpointError, match="expected a 'pdp-expert'"):
        load_expert(tmp_path / "other.pt")
    with pytest.raises(CheckpointError, match="no such file"):
        load_expert(tmp_path / "missing.pt")


def test_learning_rate_follows_the_kl():
    model = ppo.ActorCritic(3, 2)
    opt = torch.optim.Adam(model.parameters(), lr=1e-4)
    cfg = ppo.PPOConfig()
    assert ppo.adapt_learning_rate(opt, 0.05, cfg) == pytest.approx(1e-4 / 1.5)
    assert ppo.adapt_learning_rate(opt, 0.01, cfg) == pytest.approx(1e-4 / 1.5)  # inside the band: kept
    assert ppo.adapt_learning_rate(opt, 0.001, cfg) == pytest.approx(1e-4)
    assert opt.param_groups[0]["lr"] == pytest.approx(1e-4)


def test_warm_start_adds_the_push_flag_without_changing_the_actions(tmp_path):
    cfg = ExpertConfig(**SMALL)
    Trainer(cfg, tmp_path / "walk").run(progress=False)
    push_cfg = ExpertConfig(**{**SMALL, "tracking": TrackingConfig(push=PushConfig(enabled=True))})
    pushed = Trainer(push_cfg, tmp_path / "push", init=tmp_path / "walk")
    from pdp.checkpoint import file_digest

    assert pushed.lineage["parent"] == {"file": "walk/expert.pt", "sha256": file_digest(tmp_path / "walk" / "expert.pt")}
    src, _ = load_expert(tmp_path / "walk")
    obs = torch.from_numpy(pushed.obs)
    assert obs.shape[1] == src.obs_norm.mean.shape[0] + 1
    assert torch.allclose(pushed.model.act(obs), src.act(obs[:, :-1]), atol=1e-5)
    obs[:, -1] = 1.0  # the flag changes nothing until the expert learns to use it
    assert torch.allclose(pushed.model.act(obs), src.act(obs[:, :-1]), atol=1e-5)
    pushed.sim.close()
    # A warm start may lower the exploration noise (fine-tuning for precision), not below its floor.
    quieter = Trainer(ExpertConfig(**{**SMALL, "min_std": 0.1}), tmp_path / "quiet", init=tmp_path / "walk", init_std=0.12)
    assert torch.allclose(quieter.model.std(), torch.full((28,), 0.12)) and not torch.allclose(src.std(), quieter.model.std())
    assert torch.allclose(quieter.model.act(obs[:, :-1]), src.act(obs[:, :-1]))  # the same mean actions
    quieter.sim.close()
    with pytest.raises(ValueError, match="below --min-std"):
        Trainer(cfg, tmp_path / "bad", init=tmp_path / "walk", init_std=0.05)


def test_reference_problems_name_the_joints_the_character_cannot_follow():
    import dataclasses

    from pdp.character import JOINT_NAMES
    from pdp.expert.train import reference_problems

    walk = library_clip("walk")
    assert reference_problems(walk) == []
    # A walk whose right knee winds a full turn per cycle: past the knee's range, and a 360 deg
    # jump from the loop's last frame to its first.
    joints = walk.joints.copy()
    joints[:, JOINT_NAMES.index("right_knee")] -= np.linspace(0.0, 2 * np.pi, walk.num_frames)
    problems = reference_problems(dataclasses.replace(walk, joints=joints))[:2]  # (the folded leg also lifts it)
    assert all("right_knee" in p for p in problems)
    assert "joint ranges" in problems[0] and "360 deg" in problems[1]
    # The jump's flight falls at gravity's rate; played 1.5x too fast it falls at 2.25 g.
    jump = library_clip("jump")
    assert reference_problems(jump) == []
    fast = reference_problems(library_clip("jump:x1.5"))  # the NAME:xSPEED variant
    assert len(fast) == 1 and "airborne" in fast[0] and "not 9.81" in fast[0]
    assert 20.0 < float(fast[0].split("falls at ")[1].split(" m/s")[0]) < 24.0
    assert library_clip("jump:x1.5").fps == 1.5 * jump.fps and library_clip("jump:x1.5").name == "jump:x1.5"
    mirrored_fast = library_clip("walk:mirrored:x2")
    assert mirrored_fast.fps == 2 * walk.fps and np.allclose(mirrored_fast.joints, walk.mirrored().joints)
    from pdp.motion.clip import ClipError

    for bad in ("jump:fast", "jump:x0", "jump:xx"):
        with pytest.raises(ClipError, match="unknown clip variant"):
            library_clip(bad)
    # The library answers `in` for variants, and a variant carries its clip's captions.
    from pdp.motion.library import MotionLibrary

    lib = MotionLibrary.default()
    assert "walk:mirrored:x2" in lib and "jump:fast" not in lib and "nosuch:x2" not in lib
    assert lib.captions("walk:mirrored") == lib.captions("walk") != []


def test_entry_episodes_start_in_another_clips_pose_at_the_one_shot_clips_beginning(tmp_path):
    walk = build_tables(("walk",), 1.0 / 30.0, 1.0)
    punch = build_tables(("punch",), 1.0 / 30.0, 1.0)
    cfg = CurriculumConfig(entry_clips=("walk",), entry_fraction=1.0)
    sim, _ = _training_sim(punch, 6, cfg, entry_tables=walk, seed=3)
    assert np.all(sim.start < ENTRY_STEPS)  # the punch's reference starts at its beginning...
    poses = walk[0].qpos[:, 7:]
    for e in sim.envs:  # ...with the character in a walk pose (its joints are a walk frame)
        assert np.abs(poses - e.data.qpos[7:]).max(axis=1).min() < 1e-9
    plain = TrackingSim(punch, 32, threads=1, seed=3)
    assert plain.start.max() >= ENTRY_STEPS  # without entries, starts anywhere in the clip
    with pytest.raises(ValueError, match="entry_tables"):
        _training_sim(walk, 2, cfg)
    with pytest.raises(ValueError, match="entry_clips"):
        CurriculumConfig(entry_fraction=0.5)
    # An expert trained with entries saves and reloads its config, and whoever drives it
    # afterwards (evaluation, collection) chooses the starts itself.
    from pdp.data.collect import CollectConfig, collect

    run = tmp_path / "run"
    Trainer(ExpertConfig(**{**SMALL, "curriculum": cfg}), run).run(progress=False)
    assert load_expert(run)[1].curriculum == cfg
    assert evaluate_expert(run, episodes=2)["episodes"] == 2
    collect([run], tmp_path / "d.zarr", CollectConfig(episodes=2, episode_seconds=0.3, num_envs=2), progress=False)


def test_an_entry_anchor_keeps_the_reference_pelvis_under_the_character_then_lets_go():
    walk, run = build_tables(("walk",), 1.0 / 30.0, 1.0), build_tables(("run",), 1.0 / 30.0, 2.0)
    gaps = {}
    for anchor_s in (0.0, 0.3):
        sim, _ = _training_sim(run, 4, CurriculumConfig(entry_clips=("walk",), entry_fraction=1.0), entry_tables=walk,
                                config=TrackingConfig(entry_anchor_s=anchor_s, terminate_distance=9.0), seed=5)
        assert sim.entering.all()
        gap = []
        for k in range(20):
            if k == 12:  # a snapshot inside the window carries the anchors
                state = sim.get_state()
                anchors = sim.anchor.copy()
            r = sim.step(_playback(sim))
            gap.append(np.linalg.norm(r.body_pos[:, 0, :2] - r.ref_body_pos[:, 0, :2], axis=-1).max())
        gaps[anchor_s] = np.array(gap)
    assert gaps[0.0][5] > 0.05  # the run's reference leaves the walking character behind...
    assert gaps[0.3][:9].max() < 1e-9  # ...unless, for 0.3 s (9 steps), it follows the pelvis
    assert gaps[0.3][-1] > 0.02  # then it goes its own way again
    sim.set_state(state)
    assert np.array_equal(sim.anchor, anchors) and sim.entering.all()
    sim.reset(np.ones(4, dtype=bool), clip=np.zeros(4, dtype=int), start=np.zeros(4, dtype=int))
    assert not sim.entering.any() and not sim.anchor.any()  # a plain start has no anchor
    with pytest.raises(ValueError, match="entry_anchor_s"):
        TrackingConfig(entry_anchor_s=-1.0)


def test_episodes_end_on_the_farthest_body_or_on_the_mean_distance():
    tables = build_tables(("walk",), 1.0 / 30.0, 1.0)
    ended = {}
    for on in ("max", "mean"):
        sim = TrackingSim(tables, 1, config=TrackingConfig(terminate_distance=0.3, terminate_on=on), threads=1)
        sim.reset(np.ones(1, dtype=bool), clip=np.zeros(1, dtype=int), start=np.zeros(1, dtype=int))
        q = tables[0].qpos[0].copy()
        q[sim.envs[0].model.joint("right_shoulder_x").qposadr[0]] -= 2.5  # the right arm swung up
        sim.reset_to_state(0, q, tables[0].qvel[0])
        ended[on] = bool(sim.step(_playback(sim)).terminated[0])
    assert ended == {"max": True, "mean": False}  # the wrist 0.95 m off; the 15 bodies 0.11 m on average
    with pytest.raises(ValueError, match="terminate_on"):
        TrackingConfig(terminate_on="min")


def test_eval_expert_can_start_every_episode_entering_from_another_clip():
    from conftest import ROOT

    KICK = ROOT / "checkpoints" / "experts" / "kick.pt"
    from pdp.eval.runner import run_episodes
    from pdp.policy.controller import load_controller

    def pose_gap(entry):
        t = run_episodes(load_controller(KICK), clips=["kick"], episodes=8, seconds=0.2, seed=0,
                         entry_from=entry)
        rel = [(x.body_pos[0] - x.body_pos[0][:1]) - (x.ref_body_pos[0] - x.ref_body_pos[0][:1]) for x in t]
        return np.array([np.linalg.norm(r, axis=-1).mean() for r in rel])

    assert pose_gap(None).max() < 0.05  # on the reference (its pose after one step)
    assert pose_gap(["walk"]).min() > 0.06  # in a walk pose while the kick's reference begins
    r = evaluate_expert(KICK, episodes=4, entry_from=["walk"])
    assert r["entry_from"] == ["walk"] and r["episodes"] == 4 and r["entry_anchor_s"] == 0.0
    # Anchored for a second (whatever the expert was trained with), the kick's reference starts
    # where the character is: the global error halves (161 -> 78 mm here), the local one stays.
    anchored = evaluate_expert(KICK, episodes=4, entry_from=["walk"], entry_anchor_s=1.0)
    assert anchored["entry_anchor_s"] == 1.0 and anchored["g_mpjpe_mm"] < 0.7 * r["g_mpjpe_mm"]


def test_eval_expert_can_start_one_episode_from_every_start_frame():
    from conftest import ROOT

    from pdp.eval.experts import format_result
    from pdp.sim.reference import build_tables

    kick = build_tables(("kick",), 1.0 / 30.0, 1.0)[0]
    r = evaluate_expert(ROOT / "checkpoints" / "experts" / "kick.pt", episodes=3, action_noise=1.0, every_start=True)
    assert r["episodes"] == kick.num_starts and r["every_start"]
    assert "episodes (one from every start frame)" in format_result(r)
    starts = r["failure_start_times_s"].get("kick", [])
    assert len(starts) == round(kick.num_starts * (1 - r["success_rate"])) > 0  # heavy noise: some fall
    assert len(set(starts)) == len(starts)  # each start frame once
    assert all(abs(t * 30 - round(t * 30)) < 0.02 and round(t * 30) < kick.num_starts for t in starts)



def test_eval_expert_cli_passes_every_start_and_seconds(tmp_path):
    import json

    from conftest import ROOT

    from pdp.cli import main

    (walk,) = build_tables(("walk",), 1.0 / 30.0, 1.0)
    out = tmp_path / "r.json"
    assert main(["eval-expert", str(ROOT / "checkpoints" / "experts" / "walk.pt"), "--every-start", "--seconds", "0.5",
                 "--json", str(out)]) == 0
    r = json.loads(out.read_text())
    assert r["every_start"] and r["episodes"] == walk.num_starts
    assert r["episode_length_s"] == pytest.approx(0.5, abs=0.04)  # cyclic: --seconds long


def test_failure_focus_starts_episodes_shortly_before_where_recent_ones_failed():
    walk, kick = build_tables(("walk", "kick"), 1.0 / 30.0, 2.0)  # cyclic, one-shot
    focus = FailureFocus([walk, kick], lead_steps=6)
    rng = np.random.default_rng(0)
    assert focus.draw(0, rng) is None  # no failures yet: the env draws uniformly
    focus.record(np.array([0, 1]), np.array([walk.num_starts + 30, 10_000]))  # a walk cycle later; past kick's end
    assert {focus.draw(0, rng) for _ in range(200)} == set(range(24, 31))
    assert {focus.draw(1, rng) for _ in range(200)} == set(range(kick.num_starts - 7, kick.num_starts))
    focus.record(np.zeros(FailureFocus.MEMORY, dtype=int), np.full(FailureFocus.MEMORY, 5))
    assert focus.counts[30] == pytest.approx(np.exp(-1), rel=1e-3)  # old failures fade
    # In the env: an episode that fails counts at its frame, and resets start before such frames.
    cfg = CurriculumConfig(focus_fraction=1.0, focus_lead_s=0.2)
    sim, starts = _training_sim([walk], 16, cfg, config=TrackingConfig(terminate_distance=0.25), seed=2)
    rng = np.random.default_rng(1)
    for _ in range(30):
        frame = sim.start + sim.step_count + 1
        r = sim.step(_playback(sim, rng.normal(0.0, 2.0, (16, 28))))  # flailing: episodes fail within a few steps
        if r.terminated.any():
            break
    assert set(np.flatnonzero(starts.focus.counts)) == set(frame[r.terminated] % walk.num_starts)
    starts.focus.counts[:] = 0
    starts.focus.counts[30] = 1.0
    sim.reset(np.ones(16, dtype=bool))
    assert set(sim.start) <= set(range(24, 31)) and len(set(sim.start)) > 2
    state = starts.state()
    starts.focus.counts[:] = 0
    starts.load(state)
    assert np.array_equal(starts.focus.counts, state["focus"])
    # An env that never terminates never focuses.
    quiet, quiet_starts = _training_sim([walk], 4, CurriculumConfig(focus_fraction=1.0),
                                        config=TrackingConfig(terminate_distance=np.inf))
    for _ in range(5):
        quiet.step(_playback(quiet, rng.normal(0.0, 2.0, (4, 28))))
    assert not quiet_starts.focus.counts.any()
    with pytest.raises(ValueError, match="focus_fraction"):
        CurriculumConfig(focus_fraction=1.5)


def test_failure_focus_on_starts_counts_a_failed_episode_at_the_frame_it_started_from():
    (walk,) = build_tables(("walk",), 1.0 / 30.0, 2.0)
    cfg = CurriculumConfig(focus_fraction=1.0, focus_lead_s=0.0, focus_on="start")
    sim, starts = _training_sim([walk], 16, cfg, config=TrackingConfig(terminate_distance=0.25), seed=2)
    sim.reset(np.ones(16, dtype=bool), clip=np.zeros(16, dtype=int), start=np.arange(16) + 5)
    rng = np.random.default_rng(1)
    for step in range(30):
        started = sim.start.copy()
        r = sim.step(_playback(sim, rng.normal(0.0, 2.0, (16, 28))))  # flailing: episodes fail within a few steps
        if r.terminated.any():
            break
    assert step > 0  # they failed away from their starts, so the two modes count different frames
    assert set(np.flatnonzero(starts.focus.counts)) == set(started[r.terminated])
    sim.reset(np.ones(16, dtype=bool))  # lead 0: the resets start exactly where failures started
    assert set(sim.start) <= set(started[r.terminated])
    with pytest.raises(ValueError, match="focus_on"):
        CurriculumConfig(focus_on="end")


def test_blend_starts_begin_between_the_reference_and_a_state_the_expert_reached():
    (walk,) = build_tables(("walk",), 1.0 / 30.0, 2.0)
    cfg = CurriculumConfig(focus_fraction=1.0, focus_lead_s=0.0, blend_starts=1.0)
    sim, starts = _training_sim([walk], 4, cfg, config=TrackingConfig(terminate_distance=np.inf), seed=3)
    sim.reset(np.ones(4, dtype=bool), clip=np.zeros(4, dtype=int), start=np.zeros(4, dtype=int))
    steps = VisitedStates.MIN_STEPS + 2
    for _ in range(steps):
        sim.step(_playback(sim))  # the reference played back: the character tracks it for a while
    seen = np.flatnonzero(starts.visited.seen)
    assert set(seen) == set(range(VisitedStates.MIN_STEPS, steps + 1))  # not the steps just after the start
    reached_q, reached_v = starts.visited.get(0, 16)
    assert not np.allclose(reached_q, walk.qpos[16])  # physics drifts from the reference
    starts.focus.counts[:] = 0
    starts.focus.counts[16] = 1.0  # every focused reset starts at frame 16
    sim.reset(np.ones(4, dtype=bool))
    assert set(sim.start) == {16}
    weights = []
    for e in sim.envs:
        q = e.data.qpos
        assert np.allclose(q[:2], walk.qpos[16, :2])  # over the reference's pelvis
        w = np.dot(q[7:] - walk.qpos[16, 7:], reached_q[7:] - walk.qpos[16, 7:]) / np.sum(
            (reached_q[7:] - walk.qpos[16, 7:]) ** 2)
        assert np.allclose(q[7:], (1 - w) * walk.qpos[16, 7:] + w * reached_q[7:])  # on the line between them
        weights.append(w)
    assert all(0 < w < 1 for w in weights) and len({round(w, 6) for w in weights}) == 4
    q0, v0 = blend_state(walk.qpos[16], walk.qvel[16], reached_q, reached_v, 0.0)
    q1, v1 = blend_state(walk.qpos[16], walk.qvel[16], reached_q, reached_v, 1.0)
    assert np.allclose(q0, walk.qpos[16]) and np.allclose(v0, walk.qvel[16])
    assert np.allclose(q1[2:], reached_q[2:]) and np.allclose(v1, reached_v) and np.allclose(q1[:2], walk.qpos[16, :2])
    state = starts.state()  # resumable: the visited states are in the curriculum's state
    starts.visited.seen[:] = False
    starts.load(state)
    assert np.array_equal(np.flatnonzero(starts.visited.seen), seen)
    plain, plain_starts = _training_sim([walk], 2, CurriculumConfig(), config=TrackingConfig(terminate_distance=np.inf))
    for _ in range(steps):
        plain.step(_playback(plain))
    assert not plain_starts.visited.seen.any()  # off: nothing recorded
    with pytest.raises(ValueError, match="focus_fraction"):
        CurriculumConfig(blend_starts=0.5)


def test_format_1_expert_configs_split_into_tracking_rewards_and_curriculum():
    from pathlib import Path

    from pdp.expert.config import migrate
    from pdp.expert.controller import ExpertController

    old = {"clips": ["walk"], "hidden": [256, 256], "ppo": {"gamma": 0.99},
           "task": {"action_scale": 0.4, "horizon_s": 10.0, "terminate_distance": 0.5, "terminate_on": "mean",
                    "heading": "twist", "rewards": {"pose": 0.3, "body": 0.2},
                    "push": {"enabled": True, "fraction": [0.1, 0.2]}, "entry_clips": ["run"], "entry_fraction": 0.5,
                    "entry_anchor_s": 0.3, "focus_fraction": 0.5, "focus_lead_s": 0.0, "focus_on": "start",
                    "blend_starts": 0.8}}
    cfg = ExpertConfig.from_dict(old)
    assert cfg.action_scale == 0.4 and cfg.ppo.gamma == 0.99
    assert cfg.tracking == TrackingConfig(terminate_on="mean", heading="twist", entry_anchor_s=0.3,
                                          push=PushConfig(enabled=True, fraction=(0.1, 0.2)))
    assert (cfg.rewards.pose, cfg.rewards.body, cfg.rewards.root) == (0.3, 0.2, task.RewardWeights().root)
    assert cfg.curriculum == CurriculumConfig(entry_clips=("run",), entry_fraction=0.5, focus_fraction=0.5,
                                              focus_lead_s=0.0, focus_on="start", blend_starts=0.8)
    assert ExpertConfig.from_dict(cfg.to_dict()) == cfg  # today's layout reads back as it is
    with pytest.raises(TypeError, match="unknown task settings"):
        migrate({**old, "task": {**old["task"], "gait": 1}})
    # The shipped dance_b expert (a format-1 file) trained with blended starts; driving it is the
    # tracking settings alone, no curriculum.
    expert = ExpertController(Path(__file__).resolve().parents[1] / "checkpoints" / "experts" / "dance_b.pt")
    assert expert.config.curriculum.blend_starts > 0 and expert.tracking is expert.config.tracking


# ----------------------------------------------------------------------------- demonstrations
def test_demonstrated_actions_are_cloned_beside_ppo():
    assert ppo.demo_loss(torch.ones(3, 2), torch.ones(3, 2)).item() == 0.0
    assert ppo.demo_loss(torch.zeros(2, 2), torch.tensor([[1.0, 2.0], [0.0, 0.0]])).item() == pytest.approx(2.5)
    torch.manual_seed(0)
    g = torch.Generator().manual_seed(0)
    model = ppo.ActorCritic(5, 2)
    opt = torch.optim.Adam(model.parameters(), lr=1e-3)
    obs = torch.randn(64, 5, generator=g)
    with torch.no_grad():
        actions = model.act(obs)
        logp = model.distribution(actions).log_prob(actions).sum(-1)
    batch = {"obs": obs, "actions": actions, "logp": logp, "adv": torch.zeros(64), "returns": torch.zeros(64)}
    demos = {"obs": torch.randn(4, 5, generator=g), "actions": torch.full((4, 2), 0.5)}
    cfg = ppo.PPOConfig(epochs=20, minibatch=64, demo_coef=1.0)
    before = ppo.demo_loss(model.act(demos["obs"]), demos["actions"]).item()
    stats = ppo.update(model, opt, batch, cfg, g, demos)  # no advantage: only the cloning term moves the actor
    after = ppo.demo_loss(model.act(demos["obs"]), demos["actions"]).item()
    assert after < 0.5 * before and before > stats["demo_loss"] > after
    drawn = ppo.PPOConfig(epochs=20, minibatch=64, demo_coef=1.0, demo_batch=2)  # 2 of the 4 per minibatch
    ppo.update(model, opt, batch, drawn, g, {"obs": demos["obs"], "actions": -demos["actions"]})
    assert ppo.demo_loss(model.act(demos["obs"]), -demos["actions"]).item() < 0.5 * before
    assert "demo_loss" not in ppo.update(model, opt, batch, cfg, g)
    with pytest.raises(ValueError, match="go together"):
        ExpertConfig(**{**SMALL, "demos": ("a.pt",)})
    with pytest.raises(ValueError, match="go together"):
        ExpertConfig(**{**SMALL, "ppo": ppo.PPOConfig(demo_coef=1.0)})
    with pytest.raises(ValueError, match="demo_batch must be >= 1"):
        ExpertConfig(**{**SMALL, "demos": ("a.pt",), "ppo": ppo.PPOConfig(demo_coef=1.0, demo_batch=0)})


def test_a_run_with_demonstrations_keeps_them_and_resumes_exactly_without_the_files(tmp_path):
    from pdp.expert.demos import save_demos

    probe = Trainer(ExpertConfig(**SMALL), tmp_path / "probe")
    obs = probe.sim.observe()
    probe.sim.close()
    demo = save_demos(tmp_path / "demo.pt", obs, np.full((len(obs), 28), 0.3), {"clip": "kick"})
    cfg = ExpertConfig(**{**SMALL, "demos": (str(demo),), "ppo": ppo.PPOConfig(demo_coef=1.0)})
    straight = Trainer(cfg, tmp_path / "a")
    first = ppo.demo_loss(straight.model.act(straight.demos["obs"]), straight.demos["actions"]).item()
    row = straight.run(progress=False)
    assert np.isfinite(row["demo_loss"]) and row["demo_loss"] < first
    interrupted = Trainer(cfg, tmp_path / "b")
    interrupted.iterate()
    interrupted.save()
    interrupted.sim.close()
    demo.unlink()  # a resumed run reads its demonstrations from its own checkpoint
    resumed = Trainer(cfg, tmp_path / "b", resume=True)
    resumed.run(progress=False)
    assert torch.equal(_params(resumed.model), _params(straight.model))
    short = save_demos(tmp_path / "short.pt", obs[:, :10], np.zeros((len(obs), 28)), {})
    with pytest.raises(CheckpointError, match="short.pt: demonstrations of 10 observation"):
        Trainer(ExpertConfig(**{**cfg.__dict__, "demos": (str(short),)}), tmp_path / "c")


def test_a_universal_run_tracks_stitched_sequences_beside_its_clips_drawn_off_the_evaluations_seeds(tmp_path):
    from pdp.expert.train import training_references
    from pdp.motion.library import MotionLibrary
    from pdp.motion.stitch import StitchConfig, random_sequence

    cfg = ExpertConfig(**{**SMALL, "clips": ("walk", "kick"), "sequences": 3, "sequence_seconds": 6.0,
                          "sequence_seed": 4})
    tables = training_references(cfg)
    assert [t.name for t in tables[:2]] == ["walk", "kick"] and len(tables) == 5
    again = random_sequence(MotionLibrary.default(), ["walk", "kick"], StitchConfig(seconds=6.0), seed=400_001)
    np.testing.assert_allclose(tables[3].qpos[: again.num_frames - 1], again.qpos[: again.num_frames - 1], atol=1e-6)
    assert not tables[3].loop and tables[3].num_starts > 100  # a 6 s sequence: starts anywhere along it
    trainer = Trainer(cfg, tmp_path / "run")
    assert len(trainer.sim.tables) == 5
    trainer.sim.close()
    with pytest.raises(ValueError, match="sequences"):
        ExpertConfig(**{**SMALL, "sequences": -1})


def test_a_critic_warmup_trains_the_critic_alone_at_the_top_rate_then_the_actor_starts_at_the_set_rate(tmp_path):
    cfg = ExpertConfig(**{**SMALL, "critic_warmup": 2, "total_samples": 8 * 16 * 2})
    trainer = Trainer(cfg, tmp_path / "run")
    actor = lambda: torch.cat([p.detach().flatten().clone() for p in trainer.model.actor.parameters()])  # noqa: E731
    critic = lambda: torch.cat([p.detach().flatten().clone() for p in trainer.model.critic.parameters()])  # noqa: E731
    a0, c0 = actor(), critic()
    std0 = trainer.model.log_std.detach().clone()
    rows = [trainer.iterate(), trainer.iterate()]
    assert torch.equal(actor(), a0) and torch.equal(trainer.model.log_std, std0)  # the actor did not move
    assert not torch.equal(critic(), c0)
    assert [r["lr"] for r in rows] == [cfg.ppo.lr_range[1]] * 2 and rows[0]["approx_kl"] == 0.0
    row = trainer.iterate()  # the third: PPO as usual, from the set rate
    assert not torch.equal(actor(), a0) and row["approx_kl"] > 0
    assert row["lr"] in (cfg.ppo.lr, cfg.ppo.lr * 1.5, max(cfg.ppo.lr_range[0], cfg.ppo.lr / 1.5))
    trainer.sim.close()


def test_a_cyclic_motion_is_entered_at_its_frame_nearest_the_pose_entered_from():
    from pdp.motion.stitch import state_features
    from pdp.sim.tracking import matched_frame

    walk, run = build_tables(("walk", "run"), 1.0 / 30.0, 1.0)
    for k in (3, 17, 29):  # a walk state finds its own frame of the walk
        assert matched_frame(walk, walk.qpos[k], walk.qvel[k]) == k
    sim = TrackingSim([run], 6, config=TrackingConfig(), threads=1, seed=4)
    sim.reset(np.ones(6, dtype=bool), clip=np.zeros(6, dtype=int), start=np.zeros(6, dtype=int))
    rng = np.random.default_rng(0)
    feats = state_features(run.qpos[: run.num_starts], run.qvel[: run.num_starts])
    for i in range(6):
        sim.enter(i, [walk], rng)
        q, v = sim.envs[i].data.qpos.copy(), sim.envs[i].data.qvel.copy()
        gap = ((feats - state_features(q[None], v[None])) ** 2).sum(1)
        assert sim.start[i] == int(np.argmin(gap))  # the run's frame nearest the walk pose it starts in
        ref = run.qpos[sim.start[i]]
        assert np.allclose(q[:2], ref[:2])  # over the reference's pelvis there
    assert len(set(sim.start.tolist())) > 1  # different walk poses, different frames of the run


def test_a_one_shot_clip_is_entered_from_only_at_its_end():
    from pdp.sim.tracking import EXIT_WINDOW_S, source_frame

    kick, walk = build_tables(("kick", "walk"), 1.0 / 30.0, 1.0)
    rng = np.random.default_rng(0)
    frames = np.array([source_frame(kick, rng) for _ in range(300)])
    end = round(kick.duration / kick.dt)
    assert frames.min() >= end - round(EXIT_WINDOW_S / kick.dt) and frames.max() <= end < len(kick.qpos)
    assert len(set(frames.tolist())) > 10  # the whole window, not one pose
    walk_frames = np.array([source_frame(walk, rng) for _ in range(300)])
    assert walk_frames.min() < 10 and walk_frames.max() > len(walk.qpos) - 20  # a cyclic clip: anywhere


def test_a_retimed_reference_moves_its_clock_to_the_character_within_its_window():
    """``TrackingSim.retime``: the reference jumps to the frame of the character's state when it
    lies within the window (ahead, or the frame before), never further; the reads follow it,
    and a clock moved past a one-shot clip's end holds its last frame (never the next table's)."""
    kick, walk = build_tables(("kick", "walk"), 1.0 / 30.0, 1.0)
    sim = TrackingSim([kick, walk], 3, config=TrackingConfig(terminate_distance=9.0), threads=1)
    sim.reset(np.ones(3, dtype=bool), clip=np.array([1, 1, 1]), start=np.array([10, 10, 10]))
    for i, frame in enumerate((14, 9, 25)):  # ahead in the window, the frame before, far ahead
        sim.reset_to_state(i, walk.qpos[frame], walk.qvel[frame])
    sim.retime(np.array([True, True, True]), ahead=6)
    assert sim.frame[0] == 14 and sim.frame[1] == 9
    assert 10 <= sim.frame[2] <= 16  # no further than the window
    assert np.allclose(sim.reference("qpos"), walk.qpos[sim.frame])
    assert np.allclose(sim.state_rows()["ref_qpos"][0, 0], walk.qpos[15])  # the rows' look-ahead follows too
    sim.reset(np.array([True, False, False]), clip=np.array([0, 1, 1]), start=np.array([0, 10, 10]))
    assert sim.frame[0] == 0  # a reset forgets the shift
    end = len(kick.qpos) - 1
    sim.reset_to_state(0, kick.qpos[end - 4], kick.qvel[end - 4])
    sim.step_count[0] = end - 8
    sim.retime(np.array([True, False, False]), ahead=6)
    assert sim.frame[0] == end - 4  # as far as the look-ahead allows
    sim.step_count[0] += 10  # the episode runs on past the clip
    assert np.allclose(sim.reference("qpos", 4)[0], kick.qpos[end])  # the kick's last frame, not the walk's first


def test_an_always_anchored_reference_stands_under_the_character_and_faces_its_way():
    """``TrackingConfig.anchor_always``: after every step the reference is moved and turned so that
    its pelvis is under the character's, facing its heading; the reference keeps its own shape
    (its bodies' distances to the pelvis), a snapshot carries the turn, and a reset forgets it."""
    from pdp.motion.rotations import quat_mul
    from pdp.motion.rotations import twist_heading as twist

    walk = build_tables(("walk",), 1.0 / 30.0, 2.0)
    gaps = {}
    for always in (False, True):
        sim = TrackingSim(walk, 2, config=TrackingConfig(anchor_always=always, terminate_distance=9.0), threads=1)
        sim.reset(np.ones(2, dtype=bool), clip=np.zeros(2, dtype=int), start=np.array([5, 20]))
        for i, (dx, turn) in enumerate(((0.6, 0.7), (-0.4, -1.2))):  # the characters moved and turned off it
            q, v = walk[0].qpos[sim.start[i]].copy(), walk[0].qvel[sim.start[i]].copy()
            q[0] += dx
            q[3:7] = quat_mul(np.array([np.cos(turn / 2), 0.0, 0.0, np.sin(turn / 2)]), q[3:7])
            sim.reset_to_state(i, q, v)
        for _ in range(6):
            sim.step(_playback(sim))
        here = np.stack([e.data.qpos[:7] for e in sim.envs])
        ref = sim.reference("qpos")
        body = sim.reference("body_pos", 2)
        raw = walk[0].body_pos[sim.frame + 2]
        raw_rel = np.linalg.norm(raw - raw[:, :1], axis=-1)
        assert np.allclose(np.linalg.norm(body - body[:, :1], axis=-1), raw_rel)  # its shape is its own
        gaps[always] = (np.linalg.norm(here[:, :2] - ref[:, :2], axis=1).max(),
                        np.abs(np.angle(np.exp(1j * (twist(here[:, 3:7]) - twist(ref[:, 3:7]))))).max())
    assert gaps[False][0] > 0.3 and gaps[False][1] > 0.5  # a plain reference stays where it was...
    assert gaps[True][0] < 1e-6 and gaps[True][1] < 1e-6  # ...an anchored one comes under the character
    quat = sim.reference("body_quat")
    assert np.allclose(np.linalg.norm(quat, axis=-1), 1.0)
    assert np.abs(twist(quat[:, 0]) - twist(sim.reference("qpos")[:, 3:7])).max() < 1e-6  # bodies turn with it
    state = sim.get_state()
    turn = sim.turn.copy()
    sim.reset(np.ones(2, dtype=bool), clip=np.zeros(2, dtype=int), start=np.zeros(2, dtype=int))
    assert not sim.turn.any() and not sim.anchor.any()
    sim.set_state(state)
    assert np.array_equal(sim.turn, turn)


def test_random_pushes_take_the_configured_magnitudes_and_the_flag_sets_them():
    from pdp.cli import _expert_config, build_parser
    from pdp.sim.env import GRAVITY, TOTAL_MASS

    tables = build_tables(("walk",), 1.0 / 30.0, 10.0)
    for low, high in ((0.05, 0.06), (0.19, 0.2)):
        push = PushConfig(enabled=True, fraction=(low, high), interval=(0.1, 0.2))
        sim = TrackingSim(tables, 4, config=TrackingConfig(push=push, terminate_distance=9.0), threads=1, seed=3)
        sim.reset(np.ones(4, dtype=bool))
        seen = []
        for _ in range(40):
            sim.step(_playback(sim))
            seen += [np.linalg.norm(e.push_force[:2]) for e in sim.envs if e.pushing]
        fractions = np.array(seen) / (TOTAL_MASS * GRAVITY)
        assert len(fractions) > 10 and fractions.min() >= low - 1e-9 and fractions.max() <= high + 1e-9
    args = build_parser().parse_args(["train-expert", "--clips", "walk", "--out", "x", "--push",
                                      "--push-fraction", "0.1", "0.2"])
    assert _expert_config(args, ("walk",)).tracking.push == PushConfig(enabled=True, fraction=(0.1, 0.2))
    with pytest.raises(ValueError, match="push fraction"):
        PushConfig(fraction=(0.2, 0.1))
