"""Build a frustum sample store from a dataset: proposals + point clouds -> maps, targets, labels.

`extract_store` is the pipeline behind ``frustal extract`` (which only parses and prints) and the active
runner's stores. Frames are processed in order, by one process or a pool of `workers` (each builds its
own dataset reader and proposal source, `_init_worker`); the store is written atomically
(`frustum.store.StoreWriter`).
"""

from __future__ import annotations

import dataclasses
import multiprocessing as mp
import sys
import time
from collections import Counter
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from frustum.config import ExtractConfig, resolve_role

if TYPE_CHECKING:
    from collections.abc import Iterator

    from frustum.build import FrameSamples
    from kitti import Frame, KittiDataset
    from proposals.base import ProposalSource

# per-process state of the extraction workers (set by _init_worker)
_WORKER: dict[str, Any] = {}


def _init_worker(data: str, spec: str, cfg: ExtractConfig, role: str, keep_points: bool = False) -> None:
    import proposals
    from kitti import KittiDataset

    _WORKER["ds"] = KittiDataset(data)
    source = proposals.get_source(spec)
    _WORKER["source"] = source
    _WORKER["cfg"] = cfg
    _WORKER["role"] = role
    _WORKER["keep_points"] = keep_points
    _WORKER["needs_image"] = source_needs_image(source)


def source_needs_image(source: ProposalSource) -> bool:
    # Decoding a PNG costs more than projecting the cloud: skip it for sources that only read labels.
    explicit = getattr(source, "needs_image", None)
    if explicit is not None:
        return bool(explicit)
    from proposals.gt import GroundTruthSource

    return not isinstance(source, GroundTruthSource)


def load_frame(ds: KittiDataset, frame_id: str, needs_image: bool) -> Frame:
    """A Frame; without `needs_image` its image is a zero-stride array of the right (H,W,3) shape."""
    from kitti import Frame

    if needs_image:
        return ds.frame(frame_id)
    w, h = ds.image_size(frame_id)
    image = np.broadcast_to(np.zeros((1, 1, 3), dtype=np.uint8), (h, w, 3))
    return Frame(frame_id, image, ds.points(frame_id), ds.calib(frame_id), ds.labels(frame_id))


def _work(frame_id: str) -> FrameSamples:
    from frustum.build import frame_samples

    frame = load_frame(_WORKER["ds"], frame_id, _WORKER["needs_image"])
    boxes = _WORKER["source"].propose(frame)
    return frame_samples(
        frame, boxes, _WORKER["source"].name, _WORKER["cfg"], _WORKER["role"], _WORKER["keep_points"]
    )


def extract_store(
    data: str | Path,
    out: str | Path,
    cfg: ExtractConfig,
    proposals_spec: str = "gt",
    split: str = "all",
    workers: int = 1,
    normalisers_from: str | Path | None = None,
    limit: int | None = None,
    overwrite: bool = False,
    progress: bool = True,
    keep_points: bool = False,
) -> dict[str, Any]:
    """Extract the samples of a split into the store `out` (atomically); returns its meta dict.
    `keep_points`: the store also keeps every sample's frustum points (`SampleStore.frustum_points`)."""
    from tqdm import tqdm

    from core.version import __version__
    from frustum.build import class_setup, summarise_counts
    from frustum.store import StoreWriter, open_store
    from frustum.targets import BoxScale
    from kitti import KittiDataset

    ds = KittiDataset(data)
    ids = ds.ids(split)
    if limit is not None:
        ids = ids[:limit]
    if not ids:
        raise ValueError(f"{data}: split {split!r} has no frames")
    role = resolve_role(cfg.role, split)
    ref = None
    if normalisers_from is not None:
        ref = open_store(normalisers_from)
        if ref.size != cfg.frustum.size or int(ref.meta.get("context", -1)) != cfg.frustum.context:
            raise ValueError(
                f"--normalisers-from {normalisers_from}: its maps are S={ref.size}, "
                f"context={ref.meta.get('context')}; this extraction uses S={cfg.frustum.size}, "
                f"context={cfg.frustum.context}"
            )
        depth_max = float(ref.normalisers["depth_max"])
        cfg = dataclasses.replace(cfg, frustum=dataclasses.replace(cfg.frustum, depth_max=depth_max))
    class_names, background = class_setup(cfg.setting, cfg.taxonomy)
    counts: Counter = Counter()
    raws, labels, tables, dims, geoms = [], [], [], [], []
    t0 = time.perf_counter()
    with StoreWriter(out, cfg.frustum.size, overwrite=overwrite) as writer:
        args = (str(data), proposals_spec, cfg, role, keep_points)
        bar = tqdm(total=len(ids), desc="extract", unit="frame", disable=not progress, file=sys.stderr)
        if workers <= 1:
            _init_worker(*args)
            results: Iterator[FrameSamples] = map(_work, ids)
            pool = None
        else:
            pool = mp.get_context("fork" if sys.platform == "linux" else "spawn").Pool(
                workers, initializer=_init_worker, initargs=args
            )
            results = pool.imap(_work, ids, chunksize=4)
        try:
            for fs in results:
                writer.append_maps(fs.maps)
                if keep_points:
                    assert fs.points is not None and fs.point_offsets is not None  # asked for
                    writer.append_points(fs.points, fs.point_offsets)
                raws.append(fs.raw)
                labels.append(fs.labels)
                tables.append(fs.table)
                geoms.append(fs.geometry)
                dims.append(fs.gt_dims)
                counts.update(fs.counts)
                bar.update(1)
        finally:
            bar.close()
            if pool is not None:
                pool.terminate()
                pool.join()
        raw = np.concatenate(raws) if raws else np.zeros((0, 4))
        if ref is not None:
            scale = ref.box_scale
            rule = f"from {Path(normalisers_from).resolve()}"  # type: ignore[arg-type]  # ref is its store
        elif cfg.normalisers == "max":
            scale = BoxScale.from_maxima(np.concatenate(dims))
            rule = "max"
        else:
            from frustum.config import FIXED_NORMALISERS

            scale = FIXED_NORMALISERS
            rule = "fixed"
        norm = {**scale.as_dict(), "depth_max": cfg.frustum.depth_max}
        summary = summarise_counts(counts, class_names)
        summary["frames"] = len(ids)
        meta = {
            "class_names": list(class_names),
            "background": class_names.index(background) if background is not None else None,
            "setting": cfg.setting,
            "role": role if cfg.setting == "pretrained" else None,
            "split": split,
            "size": cfg.frustum.size,
            "context": cfg.frustum.context,
            "normalisers": norm,
            "normaliser_rule": rule,
            "counts": summary,
            "config": dataclasses.asdict(cfg),
            "data": str(Path(data).resolve()),
            "proposals": proposals_spec,
            "extract_seconds": round(time.perf_counter() - t0, 3),
            "frustal_version": __version__,
            "unlabelled": role == "unlabelled",
            "points": keep_points,
        }
        from frustum.store import TABLE_DTYPE, empty_geometry

        table = np.concatenate(tables) if tables else np.zeros(0, dtype=TABLE_DTYPE)
        lab = np.concatenate(labels) if labels else np.zeros(0, dtype=np.int64)
        parts = [g for g in geoms if g is not None]  # frame_samples gives every frame its geometry
        geometry = np.concatenate(parts) if parts else empty_geometry(0)
        writer.close(scale.normalise(raw), lab, table, meta, geometry=geometry)
    return meta
