"""The sample stores of the paper's two settings, built once per run folder (paper Sec. IV-A, IV-C).

- ``perfect``: ground-truth boxes of every frame as proposals (the five paper classes); the samples are
  split at random into pool / val / test by ``data.perfect_split`` (the paper's 31500 / 3000 / 6000).
- ``pretrained``: the image detector's proposals. The ``train_split`` frames give the pool (mining: IoU >
  0.5 positive, < 0.2 Background, the band between left out); a ``pretrained_val_fraction`` of those frames
  is held out as the validation store (early stopping); the ``test_split`` frames give the test store where
  every IoU < 0.5, the 0.2-0.5 band included, is Background. Test and val use the pool's normalisers.
- ``pretrained`` with a ``pool_split`` (a person labels, `build_stores`): the pool comes from that split's
  frames, which need no label_2: every proposal at the operating point is a pool sample of unknown label
  (role ``unlabelled``, no mining). The labelled ``train_split`` frames give the validation store (and the
  normalisers), ``test_split`` the test store, as above.

``RUN/stores/{pool,val,test}/`` with ``RUN/stores/build.json`` (the recipe they were built with), and
``RUN/recall.json`` (the proposal stage's recall, Table II).
"""

from __future__ import annotations

import dataclasses
import json
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any, ClassVar, Protocol

import numpy as np

from active.config import ActiveConfig
from core.io import json_types, write_json
from core.ledger_schema import with_added_keys
from core.registry import Registry

if TYPE_CHECKING:
    from frustum.config import ExtractConfig
    from frustum.store import SampleStore

STORE_NAMES = ("pool", "val", "test")


def _subset_store(src: SampleStore, idx: np.ndarray, out: Path, extra_meta: dict[str, Any]) -> None:
    from frustum.store import gather_points, write_store

    idx = np.sort(np.asarray(idx, dtype=np.int64))
    meta = {**src.meta, **extra_meta}
    maps = np.asarray(src.maps[idx]) if len(idx) else np.zeros((0, 2, src.size, src.size), np.float16)
    pts = gather_points(src.points, src.point_offsets, idx) if src.has_points else (None, None)
    write_store(
        out,
        maps,
        src.targets[idx],
        src.labels[idx],
        src.table[idx],
        meta,
        overwrite=True,
        points=pts[0],
        point_offsets=pts[1],
    )


def _cap(idx: np.ndarray, cap: int, rng: np.random.Generator) -> np.ndarray:
    return np.sort(rng.choice(idx, size=cap, replace=False)) if 0 < cap < len(idx) else np.sort(idx)


@dataclass(frozen=True)
class StorePart:
    """One of a run's stores as a setting draws it: the rows ``indices`` of the store ``source``, and what
    the subset's meta.json adds to the source's (its split and role)."""

    source: SampleStore
    indices: np.ndarray
    meta: dict[str, Any]


@dataclass(frozen=True)
class StoreBuild:
    """What a setting builds its stores from: the dataset, the folder its stores and intermediate stores
    go to, the run's config (``cfg.extract`` with the setting already set as ``extract``), and how
    (extraction processes, progress bars, a person's pool split, the pool's frustum points)."""

    data: Path
    stores_dir: Path
    cfg: ActiveConfig
    extract: ExtractConfig
    workers: int = 1
    progress: bool = True
    pool_split: str | None = None
    keep_points: bool = False

    def extracted(
        self,
        name: str,
        source: str,
        split: str,
        role: str | None = None,
        normalisers_from: Path | None = None,
        keep_points: bool = False,
    ) -> SampleStore:
        """``stores_dir/name``: the frustum samples of the proposals of ``source`` on the frames of
        ``split`` (`frustum.pipeline.extract_store`, capped at ``data.max_frames``), extracted unless a
        previous build left it whole. role: the store's role (None: the extract config's);
        normalisers_from: a store whose normalisers it uses; keep_points: it keeps the frustum points."""
        from frustum.pipeline import extract_store
        from frustum.store import open_store

        path = self.stores_dir / name
        if not (path / "meta.json").is_file():
            extract_store(
                self.data,
                path,
                self.extract if role is None else dataclasses.replace(self.extract, role=role),
                source,
                split=split,
                workers=self.workers,
                normalisers_from=normalisers_from,
                limit=self.cfg.data.max_frames or None,
                overwrite=True,
                progress=self.progress,
                keep_points=keep_points,
            )
        return open_store(path)


class Setting(Protocol):
    """One of the paper's two settings: where a run's pool, val and test samples come from."""

    @property
    def extract_setting(self) -> str:
        """How its frustum samples are labelled (`frustum.config.ExtractConfig.setting`): ``perfect``
        (ground-truth boxes) or ``pretrained`` (detector boxes mined by IoU)."""
        ...

    @property
    def unlabelled_pool(self) -> bool:
        """Whether its pool may come from frames without labels (``pool_split``: a person labels it)."""
        ...

    def parts(self, build: StoreBuild, rng: np.random.Generator) -> dict[str, StorePart]:
        """The pool, val and test stores (`STORE_NAMES`) as subsets of stores it extracts; the random
        choices are drawn from ``rng`` (seeded by ``data.split_seed``), in a fixed order."""
        ...


#: the settings by name (``frustal active --setting``)
SETTINGS: Registry[Setting] = Registry("setting")


@dataclass(frozen=True)
class PerfectSetting:
    """The first setting: every labelled object's ground-truth box is a proposal (the five paper classes);
    the samples are split at random into pool / val / test by ``data.perfect_split``, each capped at
    ``data.pool_max`` / ``val_max`` / ``test_max``."""

    extract_setting: ClassVar[str] = "perfect"
    unlabelled_pool: ClassVar[bool] = False

    def parts(self, build: StoreBuild, rng: np.random.Generator) -> dict[str, StorePart]:
        dc = build.cfg.data
        src = build.extracted("_all", "gt", "all", keep_points=build.keep_points)
        n = len(src)
        perm = rng.permutation(n)
        f_pool, f_val, f_test = dc.perfect_split
        tot = f_pool + f_val + f_test
        n_val, n_test = round(n * f_val / tot), round(n * f_test / tot)
        split = {"val": perm[:n_val], "test": perm[n_val : n_val + n_test], "pool": perm[n_val + n_test :]}
        caps = {"pool": dc.pool_max, "val": dc.val_max, "test": dc.test_max}
        return {
            name: StorePart(
                src, _cap(split[name], caps[name], rng), {"split": f"perfect:{name}", "al_role": name}
            )
            for name in STORE_NAMES
        }


@dataclass(frozen=True)
class PretrainedSetting:
    """The second setting: the image detector's proposals (``data.pretrained_source``) at or above
    ``data.pretrained_min_score``. The ``train_split`` frames give the pool, but for a
    ``pretrained_val_fraction`` of them that validate; ``test_split`` the test store, with the pool's
    normalisers. With a ``pool_split`` the pool is every proposal on that split's unlabelled frames and
    every labelled train frame validates (module doc)."""

    extract_setting: ClassVar[str] = "pretrained"
    unlabelled_pool: ClassVar[bool] = True

    def parts(self, build: StoreBuild, rng: np.random.Generator) -> dict[str, StorePart]:
        dc, spec, pool_split = build.cfg.data, build.cfg.data.pretrained_source, build.pool_split
        trainp = build.stores_dir / "_train"
        keep_train_points = build.keep_points and pool_split is None
        tr = build.extracted("_train", spec, dc.train_split, role="pool", keep_points=keep_train_points)
        te = build.extracted("_test", spec, dc.test_split, role="test", normalisers_from=trainp)
        un = None
        if pool_split is not None:
            un = build.extracted(
                "_unlabelled",
                spec,
                pool_split,
                "unlabelled",
                normalisers_from=trainp,
                keep_points=build.keep_points,
            )
        # the operating point: the detector's proposals at or above pretrained_min_score (all at 0)
        in_tr = tr.table["score"] >= dc.pretrained_min_score
        in_te = te.table["score"] >= dc.pretrained_min_score
        frames = np.unique(tr.table["frame_id"][in_tr])
        val_frames = (
            rng.choice(frames, size=max(1, round(len(frames) * dc.pretrained_val_fraction)), replace=False)
            if len(frames) > 1
            else frames[:0]
        )
        is_val = np.isin(tr.table["frame_id"], val_frames)
        pool_idx = _cap(np.flatnonzero(~is_val & in_tr), dc.pool_max, rng)
        val_idx = _cap(np.flatnonzero(is_val & in_tr), dc.val_max, rng)
        test_idx = _cap(np.flatnonzero(in_te), dc.test_max, rng)
        pool = StorePart(tr, pool_idx, {"al_role": "pool"})
        if un is not None:  # every labelled train frame validates; the pool is unlabelled
            pool_idx = _cap(np.flatnonzero(un.table["score"] >= dc.pretrained_min_score), dc.pool_max, rng)
            val_idx = _cap(np.flatnonzero(in_tr), dc.val_max, rng)
            pool = StorePart(un, pool_idx, {"al_role": "pool"})
        return {
            "pool": pool,
            "val": StorePart(tr, val_idx, {"al_role": "val"}),
            "test": StorePart(te, test_idx, {"al_role": "test"}),
        }


SETTINGS.register("perfect", PerfectSetting())
SETTINGS.register("pretrained", PretrainedSetting())


def build_stores(
    stores_dir: str | Path,
    data: str | Path,
    setting: str,
    cfg: ActiveConfig,
    workers: int = 1,
    progress: bool = True,
    pool_split: str | None = None,
    keep_points: bool = False,
) -> dict[str, Path]:
    """Build (or reuse) the pool, val and test stores of ``setting`` (`SETTINGS`) under ``stores_dir``.

    pool_split: the second setting's pool from this split's unlabelled frames (module doc); keep_points:
    the pool keeps its frustum points (a person labels it). Reuse requires the same data, setting and
    store-relevant config (``RUN/stores/build.json``); a different one is a ValueError (use another
    folder). Returns {name: path}.
    """
    from frustum.store import open_store

    chosen = SETTINGS.get(setting)
    stores_dir = Path(stores_dir)
    extract = dataclasses.replace(cfg.extract, setting=chosen.extract_setting)
    recipe = {
        "data": str(Path(data).resolve()),
        "setting": setting,
        "data_config": dataclasses.asdict(cfg.data),
        "extract": dataclasses.asdict(extract),
    }
    if pool_split is not None:  # only where set: the recipes of the other runs stay as they were
        if not chosen.unlabelled_pool:
            takes = " | ".join(n for n in SETTINGS.names() if SETTINGS.get(n).unlabelled_pool)
            raise ValueError(f"--pool-split needs --setting {takes} (proposals of the image detector)")
        from kitti import KittiDataset

        ds = KittiDataset(data)
        pool_ids = set(ds.ids(pool_split))
        for role, split in (("validation", cfg.data.train_split), ("test", cfg.data.test_split)):
            shared = sorted(pool_ids & set(ds.ids(split)))
            if shared:  # a pool frame in the test split would be scored on its own answers
                raise ValueError(
                    f"--pool-split {pool_split}: {len(shared)} of its frames are also in the {role} split "
                    f"{split!r} (e.g. {shared[0]}); the splits must not share frames"
                )
        recipe["pool_split"] = pool_split
    if keep_points:
        recipe["pool_points"] = True
    recipe = json_types(recipe)
    paths = {n: stores_dir / n for n in STORE_NAMES}
    build_json = stores_dir / "build.json"
    if build_json.is_file():
        have = json.loads(build_json.read_text())
        if isinstance(have.get("data_config"), dict):  # made before a data key existed: it had the default
            have["data_config"] = with_added_keys({"data": have["data_config"]})["data"]
        if have != recipe:
            keys = sorted(k for k in recipe if have.get(k) != recipe[k])
            raise ValueError(f"{stores_dir}: stores were built with another {', '.join(keys)}; use a new RUN")
        if all((p / "meta.json").is_file() for p in paths.values()):
            for p in paths.values():
                open_store(p)  # validates
            return paths
    stores_dir.mkdir(parents=True, exist_ok=True)
    build = StoreBuild(
        Path(data),
        stores_dir,
        cfg,
        extract,
        workers=workers,
        progress=progress,
        pool_split=pool_split,
        keep_points=keep_points,
    )
    parts = chosen.parts(build, np.random.default_rng(cfg.data.split_seed))
    for name in STORE_NAMES:
        _subset_store(parts[name].source, parts[name].indices, paths[name], parts[name].meta)
    for p in paths.values():
        if len(open_store(p)) == 0:
            raise ValueError(f"{p}: the store is empty; the dataset is too small for this profile")
    write_json(build_json, recipe)
    return paths


def write_proposal_recall(
    run_dir: str | Path,
    data: str | Path,
    source: str,
    split: str,
    iou: float = 0.5,
    progress: bool = True,
    min_score: float = 0.0,
) -> Path:
    """Write ``RUN/recall.json``: the recall of the proposal stage (the paper's Table II) of ``source`` on
    the labelled ``split`` of ``data``, counting its proposals scored at least ``min_score`` (the run's
    ``data.pretrained_min_score``; what `frustal recall --json --min-score` writes; `frustal report` reads
    it)."""
    from proposals.recall import source_recall

    out = Path(run_dir) / "recall.json"
    write_json(out, source_recall(data, source, split, iou=iou, progress=progress, min_score=min_score))
    return out
