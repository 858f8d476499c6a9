"""MotionLibrary: the clips the pipeline trains on, with their captions."""

from __future__ import annotations

import functools
import json
import math
import re
from importlib import resources
from pathlib import Path

import numpy as np

from pdp.motion.clip import ClipError, MotionClip
from pdp.motion.deepmimic import DEFAULT_CLIPS, default_clip_path, load_deepmimic

_STOP = frozenset(
    "a an the person someone somebody they he she is are does do with and to of in on at his her "
    "their them then up from it its as while like one both".split()
)


def default_captions() -> dict[str, list[str]]:
    """The captions shipped with the package, per default clip."""
    text = resources.files("pdp.motion").joinpath("captions.json").read_text()
    return json.loads(text)


def _stem(word: str) -> str:
    for suffix in ("ing", "es", "ed", "s", "e"):
        if word.endswith(suffix) and len(word) - len(suffix) >= 3:
            word = word[: -len(suffix)]
            if suffix == "ing" and len(word) > 3 and word[-1] == word[-2]:
                word = word[:-1]  # running -> run
            break
    return word


def tokens(text: str) -> list[str]:
    """Content words of a caption, lower-cased and crudely stemmed."""
    return [_stem(w) for w in re.findall(r"[a-z]+", text.lower()) if w not in _STOP]


def _variant(clip: MotionClip, variant: str, name: str) -> MotionClip:
    if variant == "mirrored":
        return clip.mirrored()
    try:
        speed = float(variant[1:]) if variant.startswith("x") else np.nan
    except ValueError:
        speed = np.nan
    if not (speed > 0 and np.isfinite(speed)):
        raise ClipError(f"{name}: unknown clip variant {variant!r}; use NAME:mirrored or NAME:xSPEED (e.g. spin:x1.35)")
    return clip.played_at(speed)


class MotionLibrary:
    """Named clips with captions; finds clips for a caption and samples (clip, time)."""

    def __init__(self, clips: dict[str, MotionClip], captions: dict[str, list[str]] | None = None) -> None:
        self._clips = dict(clips)
        self._captions = {n: list((captions or {}).get(n, [])) for n in self._clips}

    @classmethod
    @functools.lru_cache(maxsize=1)
    def default(cls) -> MotionLibrary:
        """The 15 DeepMimic clips from ``pybullet_data`` with the shipped captions (cached)."""
        clips = {n: load_deepmimic(default_clip_path(n)) for n in DEFAULT_CLIPS}
        return cls(clips, default_captions())

    @classmethod
    def from_files(cls, paths: list[str | Path], captions: dict[str, list[str]] | None = None) -> MotionLibrary:
        from pdp.motion.io import load_any

        clips = [load_any(p) for p in paths]
        return cls({c.name: c for c in clips}, captions)

    # ----------------------------------------------------------------------------- lookup
    def names(self) -> list[str]:
        return list(self._clips)

    def __len__(self) -> int:
        return len(self._clips)

    def __contains__(self, name: str) -> bool:
        """A clip of the library or a valid variant of one (``walk:mirrored``, ``spin:x1.35``)."""
        try:
            self.get(name)
        except ClipError:
            return False
        return True

    def get(self, name: str) -> MotionClip:
        """The clip ``name``, or a variant of one: ``NAME:mirrored`` (left and right swapped, a
        held-out clip) or ``NAME:xSPEED`` (played SPEED times as fast, e.g. ``spin:x1.35``, whose
        airborne turn then falls at gravity's rate, as if the clip had been labelled slow)."""
        if name in self._clips:
            return self._clips[name]
        base, *variants = name.split(":")
        if base not in self._clips:
            raise ClipError(f"unknown clip {name!r}; the library has: {', '.join(self._clips)}")
        clip = self._clips[base]
        for v in variants:
            clip = _variant(clip, v, name)
        return clip

    def captions(self, name: str) -> list[str]:
        """The clip's captions; a variant has its clip's (a mirrored walk is still a walk)."""
        self.get(name)  # one clear error for an unknown clip or variant
        return list(self._captions[name if name in self._captions else name.split(":")[0]])

    def copy(self) -> MotionLibrary:
        """A library of the same clips that ``add`` can extend without changing this one."""
        return MotionLibrary(self._clips, self._captions)

    def add(self, clip: MotionClip, captions: list[str] | None = None) -> None:
        self._clips[clip.name] = clip
        self._captions[clip.name] = list(captions or [])

    # ----------------------------------------------------------------------------- search
    def find(self, text: str, k: int = 3) -> list[tuple[str, float]]:
        """Clips whose captions share the most (rare) words with ``text``: (name, score in
        [0, 1]) best first, at most ``k``, only clips that share a word."""
        query = set(tokens(text))
        if not query:
            return []
        docs = {n: [set(tokens(c)) for c in caps] for n, caps in self._captions.items()}
        vocab_df: dict[str, int] = {}
        for caps in docs.values():
            for word in set().union(*caps) if caps else ():
                vocab_df[word] = vocab_df.get(word, 0) + 1
        n_clips = max(1, len(docs))
        idf = {w: math.log(1 + n_clips / vocab_df.get(w, n_clips)) for w in query}
        total = sum(idf.values())
        scores = []
        for name, caps in docs.items():
            best = max((sum(idf[w] for w in query & c) for c in caps), default=0.0)
            if best > 0:
                scores.append((name, best / total))
        scores.sort(key=lambda s: -s[1])
        return scores[:k]

    # ----------------------------------------------------------------------------- sampling
    def sample(self, rng: np.random.Generator, *, names: list[str] | None = None) -> tuple[str, float]:
        """A (clip name, time) pair, uniform over the total duration of the chosen clips."""
        names = names or self.names()
        durations = np.array([self.get(n).duration for n in names])
        i = int(rng.choice(len(names), p=durations / durations.sum()))
        return names[i], float(rng.uniform(0.0, durations[i]))
