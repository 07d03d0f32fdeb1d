"""Generate synthetic KITTI frames and datasets.

Frame i of a dataset with seed S is made from its own random stream ``default_rng([S, i])``, so it is
the same whatever the number of worker processes. One Open3D RaycastingScene a frame serves the
LiDAR, the camera and the camera's shadow rays.
"""

from __future__ import annotations

import os
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from core.io import write_atomic
from kitti.calib import Calibration, write_calib
from kitti.dataset import write_split
from kitti.image import write_image
from kitti.labels import Labels, write_labels
from kitti.synth.build import build_scene
from kitti.synth.camera import IMAGE_SIZE, frames, render, transform
from kitti.synth.labels import LabelRules, derive_labels
from kitti.synth.lidar import LidarConfig, scan
from kitti.synth.scene import SceneLayout, sample_layout

if TYPE_CHECKING:
    from multiprocessing.context import BaseContext

SUBDIRS = ("calib", "image_2", "label_2", "velodyne")


@dataclass(frozen=True)
class SynthConfig:
    """Generator settings. mean_candidates: mean number of objects placed in the camera's view a
    frame (some end up hidden, too far or DontCare); mean_context: objects placed all around."""

    mean_candidates: float = 5.6
    mean_context: float = 8.0
    shadows: bool = True
    camera_step: int = 1
    lidar: LidarConfig = LidarConfig()
    rules: LabelRules = LabelRules()


@dataclass
class SynthFrame:
    """One generated frame. image (H,W,3) uint8 RGB; points (N,4) float32 velodyne; labels with
    DontCare; layout: the sampled scene; instance: (H,W) int32 rendered instance ids; stats."""

    calib: Calibration
    image: np.ndarray
    points: np.ndarray
    labels: Labels
    layout: SceneLayout
    instance: np.ndarray
    stats: dict


def frame_rng(seed: int, index: int) -> np.random.Generator:
    """The random stream of frame `index` of a dataset with `seed` (independent of workers)."""
    return np.random.default_rng([int(seed), int(index)])


def generate_frame(seed: int, index: int, cfg: SynthConfig = SynthConfig()) -> SynthFrame:
    """Make frame `index` of the dataset with `seed`."""
    import open3d as o3d

    t0 = time.process_time()
    rng = frame_rng(seed, index)
    layout = sample_layout(rng, cfg.mean_candidates, cfg.mean_context)
    tex_seed = int(rng.integers(2**30))
    layout = SceneLayout(layout.road, layout.objects, layout.statics, layout.lighting, tex_seed)
    mesh, placed = build_scene(layout)
    fr = frames()
    verts_velo = transform(fr.T_velo_from_W, mesh.vertices)
    scene = (
        o3d.t.geometry.RaycastingScene(nthreads=1)
        if _scene_takes_threads()
        else (o3d.t.geometry.RaycastingScene())
    )
    scene.add_triangles(
        o3d.core.Tensor(verts_velo.astype(np.float32)), o3d.core.Tensor(mesh.faces.astype(np.uint32))
    )
    scene = _TimedScene(scene)
    t1 = time.process_time()
    points, _inst = scan(scene, mesh, fr.T_W_from_velo, layout.road, rng, tex_seed, cfg.lidar)
    t2 = time.process_time()
    timings: dict = {}
    rendered = render(
        scene,
        mesh,
        layout.road,
        layout.lighting,
        tex_seed,
        IMAGE_SIZE,
        shadows=cfg.shadows,
        timings=timings,
        step=cfg.camera_step,
    )
    t3 = time.process_time()
    labels, stats = derive_labels(placed, mesh, fr, rendered.instance, points, cfg.rules)
    t4 = time.process_time()
    stats.update(
        n_points=len(points),
        n_triangles=mesh.n_triangles,
        t_build=t1 - t0,
        t_lidar=t2 - t1,
        t_camera=t3 - t2,
        t_labels=t4 - t3,
        t_rays=scene.seconds,
        n_rays=scene.rays,
        kind=layout.road.kind,
        candidates=[o.kitti_type for o in layout.candidates],
        **timings,
    )
    return SynthFrame(fr.calib, rendered.image, points, labels, layout, rendered.instance, stats)


class _TimedScene:
    """The frame's RaycastingScene, counting the CPU seconds and rays of its queries (Embree's share of
    a frame: the part no vectorisation of ours can make cheaper)."""

    def __init__(self, scene) -> None:
        self._scene = scene
        self.seconds = 0.0
        self.rays = 0

    def _timed(self, fn, rays, *args, **kw):
        t0 = time.process_time()
        out = fn(rays, *args, **kw)
        self.seconds += time.process_time() - t0
        self.rays += int(rays.shape[0])
        return out

    def cast_rays(self, rays, *args, **kw):
        return self._timed(self._scene.cast_rays, rays, *args, **kw)

    def test_occlusions(self, rays, *args, **kw):
        return self._timed(self._scene.test_occlusions, rays, *args, **kw)


_THREADS_ARG: bool | None = None


def _scene_takes_threads() -> bool:
    """Whether this Open3D's RaycastingScene constructor accepts nthreads (0.18+ do)."""
    global _THREADS_ARG
    if _THREADS_ARG is None:
        import open3d as o3d

        try:
            o3d.t.geometry.RaycastingScene(nthreads=1)
            _THREADS_ARG = True
        except TypeError:
            _THREADS_ARG = False
    return _THREADS_ARG


PARTIAL = ".partial"  # under root/training: files being written (moved into place when complete)


def frame_paths(root: Path, frame_id: str) -> dict[str, Path]:
    """The four files of a frame under ``root/training``, in the order they are written (velodyne last)."""
    part = Path(root) / "training"
    return {
        "calib": part / "calib" / f"{frame_id}.txt",
        "image_2": part / "image_2" / f"{frame_id}.png",
        "label_2": part / "label_2" / f"{frame_id}.txt",
        "velodyne": part / "velodyne" / f"{frame_id}.bin",
    }


def frame_complete(root: Path, frame_id: str) -> bool:
    """Whether a frame was written whole: each file is written under ``training/.partial`` and then
    renamed into place, velodyne last, so a velodyne file means a finished frame (the others are checked
    too, and the .bin's size)."""
    paths = frame_paths(root, frame_id)
    if not all(p.is_file() for p in paths.values()):
        return False
    n = paths["velodyne"].stat().st_size
    return n > 0 and n % 16 == 0


def write_frame(root: Path, frame_id: str, frame: SynthFrame) -> int:
    """Write a frame into ``root/training``; returns the bytes written. Each file goes to
    ``training/.partial`` first and is renamed into place (atomic on one file system), velodyne last:
    a process killed at any moment leaves whole files only, and `frame_complete` tells whole frames."""
    from kitti.velodyne import write_velodyne

    t0 = time.process_time()
    paths = frame_paths(root, frame_id)
    tmp_dir = Path(root) / "training" / PARTIAL
    tmp_dir.mkdir(exist_ok=True)
    writers = {
        "calib": lambda p: write_calib(p, frame.calib),
        "image_2": lambda p: write_image(p, frame.image),
        "label_2": lambda p: write_labels(p, frame.labels),
        "velodyne": lambda p: write_velodyne(p, frame.points),
    }
    for key, path in paths.items():
        # a frame is cheap to make again: renamed into place, not flushed to disk file by file
        write_atomic(path, writers[key], tmp_dir=tmp_dir, fsync=False)
    frame.stats["t_write"] = time.process_time() - t0
    return sum(p.stat().st_size for p in paths.values())


def _existing_stats(root: Path, index: int) -> dict:
    """The summary stats of a frame already on disk (a resumed dataset): types, DontCare, bytes."""
    from kitti.labels import read_labels

    paths = frame_paths(root, f"{index:06d}")
    labels = read_labels(paths["label_2"])
    return {
        "skipped": True,
        "bytes": sum(p.stat().st_size for p in paths.values()),
        "types": [str(t) for t in labels.type],
        "n_dontcare": len(labels.dontcare),
    }


def _work(args: tuple[str, int, int, SynthConfig]) -> dict:
    root, seed, index, cfg = args
    frame = generate_frame(seed, index, cfg)
    nbytes = write_frame(Path(root), f"{index:06d}", frame)
    st = dict(frame.stats)
    st["bytes"] = nbytes
    st["types"] = [str(t) for t in frame.labels.type]
    st["n_dontcare"] = len(frame.labels.dontcare)
    return st


def _init_worker() -> None:
    # one thread per worker process: the workers are the parallelism
    os.environ["OMP_NUM_THREADS"] = "1"
    try:
        import cv2

        cv2.setNumThreads(1)
    except ImportError:  # no OpenCV in this worker: nothing of it to limit
        pass


def split_ids(n: int, seed: int) -> tuple[list[str], list[str]]:
    """A seeded ~half/half train/val split of frame ids 000000..n-1 (like KITTI's 3712/3769)."""
    rng = np.random.default_rng([int(seed), 2**31 - 1])
    perm = rng.permutation(n)
    n_train = n // 2
    train = sorted(f"{i:06d}" for i in perm[:n_train])
    val = sorted(f"{i:06d}" for i in perm[n_train:])
    return train, val


def generate_dataset(
    root: str | Path,
    n_frames: int,
    seed: int = 0,
    workers: int = 1,
    cfg: SynthConfig = SynthConfig(),
    progress: bool = True,
    start: int = 0,
    resume: bool = False,
) -> Iterator[dict]:
    """Generate frames start..n_frames-1 into `root` (KITTI layout) with `workers` processes, yielding
    each frame's stats (in frame order). ImageSets/{train,val,trainval}.txt are written first.

    resume: keep the frames already written whole (`frame_complete`) and make only the others; their
    stats are read back from disk (``"skipped": True``: types, DontCare and bytes only). The caller
    checks that the folder was made with the same seed and `cfg` (`kitti.synth.cli`'s synth.json)."""
    import shutil

    from tqdm import tqdm

    root = Path(root)
    for sub in SUBDIRS:
        (root / "training" / sub).mkdir(parents=True, exist_ok=True)
    shutil.rmtree(root / "training" / PARTIAL, ignore_errors=True)  # a killed run's unfinished files
    train, val = split_ids(n_frames, seed)
    write_split(root / "ImageSets" / "train.txt", train)
    write_split(root / "ImageSets" / "val.txt", val)
    write_split(root / "ImageSets" / "trainval.txt", sorted(train + val))
    indices = list(range(start, n_frames))
    done = {i for i in indices if frame_complete(root, f"{i:06d}")} if resume else set()
    jobs = [(str(root), int(seed), i, cfg) for i in indices if i not in done]
    bar = tqdm(total=len(indices), initial=len(done), unit="frame", desc="synth", disable=not progress)

    def merged(made: Iterator[dict]) -> Iterator[dict]:  # frame order: kept frames between new ones
        for i in indices:
            if i in done:
                yield _existing_stats(root, i)
            else:
                st = next(made)
                bar.update(1)
                yield st

    try:
        if workers <= 1:
            _init_worker()
            yield from merged(_work(job) for job in jobs)
        elif not jobs:
            yield from merged(iter(()))
        else:
            import multiprocessing as mp

            # single-threaded BLAS / OpenMP in the workers (read when numpy loads there): the worker
            # processes are the parallelism, and idle-spinning BLAS threads only steal their CPU
            for var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
                os.environ.setdefault(var, "1")

            # forkserver: workers start from a clean process (no inherited Open3D/TBB thread state)
            # that has already imported the generator, so a start costs little
            ctx: BaseContext
            if "forkserver" in mp.get_all_start_methods():
                ctx = mp.get_context("forkserver")
                ctx.set_forkserver_preload(["kitti.synth.generate", "kitti.synth.kernels", "open3d", "cv2"])
            else:
                ctx = mp.get_context("spawn")
            with ctx.Pool(workers, initializer=_init_worker) as pool:
                yield from merged(pool.imap(_work, jobs, chunksize=1))
        shutil.rmtree(root / "training" / PARTIAL, ignore_errors=True)  # every frame is in place
    finally:
        bar.close()
