import numpy as np

from pdp.motion.deepmimic import DEFAULT_CLIPS
from pdp.motion.library import MotionLibrary, default_captions


def test_every_default_clip_has_five_captions():
    caps = default_captions()
    assert set(caps) == set(DEFAULT_CLIPS)
    for name, lines in caps.items():
        assert len(lines) >= 5 and len(set(lines)) == len(lines), name


def test_find_clips_for_a_caption():
    lib = MotionLibrary.default()
    assert {n for n, _ in lib.find("a person dances")} == {"dance_a", "dance_b"}
    assert lib.find("someone is running")[0][0] == "run"
    assert lib.find("a person walking forward")[0][0] == "walk"
    assert lib.find("do a backflip")[0][0] == "backflip"
    assert lib.find("qwerty") == []


def test_sample_is_uniform_over_time():
    lib = MotionLibrary.default()
    rng = np.random.default_rng(0)
    draws = [lib.sample(rng, names=["walk", "spin"]) for _ in range(2000)]
    for name, t in draws:
        assert 0.0 <= t <= lib.get(name).duration
    share = np.mean([n == "spin" for n, _ in draws])
    expected = lib.get("spin").duration / (lib.get("spin").duration + lib.get("walk").duration)
    assert abs(share - expected) < 0.04
