import importlib.util
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]
_spec = importlib.util.spec_from_file_location("start_feasibility", ROOT / "scripts" / "start_feasibility.py")
feasibility = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(feasibility)
KICK = ROOT / "checkpoints" / "experts" / "kick.pt"


def test_smooth_corrections_pass_through_their_knots():
    knots = np.arange(2 * 3 * 2, dtype=float).reshape(2, 3, 2)
    path = feasibility.smooth(knots, 5)
    assert path.shape == (2, 5, 2)
    assert np.allclose(path[:, 0], knots[:, 0]) and np.allclose(path[:, 2], knots[:, 1])
    assert np.allclose(path[:, 4], knots[:, 2]) and np.allclose(path[:, 1], knots[:, :2].mean(1))


def test_the_search_never_loses_its_best_correction_and_starts_from_the_expert_alone(tmp_path):
    lines = []
    r = feasibility.search(str(KICK), start_s=0.5, seconds=0.2, after_s=0.1, population=6, iterations=3, elites=2,
                           knots=3, sigma=2.0, demos=str(tmp_path / "demo.pt"), log=lines.append)
    best = [h["best_m"] for h in r["history"]]
    assert len(best) == 3 == len(lines) and best == sorted(best, reverse=True)  # never worse
    assert r["best_m"] == best[-1] <= r["uncorrected_m"] and r["clip"] == "kick"
    assert r["start_s"] == pytest.approx(0.5) and r["saved"] == (r["best_m"] < 0.5)
    # Episode 0 of the first iteration is the expert alone: the same as an uncorrected rollout.
    from pdp.expert.controller import ExpertController
    from pdp.sim.reference import build_tables
    from pdp.sim.tracking import TrackingSim

    actor = ExpertController(KICK)
    sim = TrackingSim(build_tables(("kick",), 1.0 / 30.0, 10.0), 1,
                       config=feasibility.dataclasses.replace(actor.tracking, terminate_distance=np.inf), threads=1)
    alone = feasibility.episode_distances(actor, sim, 15, np.zeros((1, 6, 28)), 3)
    assert alone[0] == pytest.approx(r["uncorrected_m"])
    horizon, after = r["steps"]  # the best correction, replayed, is as close as the search says
    replay = feasibility.episode_distances(actor, sim, 15, feasibility.smooth(r["knots"][None], horizon), after)
    assert (horizon, after) == (6, 3) and replay[0] == pytest.approx(r["best_m"])
    # The saved start's demonstration: the observations of that episode and the corrected actions there.
    from pdp.expert.demos import load_demos

    assert r["saved"] and r["demo_steps"] == horizon
    demo = load_demos([str(tmp_path / "demo.pt")], sim.obs_size, 28)
    sim.reset(np.ones(1, dtype=bool), clip=np.zeros(1, dtype=int), start=np.full(1, 15))
    first = actor.residual(actor.features(sim.state_rows())) + feasibility.smooth(r["knots"][None], horizon)[0, 0]
    assert len(demo["obs"]) == horizon and np.allclose(demo["obs"][0].numpy(), sim.observe()[0], atol=1e-5)
    assert np.allclose(demo["actions"][0].numpy(), first, atol=1e-5)


def test_a_size_cost_prefers_the_smaller_of_the_saving_corrections():
    plain = feasibility.search(str(KICK), start_s=0.5, seconds=0.2, after_s=0.1, population=8, iterations=3,
                               elites=2, knots=3, sigma=0.5, log=lambda _: None)
    small = feasibility.search(str(KICK), start_s=0.5, seconds=0.2, after_s=0.1, population=8, iterations=3,
                               elites=2, knots=3, sigma=0.5, size_cost=10.0, log=lambda _: None)
    assert small["saved"] and small["history"][-1]["size"] < plain["history"][-1]["size"]


def test_a_start_outside_the_clip_is_one_clear_error():
    with pytest.raises(SystemExit, match="kick's episodes start between 0 and"):
        feasibility.search(str(KICK), start_s=99.0, iterations=1, population=2)
    with pytest.raises(SystemExit, match="not 'walk'"):
        feasibility.search(str(KICK), start_s=0.5, clip="walk", iterations=1, population=2)


def test_noisy_replays_add_the_corrected_actions_at_the_states_the_noise_led_to(tmp_path):
    import torch

    from pdp.expert.controller import ExpertController
    from pdp.expert.demos import load_demos

    r = feasibility.search(str(KICK), start_s=0.5, seconds=0.2, after_s=0.1, population=6, iterations=2, elites=2,
                           knots=3, sigma=0.3, demos=str(tmp_path / "demo.pt"), demo_noise=0.2, log=lambda _: None)
    saved = torch.load(tmp_path / "demo.pt", weights_only=True)["meta"]["episodes"]
    assert r["saved"] and 1 < saved <= 6 and r["demo_steps"] == 6 * saved
    actor = ExpertController(KICK)
    demo = load_demos([str(tmp_path / "demo.pt")], actor.model.obs_norm.mean.shape[0], 28)
    step = np.arange(len(demo["obs"])) // saved  # rows go step by step, the saved episodes within a step
    label = actor.model.act(demo["obs"]).detach().numpy() + feasibility.smooth(r["knots"][None], 6)[0, step]
    assert np.allclose(demo["actions"].numpy(), label, atol=1e-4)  # the clean corrected action at each state
    assert len(np.unique(demo["obs"][saved:2 * saved].numpy().round(5), axis=0)) == saved  # the noise moved them
