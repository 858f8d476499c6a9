"""Every shipped checkpoint's card is what `pdp card` writes from the file alone, and names no
path of the machine that trained it."""

import json
import re

import pytest

from conftest import ROOT

from pdp.checkpoint import lineage_of, read_checkpoint
from pdp.cli import main

SHIPPED = sorted((ROOT / "checkpoints").rglob("*.pt"))
MACHINE_PATH = re.compile(r"/tmp/|/work/|/root/|/home/")


@pytest.mark.parametrize("expert", SHIPPED, ids=lambda p: p.stem)
def test_the_shipped_card_regenerates_from_the_file(expert, tmp_path):
    """Experts and policies alike (``expert`` is any shipped checkpoint)."""
    assert main(["card", str(expert.relative_to(ROOT)), "--out", str(tmp_path)]) == 0
    md, js = (tmp_path / f"{expert.stem}.md").read_text(), (tmp_path / f"{expert.stem}.json").read_text()
    assert md == expert.with_suffix(".md").read_text()
    assert json.loads(js) == json.loads(expert.with_suffix(".json").read_text())
    assert not MACHINE_PATH.search(md) and not MACHINE_PATH.search(js)
    lineage = lineage_of(read_checkpoint(expert))  # each row with the command and seed that give it
    shipped_as = expert.relative_to(ROOT).as_posix()
    for e in lineage["evaluation"]["runs"]:
        assert e["command"].startswith((f"pdp eval-expert {shipped_as} ", f"pdp eval --checkpoint {shipped_as} "))
        assert f"--seed {e['seed']}" in e["command"] and f"`{e['command']}`" in md


def test_a_file_without_an_evaluation_gets_one_clear_error(tmp_path, capsys):
    import torch

    ck = read_checkpoint(SHIPPED[0])
    ck.pop("lineage")
    torch.save(ck, tmp_path / "bare.pt")
    assert main(["card", str(tmp_path / "bare.pt")]) == 2
    assert "carries no evaluation" in capsys.readouterr().err


def test_a_policy_card_names_each_evaluation_with_the_command_that_gives_it():
    from pdp.eval.cards import chain_section, policy_evaluation

    kick = {"clip": "kick", "stretches": 2, "successes": 1, "falls": 1, "judged": {"kick": 1}}
    crawl = {"clip": "crawl", "stretches": 0, "successes": 0, "falls": 0, "judged": {}}
    chain = {"no_fall_rate": 0.5, "success_rate": 0.4, "chain": 5, "episodes": 30, "seed": 21,
             "prompt_seconds": [4.0, 8.0], "prompts": {"a person kicks": kick, "a person crawls": crawl},
             "transitions": {"walk -> kick": 2, "start -> walk": 2}, "falls_per_transition": {"walk -> kick": 1}}
    e = policy_evaluation("checkpoints/text.pt", chain)
    assert e["name"] == "chain" and e["command"] == (
        "pdp eval --checkpoint checkpoints/text.pt --task text --chain 5 --episodes 30 --seed 21 "
        "--prompt-seconds 4 8 --prompts configs/prompts_text.txt")
    # a result that names its prompts file gets that file in its command
    assert policy_evaluation("checkpoints/text.pt", {**chain, "prompts_file": "my.txt"})["command"].endswith(
        "--prompts my.txt")
    # a guided result's command samples with its scale; the plain scale adds nothing
    assert policy_evaluation("checkpoints/text.pt", {**chain, "guidance": 2.0})["command"].endswith(
        "--prompts configs/prompts_text.txt --guidance 2")
    assert policy_evaluation("checkpoints/text.pt", {**chain, "guidance": 1.0})["command"] == e["command"]
    md = chain_section(e["command"], chain)
    assert "no fall in 50.0 % of the chains" in md and "| a person kicks | kick | 1 of 2 | 1 | kick 1 |" in md
    assert "crawls" not in md and "walk -> kick 1 of 2" in md  # a prompt no chain reached has no row
    track = {"references": ["walk:x0.8", "spin:x1.25"], "episodes": 20, "seconds": 10, "seed": 5}
    e = policy_evaluation("checkpoints/track.pt", track)
    assert e["name"] == "walk:x0.8 spin:x1.25"
    assert e["command"] == ("pdp eval --checkpoint checkpoints/track.pt --task track --episodes 20 --seconds 10 "
                            "--seed 5 --clips walk:x0.8 spin:x1.25")
    assert policy_evaluation("checkpoints/push.pt", {"pushes": "id", "episodes": 96, "seed": 1})["name"] == "id"
