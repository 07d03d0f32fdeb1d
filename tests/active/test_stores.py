"""`active.stores`: the settings as registered objects, and what `build_stores` does with any of them."""

from __future__ import annotations

import json
from dataclasses import dataclass
from typing import ClassVar

import numpy as np
import pytest

from active.config import load_config
from active.stores import SETTINGS, PerfectSetting, PretrainedSetting, StorePart, build_stores
from frustum.store import open_store

from .conftest import make_store


@dataclass(frozen=True)
class HalvesSetting:
    """A user's setting: one hand-made store, its first half the pool, then a quarter each val and test,
    every fourth pool sample dropped at random (draws from the build's generator)."""

    extract_setting: ClassVar[str] = "perfect"
    unlabelled_pool: ClassVar[bool] = False
    calls: ClassVar[list[str]] = []

    def parts(self, build, rng):
        self.calls.append(str(build.stores_dir))
        src = open_store(make_store(build.stores_dir / "_src", 80, seed=4))
        pool = np.sort(rng.choice(40, size=30, replace=False))
        return {
            "pool": StorePart(src, pool, {"al_role": "pool"}),
            "val": StorePart(src, np.arange(40, 60), {"al_role": "val"}),
            "test": StorePart(src, np.arange(60, 80), {"al_role": "test"}),
        }


@pytest.fixture
def halves():
    SETTINGS.register("halves", HalvesSetting())
    HalvesSetting.calls.clear()
    yield
    SETTINGS.unregister("halves")


def test_the_two_settings_are_registered():
    assert isinstance(SETTINGS.get("perfect"), PerfectSetting)
    assert isinstance(SETTINGS.get("pretrained"), PretrainedSetting)
    assert not SETTINGS.get("perfect").unlabelled_pool and SETTINGS.get("pretrained").unlabelled_pool


def test_a_registered_setting_builds_the_stores_and_is_reused(tmp_path, halves):
    cfg = load_config("smoke")
    paths = build_stores(tmp_path / "stores", tmp_path, "halves", cfg, progress=False)
    pool, val, test = (open_store(paths[n]) for n in ("pool", "val", "test"))
    src = open_store(tmp_path / "stores" / "_src")
    # the pool: 30 of the first 40 samples, as the setting drew them from the build's seeded generator
    want = np.sort(np.random.default_rng(cfg.data.split_seed).choice(40, size=30, replace=False))
    assert np.array_equal(pool.labels, src.labels[want]) and np.array_equal(pool.maps, src.maps[want])
    assert len(val) == 20 and len(test) == 20 and np.array_equal(test.targets, src.targets[60:])
    assert [s.meta["al_role"] for s in (pool, val, test)] == ["pool", "val", "test"]
    assert json.loads((tmp_path / "stores" / "build.json").read_text())["setting"] == "halves"
    assert build_stores(tmp_path / "stores", tmp_path, "halves", cfg, progress=False) == paths
    assert len(HalvesSetting.calls) == 1  # the second build reused the stores
    with pytest.raises(ValueError, match="stores were built with another data_config"):
        build_stores(tmp_path / "stores", tmp_path, "halves", load_config("smoke", ["data.pool_max=7"]))


def test_a_setting_without_an_unlabelled_pool_refuses_a_pool_split(tmp_path, halves):
    cfg = load_config("smoke")
    for name in ("halves", "perfect"):
        with pytest.raises(ValueError, match=r"--pool-split needs --setting pretrained \(proposals"):
            build_stores(tmp_path / name, tmp_path, name, cfg, pool_split="pool", progress=False)
    with pytest.raises(ValueError, match="unknown setting 'imagined'; known: .*perfect, pretrained"):
        build_stores(tmp_path / "x", tmp_path, "imagined", cfg, progress=False)
    assert not HalvesSetting.calls
