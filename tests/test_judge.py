import numpy as np
import pytest

from pdp.eval.judge import Judge, judge_library
from pdp.motion.library import MotionLibrary


@pytest.fixture(scope="module")
def judge():
    return Judge.from_library()


def test_the_judge_recognises_the_reference_clips(judge):
    r = judge_library(judge)
    assert r["accuracy"] >= 0.95
    conf = np.array(r["confusion"])
    assert conf.shape == (15, 15) and conf.sum() == 15


def test_the_judge_tolerates_time_warps(judge):
    # Played 0.8x and 1.25x as fast from random phases: measured 28 of 30 right (backflip and
    # roll were taken for jump once each).
    assert judge_library(judge, speeds=(0.8, 1.25))["accuracy"] >= 0.85


HELD_OUT = {  # captions written for this test, not in the library's captions
    "a man jogs": "run", "someone is dancing": "dance_a", "a person crawls like a baby": "crawl",
    "a person stands up from lying face down": "getup_facedown", "a person kicks forward": "kick",
    "a boxer punches": "punch", "someone turns around in a circle": "spin", "a person leaps forward": "jump",
    "a person does a back flip": "backflip", "a gymnast does a cartwheel": "cartwheel",
    "a person walks": "walk", "someone rolls forward on the floor": "roll",
}


def test_held_out_prompts_find_their_clip():
    lib = MotionLibrary.default()
    hits = 0
    for prompt, clip in HELD_OUT.items():
        found = [n for n, _ in lib.find(prompt, k=2)]
        hits += clip in found or (clip.startswith("dance") and any(f.startswith("dance") for f in found))
    assert hits / len(HELD_OUT) >= 0.8, hits
