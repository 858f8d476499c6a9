import json
import subprocess
import sys
from pathlib import Path

from pdp.cli import main
from pdp.sim.reference import build_tables

ROOT = Path(__file__).resolve().parents[1]


def _ship(run: Path, dest: Path, *extra: str) -> subprocess.CompletedProcess:
    cmd = [sys.executable, str(ROOT / "scripts" / "ship_expert.py"), str(run), "kick", "--episodes", "2",
           "--min-success", "0", "--dest", str(dest), *extra]
    return subprocess.run(cmd, check=False, capture_output=True, text=True, timeout=300)


def test_ship_expert_writes_a_card_and_never_replaces_a_better_shipped_expert(tmp_path):
    run, dest = tmp_path / "run", tmp_path / "experts"
    assert main(["train-expert", "--clips", "kick", "--out", str(run), "--samples", "32", "--envs", "4",
                 "--steps", "8", "--threads", "1", "--checkpoint-every", "1e9", "--reward", "body=0.1",
                 "--reward", "pose=0.4", "--quiet"]) == 0
    wip = tmp_path / "wip"  # an expert in training that an earlier session left: shipping supersedes it
    wip.mkdir()
    (wip / "kick.pt").write_bytes(b"")
    (wip / "kick.md").write_text("# in training")
    first = _ship(run, dest, "--every-start")
    assert not (wip / "kick.pt").exists() and not (wip / "kick.md").exists() and "removed" in first.stdout
    assert first.returncode == 0, first.stderr
    assert (dest / "kick.pt").exists() and "| clean |" in (dest / "kick.md").read_text()
    assert f"`pdp eval-expert {(dest / 'kick.pt').resolve()} --episodes 2`" in (dest / "kick.md").read_text()
    assert "heading frame; rewards changed from the defaults: pose 0.4, body 0.1" in (dest / "kick.md").read_text()
    shipped = json.loads((dest / "kick.json").read_text())
    starts = build_tables(("kick",), 1.0 / 30.0, 10.0)[0].num_starts
    every = shipped["clean, every start frame"]
    assert every["episodes"] == starts and every["every_start"]
    assert "| clean, every start frame |" in (dest / "kick.md").read_text()
    assert f"the every-start row: `--every-start`, one episode from each of the {starts} start frames" in (
        dest / "kick.md").read_text()
    lost = len(shipped["clean"]["failure_clip_times_s"].get("kick", []))
    assert lost == round(2 * (1 - shipped["clean"]["success_rate"]))
    if lost:  # a 32-sample expert loses the kick: the card says where
        assert f"lost the reference (clip time): clean: kick {lost} (" in (dest / "kick.md").read_text()
    # The expert shipped before was better (clean plus noisy success): this one's card stays in the run folder.
    record = json.loads((dest / "kick.json").read_text())
    record["clean"]["success_rate"], record["noise 0.1"]["success_rate"] = 1.5, 0.5
    (dest / "kick.json").write_text(json.dumps(record))
    kept = _ship(run, dest)
    assert kept.returncode == 0 and "does not beat the shipped expert's 200 %" in kept.stdout
    assert json.loads((dest / "kick.json").read_text())["clean"]["success_rate"] == 1.5
    assert f"`pdp eval-expert {(run / 'expert.pt').resolve()} --episodes 2`" in (run / "kick.md").read_text()
    replaced = _ship(run, dest, "--replace")
    assert replaced.returncode == 0 and json.loads((dest / "kick.json").read_text())["clean"]["success_rate"] <= 1.0


def test_the_card_names_the_focus_its_lead_the_blended_starts_and_the_demonstrations():
    from pdp.eval import cards as ship
    assert ship.focus_text({"focus_fraction": 0.0}) == ""
    assert ship.focus_text({"focus_fraction": 0.5, "focus_lead_s": 1.0}) == (
        "; 50 % of the training episodes started up to 1.0 s before recent failures")
    assert ship.focus_text({"focus_fraction": 0.5, "focus_lead_s": 0.0, "focus_on": "start", "blend_starts": 0.8}) == (
        "; 50 % of the training episodes started at the starts of recent failed episodes, 80 % of those between "
        "the reference's state and one the expert reached there")
    assert ship.demo_text({"demos": [], "ppo": {"demo_coef": 0.0}}) == ""
    demos = {"demos": ["runs/demos/jump_0.80.pt", "runs/demos/jump_1.30.pt"], "ppo": {"demo_coef": 1.0}}
    assert ship.demo_text(demos) == (
        "; behaviour cloning (weight 1) of the demonstrations in jump_0.80, jump_1.30 (`--demos`: corrected "
        "episodes from starts it failed, scripts/start_feasibility.py --demos, or a student's DAgger set, pdp "
        "distill --demos-out)")


def test_a_universal_card_holds_every_clip_and_the_stitched_sequences_with_their_commands(tmp_path):
    run, dest = tmp_path / "run", tmp_path / "wip"
    assert main(["train-expert", "--clips", "walk", "kick", "--out", str(run), "--samples", "32", "--envs", "4",
                 "--steps", "8", "--threads", "1", "--checkpoint-every", "1e9", "--no-phase", "--quiet"]) == 0
    cmd = [sys.executable, str(ROOT / "scripts" / "ship_expert.py"), str(run), "universal", "--episodes", "2",
           "--min-success", "0", "--dest", str(dest), "--per-clip", "--stitched", "3", "--stitched-seconds", "4"]
    r = subprocess.run(cmd, check=False, capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr
    card, shipped = (dest / "universal.md").read_text(), json.loads((dest / "universal.json").read_text())
    for clip in ("walk", "kick"):
        assert f"| {clip}: clean |" in card and f"| {clip}: noise 0.1 |" in card
        assert shipped[f"{clip}: clean"]["clips"] == [clip] and shipped[f"{clip}: clean"]["episodes"] == 2
        assert f"--episodes 2 --clips {clip} --seed 0`" in card
    seq = shipped["stitched 3 x 4 s, noise 0.1"]
    assert seq["stitched"] == 3 and seq["seed"] == 7 and seq["episodes"] == 3
    assert f"--stitched 3 --seconds 4 --action-noise 0.1 --seed 7`" in card
    assert "Where the stitched sequences failed (transition: failures of the episodes that got there): stitched 3 x 4 s" in card
    # The card regenerates from the file alone, byte for byte.
    before = card
    assert main(["card", str(dest / "universal.pt")]) == 0
    assert (dest / "universal.md").read_text() == before


def test_a_card_can_evaluate_clips_the_run_did_not_train_on(tmp_path):
    """A run that fine-tunes a universal expert on some of its clips (its distillation term keeping
    the others) ships with the evaluation of all of them, and its commands name them."""
    run, dest = tmp_path / "run", tmp_path / "wip"
    assert main(["train-expert", "--clips", "walk", "--out", str(run), "--samples", "32", "--envs", "4",
                 "--steps", "8", "--threads", "1", "--checkpoint-every", "1e9", "--no-phase", "--quiet"]) == 0
    cmd = [sys.executable, str(ROOT / "scripts" / "ship_expert.py"), str(run), "universal", "--episodes", "2",
           "--min-success", "0", "--dest", str(dest), "--clips", "walk", "punch", "--stitched", "2",
           "--stitched-seconds", "4"]
    r = subprocess.run(cmd, check=False, capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr
    card, shipped = (dest / "universal.md").read_text(), json.loads((dest / "universal.json").read_text())
    assert shipped["clean"]["clips"] == ["walk", "punch"] and "--episodes 2 --clips walk punch --seed 0`" in card
    seq = shipped["stitched 2 x 4 s, noise 0.1"]
    assert set(seq["clips"]) == {"walk", "punch"} and "--action-noise 0.1 --clips walk punch --seed 7`" in card
    assert "- Clips: walk;" in card  # what it trained on


def test_a_shipped_push_expert_carries_its_landings(tmp_path):
    import torch

    run, dest = tmp_path / "run", tmp_path / "experts"
    assert main(["train-expert", "--clips", "walk", "--push", "--out", str(run), "--samples", "32", "--envs", "4",
                 "--steps", "8", "--threads", "1", "--checkpoint-every", "1e9", "--quiet"]) == 0
    cmd = [sys.executable, str(ROOT / "scripts" / "ship_expert.py"), str(run), "push", "--episodes", "2",
           "--min-success", "0", "--dest", str(dest)]
    r = subprocess.run(cmd, check=False, capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    contacts = torch.load(dest / "push.pt", weights_only=True)["contacts"]
    assert len(contacts["conditions"]) == 8 and contacts["source"] == str(dest / "push.pt")


def test_the_card_names_the_pelvis_anchors():
    from pdp.eval.cards import anchor_text

    assert anchor_text({"entry_anchor_s": 0.0, "bridge_anchor_s": None}) == ""
    assert anchor_text({"entry_anchor_s": 1.0}) == "; the reference's pelvis follows the character's for 1 s after an entry"
    assert anchor_text({"bridge_anchor_s": 0.5}) == (
        "; the reference's pelvis follows the character's through each bridge and 0.5 s after it")
