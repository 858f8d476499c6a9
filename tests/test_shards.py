"""Collection in shards: the merge on its own, and the rollout workers as Ray tasks on a Ray
instance started on this machine (Ray no longer has a local mode)."""

from __future__ import annotations

import numpy as np
import pytest

from conftest import ROOT
from pdp.data.collect import CollectConfig, collect
from pdp.data.dataset import Dataset, DatasetError
from pdp.data.shards import collect_shard, merge, shard_config, shard_paths

EXPERT = str(ROOT / "checkpoints" / "experts" / "walk.pt")
CFG = CollectConfig(episodes=5, episode_seconds=0.5, num_envs=4, recovery_fraction=0.0)


def test_shards_split_the_episodes_with_their_own_seeds():
    parts = [shard_config(CFG, i, 2) for i in range(2)]
    assert [p.episodes for p in parts] == [3, 2] and parts[0].seed != parts[1].seed


def test_merge_appends_every_shard_in_order(tmp_path):
    paths = shard_paths(tmp_path / "d.zarr", 2)
    for i, p in enumerate(paths):
        collect_shard([EXPERT], p, CFG, i, 2)
    collect_shard([EXPERT], paths[0], CFG, 0, 2)  # a rerun adds nothing to a finished shard
    merged = merge(paths, tmp_path / "d.zarr")
    ds, a, b = Dataset(tmp_path / "d.zarr"), Dataset(paths[0]), Dataset(paths[1])
    assert merged["episodes"] == ds.num_episodes == a.num_episodes + b.num_episodes == 5
    assert ds.num_steps == a.num_steps + b.num_steps
    np.testing.assert_array_equal(ds.load(["action"])["action"],
                                  np.concatenate([a.load(["action"])["action"], b.load(["action"])["action"]]))
    assert ds.meta["shards"] == [str(p) for p in paths] and ds.meta["clips"] == ["walk"]
    other = tmp_path / "other.zarr"
    collect([EXPERT], other, CollectConfig(episodes=1, episode_seconds=0.5, num_envs=1, noise=0.3), progress=False)
    with pytest.raises(DatasetError, match="noise"):
        merge([paths[0], other], tmp_path / "mixed.zarr")
    with pytest.raises(DatasetError, match="exists"):
        merge(paths, tmp_path / "d.zarr")


def test_collection_runs_as_ray_tasks(tmp_path):
    pytest.importorskip("ray")
    from pdp.data.shards import collect_ray

    r = collect_ray([EXPERT], tmp_path / "d.zarr", CFG, shards=2, num_cpus=2)
    assert r["shards"] == 2 and r["episodes"] == 5 and len(r["rows_per_shard"]) == 2
    assert Dataset(tmp_path / "d.zarr").num_steps == r["rows"] == sum(r["rows_per_shard"])
