"""The behaviour-cloning dataset on disk: a zarr group of per-step arrays and episode bounds.

Layout (one row per control step, all arrays the same length):
    qpos (35), qvel (34), body_pos (15, 3), body_quat (15, 4), body_vel (15, 3) and
    body_angvel (15, 3) (world, from MuJoCo's body velocities): the state
    ref_qpos (K, 35), ref_body_pos (K, 15, 3), ref_body_quat (K, 15, 4): the reference at the
    K look-ahead frames (1 .. K steps ahead)
    action (28): the recorded PD targets (rad); executed (28): the targets actually applied
    push_flag, phase, clip (index into meta["clips"])
and per episode: episode_ends (exclusive end row), episode_clip, episode_kind (0 tracking,
1 recovery from an offset root, 2 transition from another clip's pose), episode_expert (index into meta["experts"]).

An episode is committed by writing its rows first and its end last: a collection killed
midway leaves a dataset whose committed episodes all read back, and the next append
overwrites the partial rows. Metadata (format, version, strategy, noise, experts, clips and
captions, control rate, observation layout) lives in the group's attributes.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np

FORMAT = "pdp-dataset"
VERSION = 1
LOOKAHEAD = 4
STEP_FIELDS: dict[str, tuple[tuple[int, ...], str]] = {
    "qpos": ((35,), "float32"),
    "qvel": ((34,), "float32"),
    "body_pos": ((15, 3), "float32"),
    "body_quat": ((15, 4), "float32"),
    "body_vel": ((15, 3), "float32"),
    "body_angvel": ((15, 3), "float32"),
    "ref_qpos": ((LOOKAHEAD, 35), "float32"),
    "ref_body_pos": ((LOOKAHEAD, 15, 3), "float32"),
    "ref_body_quat": ((LOOKAHEAD, 15, 4), "float32"),
    "action": ((28,), "float32"),
    "executed": ((28,), "float32"),
    "push_flag": ((), "float32"),
    "phase": ((), "float32"),
    "clip": ((), "int16"),
}
EPISODE_FIELDS = {"episode_ends": "int64", "episode_clip": "int16", "episode_kind": "int8", "episode_expert": "int16"}
CHUNK_ROWS = 4096


def dataset_experts(meta: dict) -> list[str]:
    """Every expert whose actions label a dataset's rows: its first collection's, then those of
    each collection appended to it (``meta["appended"]``), each once, in that order."""
    out: list[str] = []
    for e in [*meta.get("experts", []), *(e for a in meta.get("appended", []) for e in a.get("experts", []))]:
        if e not in out:
            out.append(e)
    return out


class DatasetError(ValueError):
    """A dataset that cannot be used; the message names the path and what to do."""


def _zarr():
    try:
        import zarr
    except ImportError as e:  # pragma: no cover - a dependency of the package
        raise DatasetError("datasets need the 'zarr' package: pip install zarr") from e
    return zarr


@dataclasses.dataclass
class Episode:
    """One episode's rows (each field (T, ...)) and its labels."""

    steps: dict[str, np.ndarray]
    clip: int
    kind: int = 0
    expert: int = 0

    def __len__(self) -> int:
        return len(self.steps["action"])


class DatasetWriter:
    """Creates or appends to a dataset; ``add`` commits one episode at a time."""

    def __init__(self, path: str | Path, meta: dict | None = None) -> None:
        zarr = _zarr()
        self.path = Path(path)
        if self.path.exists():
            self.group = zarr.open_group(str(self.path), mode="a")
            old = dict(self.group.attrs.get("meta", {}))
            if old.get("format") != FORMAT:
                raise DatasetError(f"{self.path}: exists and is not a pdp dataset; choose another --out")
            if meta is not None:
                for key in ("strategy", "noise", "control_dt", "clips"):
                    if key not in meta or old.get(key) == meta[key]:
                        continue
                    if key == "clips" and set(meta[key]) <= set(old.get(key, ())):
                        continue  # some of the dataset's clips: their rows take the dataset's ids
                    raise DatasetError(f"{self.path}: holds {key}={old.get(key)!r}, this collection has "
                                       f"{meta[key]!r}; use a new --out")
                # what each later collection added, beside the first one's settings
                old["appended"] = [*old.get("appended", []),
                                   {k: meta[k] for k in ("clips", "experts", "config") if k in meta}]
                self.group.attrs["meta"] = old
            self.meta = old
        else:
            if meta is None:
                raise DatasetError(f"{self.path}: no such dataset")
            self.group = zarr.open_group(str(self.path), mode="w")
            for name, (shape, dtype) in STEP_FIELDS.items():
                self.group.create_array(name, shape=(0, *shape), chunks=(CHUNK_ROWS, *shape), dtype=dtype)
            for name, dtype in EPISODE_FIELDS.items():
                self.group.create_array(name, shape=(0,), chunks=(1024,), dtype=dtype)
            self.meta = {"format": FORMAT, "version": VERSION, "lookahead": LOOKAHEAD, **meta}
            self.group.attrs["meta"] = self.meta
        ends = self.group["episode_ends"]
        self.rows = int(ends[-1]) if ends.shape[0] else 0
        for name in EPISODE_FIELDS:  # labels of an episode killed before its commit
            if self.group[name].shape[0] > ends.shape[0]:
                self.group[name].resize((ends.shape[0],))

    @property
    def num_episodes(self) -> int:
        return int(self.group["episode_ends"].shape[0])

    def add(self, episode: Episode) -> None:
        self.add_block(episode.steps, [len(episode)], [episode.clip], [episode.kind], [episode.expert])

    def add_block(self, steps: dict[str, np.ndarray], lengths, clips, kinds, experts) -> None:
        """Append several episodes at once: ``steps`` their rows one after another (each field
        (sum(lengths), ...)), and per episode its length and labels. One write per field, so a
        merge or a filter of whole datasets takes seconds, not an episode-by-episode resize."""
        lengths = np.asarray(lengths, dtype=np.int64)
        keep = lengths > 0
        n = int(lengths.sum())
        if n == 0:
            return
        missing = set(STEP_FIELDS) - set(steps)
        if missing:
            raise DatasetError(f"episode misses fields {sorted(missing)}")
        for name, (shape, _) in STEP_FIELDS.items():
            value = np.asarray(steps[name])
            if value.shape != (n, *shape):
                raise DatasetError(f"episode field {name} has shape {value.shape}, expected {(n, *shape)}")
        for name, (shape, _) in STEP_FIELDS.items():
            arr = self.group[name]
            arr.resize((self.rows + n, *shape))  # drops any partial rows of a killed run
            arr[self.rows : self.rows + n] = np.asarray(steps[name])
        ends = self.rows + np.cumsum(lengths[keep])
        self.rows += n
        # The commit point: the episodes exist once their ends are written.
        for name, value in (("episode_clip", clips), ("episode_kind", kinds), ("episode_expert", experts),
                            ("episode_ends", ends)):
            picked = np.asarray(value)[keep] if name != "episode_ends" else value
            self.group[name].append(np.asarray(picked, dtype=EPISODE_FIELDS[name]))


class Dataset:
    """Read access to a dataset: committed episodes only."""

    def __init__(self, path: str | Path) -> None:
        zarr = _zarr()
        self.path = Path(path)
        if not self.path.exists():
            raise DatasetError(f"{self.path}: no such dataset")
        try:
            group = zarr.open_group(str(self.path), mode="r")
            self.meta = dict(group.attrs["meta"])
        except Exception as e:  # not zarr, or no metadata
            raise DatasetError(f"{self.path}: not a pdp dataset ({type(e).__name__}: {e})") from None
        if self.meta.get("format") != FORMAT:
            raise DatasetError(f"{self.path}: not a pdp dataset (format {self.meta.get('format')!r})")
        if self.meta.get("version", 0) > VERSION:
            raise DatasetError(f"{self.path}: written by a newer pdp (dataset format {self.meta['version']})")
        self.group = group
        ends = group["episode_ends"][:]
        # Episode labels are appended before the end, so they may run one ahead of it.
        self.episode_ends = ends.astype(np.int64)
        self.episode_starts = np.concatenate([[0], self.episode_ends[:-1]]).astype(np.int64)
        self.episode_clip = group["episode_clip"][: len(ends)]
        self.episode_kind = group["episode_kind"][: len(ends)]
        self.episode_expert = group["episode_expert"][: len(ends)]

    @property
    def num_episodes(self) -> int:
        return len(self.episode_ends)

    @property
    def num_steps(self) -> int:
        return int(self.episode_ends[-1]) if len(self.episode_ends) else 0

    def load(self, fields: list[str] | None = None, start: int = 0, stop: int | None = None) -> dict[str, np.ndarray]:
        """Committed rows ``start:stop`` (all by default) of the given fields (all step fields by
        default), in memory."""
        fields = fields or list(STEP_FIELDS)
        unknown = [f for f in fields if f not in STEP_FIELDS]
        if unknown:
            raise DatasetError(f"{self.path}: unknown fields {unknown}; it has {list(STEP_FIELDS)}")
        stop = self.num_steps if stop is None else min(stop, self.num_steps)
        return {f: self.group[f][start:stop] for f in fields}

    def copy_to(self, writer: DatasetWriter, episodes: np.ndarray | None = None, *, block: int = 512,
                transform=None) -> None:
        """Append the given episodes (default: all, in order) to ``writer``, ``block`` episodes a
        write; ``transform(steps, lengths)`` may change a block's rows in place first."""
        every = np.arange(self.num_episodes) if episodes is None else np.asarray(episodes, dtype=np.int64)
        for k in range(0, len(every), block):
            idx = every[k:k + block]
            rows = np.concatenate([np.arange(self.episode_starts[i], self.episode_ends[i]) for i in idx])
            lo, hi = int(rows.min()), int(rows.max()) + 1
            steps = {f: self.group[f][lo:hi][rows - lo] for f in STEP_FIELDS}
            lengths = self.episode_ends[idx] - self.episode_starts[idx]
            if transform is not None:
                transform(steps, lengths)
            writer.add_block(steps, lengths, self.episode_clip[idx], self.episode_kind[idx], self.episode_expert[idx])

    def episode(self, i: int, fields: list[str] | None = None) -> dict[str, np.ndarray]:
        lo, hi = int(self.episode_starts[i]), int(self.episode_ends[i])
        return {f: self.group[f][lo:hi] for f in (fields or list(STEP_FIELDS))}
