"""Collection past one machine: the same rollout workers as ``pdp collect``, one shard each,
run as Ray tasks (on a cluster, or a Ray instance started on this machine), then merged into
one dataset.

Each shard is an ordinary dataset written by ``collect`` with its share of the episodes and a
seed of its own, so a shard is readable (and resumable) on its own; ``merge`` appends the
shards' episodes, in shard order, to a new dataset whose metadata lists the shards. On a
cluster the shard folder must be on storage every node sees (NFS, a mounted bucket).
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np

from pdp.data.collect import CollectConfig, collect
from pdp.data.dataset import Dataset, DatasetError, DatasetWriter

SHARD_SEED_STRIDE = 100_003  # seeds of different shards never meet


def shard_config(cfg: CollectConfig, shard: int, shards: int) -> CollectConfig:
    """Shard ``shard`` of ``shards``: its share of the episodes and its own seed."""
    share = np.array_split(np.arange(cfg.episodes), shards)[shard]
    return dataclasses.replace(cfg, episodes=max(1, len(share)), seed=cfg.seed + SHARD_SEED_STRIDE * shard)


def shard_paths(out: str | Path, shards: int) -> list[Path]:
    out = Path(out)
    return [out.parent / f"{out.name}.shards" / f"shard-{i:03d}.zarr" for i in range(shards)]


def collect_shard(experts: list[str], out: str | Path, cfg: CollectConfig, shard: int, shards: int) -> dict:
    """The worker body: collect one shard (the same code as a local ``pdp collect``); a shard a
    killed run left behind keeps its finished episodes and gets only the missing ones."""
    c = shard_config(cfg, shard, shards)
    have = Dataset(out).num_episodes if Path(out).exists() else 0
    if have >= c.episodes:
        ds = Dataset(out)
        return {"shard": shard, "path": str(out), "episodes": have, "rows": ds.num_steps, "rows_added": 0}
    return {"shard": shard, "path": str(out),
            **collect(experts, out, dataclasses.replace(c, episodes=c.episodes - have), progress=False)}


def merge(shards: list[str | Path], out: str | Path) -> dict:
    """Append every episode of ``shards`` (in order) to a new dataset at ``out``."""
    out = Path(out)
    if out.exists():
        raise DatasetError(f"{out}: exists; merge writes a new dataset (remove it or pick another --out)")
    parts = [Dataset(p) for p in shards]
    first = parts[0].meta
    for p in parts[1:]:
        for key in ("strategy", "noise", "control_dt", "clips", "experts"):
            if p.meta.get(key) != first.get(key):
                raise DatasetError(f"{p.path}: {key}={p.meta.get(key)!r} differs from {parts[0].path}'s "
                                   f"{first.get(key)!r}; shards of one dataset share it")
    meta = {k: v for k, v in first.items() if k not in ("format", "version", "lookahead")}
    meta["shards"] = [str(p.path) for p in parts]
    meta["config"] = {**first.get("config", {}), "episodes": sum(p.num_episodes for p in parts)}
    writer = DatasetWriter(out, meta)
    for p in parts:
        p.copy_to(writer)
    return {"episodes": writer.num_episodes, "rows": writer.rows, "shards": len(parts)}


def collect_ray(experts: list[str], out: str | Path, cfg: CollectConfig, *, shards: int,
                address: str | None = None, num_cpus: int | None = None) -> dict:
    """Collect ``shards`` shards as Ray tasks (one CPU each) and merge them into ``out``.

    ``address``: a running cluster ("auto", or "ray://host:10001"); None starts Ray on this
    machine with ``num_cpus`` workers."""
    try:
        import ray
    except ImportError:
        raise DatasetError("collection on Ray needs the ray extra: pip install -e '.[ray]'") from None
    started = not ray.is_initialized()
    if started:
        ray.init(address=address, num_cpus=num_cpus if address is None else None, include_dashboard=False,
                 log_to_driver=False, configure_logging=False)
    try:
        task = ray.remote(num_cpus=1)(collect_shard)
        paths = shard_paths(out, shards)
        for p in paths:
            p.parent.mkdir(parents=True, exist_ok=True)
        results = ray.get([task.remote([str(e) for e in experts], str(p), cfg, i, shards)
                           for i, p in enumerate(paths)])
    finally:
        if started:
            ray.shutdown()
    merged = merge([r["path"] for r in results], out)
    return {**merged, "rows_per_shard": [r["rows"] for r in results]}
