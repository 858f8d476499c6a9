"""The report's artifact cache: datasets, policies and evaluations, each keyed by a hash of
the settings that make it.

An artifact's settings are everything that decides what it holds: the config section that
produced it over its defaults, its own parameters (a table's strategy, noise, beta, ...), the
key of what it is made from (a policy names its dataset, an evaluation its policy) and the
content of the files it reads (an expert retrained under the same name is another expert).
``settings_key`` hashes them; the artifact lives at ``<work>/<kind>/<label>-<key><suffix>``
(the label, made of the settings too, is for the reader) with ``<label>-<key>.done`` beside
it, written once it is complete and holding the settings. So an artifact is reused exactly
when its settings are the same, and one whose settings changed is made again under another
key; an artifact without its ``.done`` is what a stopped report left, and its maker picks it up
(a policy resumes its checkpoint, a dataset is collected again).

Nothing is deleted: an artifact of settings no longer asked for stays in the work folder (and
is reused if they come back). A work folder of a report before this cache (names without a
key, such as ``data/push-noisy-clean-n0.1.zarr``) is not read: its artifacts are made again
under keyed names, and the old files can be deleted.
"""

from __future__ import annotations

import hashlib
import json
from collections.abc import Callable, Mapping
from pathlib import Path

KEY_CHARS = 12


def canonical(settings: Mapping) -> str:
    """The settings as one JSON text: the same settings give the same text."""
    return json.dumps(settings, sort_keys=True, separators=(",", ":"))


def settings_key(settings: Mapping) -> str:
    """A short hash of ``settings`` (JSON values), the artifact's key."""
    return hashlib.sha256(canonical(settings).encode()).hexdigest()[:KEY_CHARS]


def file_digest(path: str | Path) -> str:
    """A file's content, in short."""
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()[:16]


def label_of(path: Path) -> str:
    """The label of a cached artifact's path (its name without the key and suffix)."""
    return path.stem.rsplit("-", 1)[0]


class ArtifactCache:
    """Artifacts under ``root``, one folder per kind (data, policies, evals)."""

    def __init__(self, root: str | Path) -> None:
        self.root = Path(root)

    def path(self, kind: str, label: str, settings: Mapping, suffix: str) -> Path:
        """Where the artifact of ``settings`` lives, made or not."""
        folder = self.root / kind
        folder.mkdir(parents=True, exist_ok=True)
        return folder / f"{label}-{settings_key(settings)}{suffix}"

    def fetch(self, kind: str, label: str, settings: Mapping, suffix: str, make: Callable[[Path], None]) -> Path:
        """The artifact of ``settings``: reused when complete, else ``make(path)`` makes it
        there (finding what a stopped make left) and it is marked complete. A make that
        raises (a stopped training) leaves it incomplete, for the next fetch to continue."""
        path = self.path(kind, label, settings, suffix)
        done = path.with_suffix(".done")
        if path.exists() and done.exists() and json.loads(done.read_text()) == json.loads(canonical(settings)):
            return path
        done.unlink(missing_ok=True)
        make(path)
        done.write_text(json.dumps(settings, sort_keys=True, indent=1))
        return path

    def fetch_json(self, kind: str, label: str, settings: Mapping, compute: Callable[[], object]) -> object:
        """A JSON artifact (an evaluation's results): reused, or ``compute()`` and stored."""

        def make(path: Path) -> None:
            tmp = path.with_suffix(".tmp")
            tmp.write_text(json.dumps(compute(), indent=2))
            tmp.replace(path)

        return json.loads(self.fetch(kind, label, settings, ".json", make).read_text())
