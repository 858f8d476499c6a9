import importlib.util
import sys
from pathlib import Path

import numpy as np
import pytest

from pdp.data.dataset import STEP_FIELDS, Dataset, DatasetWriter, Episode
from pdp.motion.library import MotionLibrary

ROOT = Path(__file__).resolve().parents[1]
_spec = importlib.util.spec_from_file_location("recaption", ROOT / "scripts" / "recaption.py")
recaption = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(recaption)


def test_a_dataset_takes_the_librarys_captions_and_keeps_its_rows(tmp_path, monkeypatch, capsys):
    path = tmp_path / "d.zarr"
    meta = {"strategy": "noisy-clean", "noise": 0.1, "control_dt": 1 / 30, "clips": ["walk", "dance_b", "mine"],
            "captions": {"walk": ["a person walks"], "dance_b": ["old words"], "mine": ["my own clip"]}}
    steps = {k: np.full((4, *shape), 2.0, dtype=dtype) for k, (shape, dtype) in STEP_FIELDS.items()}
    DatasetWriter(path, meta).add(Episode(steps, clip=1))
    monkeypatch.setattr(sys, "argv", ["recaption.py", str(path)])
    assert recaption.main() == 0
    ds, lib = Dataset(path), MotionLibrary.default()
    assert ds.meta["captions"]["walk"] == lib.captions("walk") and ds.meta["captions"]["dance_b"] == lib.captions("dance_b")
    assert ds.meta["captions"]["mine"] == ["my own clip"]  # a clip the library does not know keeps its own
    assert ds.num_steps == 4 and np.all(ds.episode(0)["action"] == 2.0) and ds.meta["strategy"] == "noisy-clean"
    assert "old words" in capsys.readouterr().out
    assert recaption.main() == 0 and "already" in capsys.readouterr().out  # a second run changes nothing


def test_a_folder_that_is_no_dataset_gets_one_clear_error(tmp_path, monkeypatch):
    monkeypatch.setattr(sys, "argv", ["recaption.py", str(tmp_path)])
    with pytest.raises(SystemExit, match=f"recaption: error: {tmp_path}: not a pdp dataset"):
        recaption.main()
