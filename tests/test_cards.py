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
