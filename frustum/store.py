"""The frustum sample store: one folder the active-learning loop trains from (never re-reading frames).

Layout (docs/contracts.md, section frustum/):

- ``maps.npy``: (N, 2, S, S) float16; channel 0 depth / depth_max (0 = empty pixel), 1 intensity.
  Memory-mapped on read.
- ``targets.npy``: (N, 4) float32 (w/w_max, l/l_max, h/h_max, d/d_max); zeros for Background.
- ``labels.npy``: (N,) int64 ids into ``meta["class_names"]``.
- ``table.npy``: structured array, one row a sample (`TABLE_DTYPE`).
- ``meta.json``: class names, background index, setting, split, size, context, normalisers, counts,
  resolved config, frustal version.
- optional, written together: ``points.npy`` (M, 4) float32, the frustum points of every sample one after
  another (velodyne frame x, y, z metres + reflectance), and ``point_offsets.npy`` (N+1,) int64: sample i's
  points are rows ``point_offsets[i]:point_offsets[i+1]`` (`SampleStore.frustum_points`). A person needs
  them to label a sample; the grid does not, so stores are built without them unless asked.
- ``geometry.npy`` (N,) `GEOMETRY_DTYPE`: each sample's labelled 3D box (rectified camera frame) and its
  frustum frame (the ray's yaw, the velodyne -> rectified transform): the box stage's targets. Stores of
  earlier versions lack it and still open (``SampleStore.geometry`` None).

Labels of an unlabelled pool (``meta["unlabelled"]`` true: frames without label_2, labelled later by a
person) are `UNKNOWN_LABEL` (-1), their targets 0.

Atomic writes: everything goes into a hidden temporary folder beside the target
(``.NAME.tmp-PID``), each file is fsynced, ``meta.json`` is written last, and the folder is renamed
onto the target with `os.replace`. A killed writer leaves only the temporary folder, which
`open_store` never looks at (and the next writer removes when its process is gone). Replacing an
existing store (``overwrite=True``) first renames the old one aside, so no reader ever sees a mixture.
"""

from __future__ import annotations

import json
import os
import shutil
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, BinaryIO

import numpy as np

from core.io import json_default
from frustum.targets import BoxScale

TABLE_DTYPE = np.dtype(
    [
        ("frame_id", "U16"),
        ("x1", "f8"),
        ("y1", "f8"),
        ("x2", "f8"),
        ("y2", "f8"),
        ("source", "U32"),
        ("score", "f8"),
        ("iou", "f8"),
        ("gt_index", "i8"),
        ("gt_class", "U16"),
        ("kitti_type", "U16"),
        ("difficulty", "i8"),
        ("n_points", "i8"),
        ("empty", "?"),
        ("distance", "f8"),
    ]
)
"""One row a sample. Box: the unpadded proposal clipped to the image (pixels). iou / gt_index /
gt_class / kitti_type / difficulty: the best-overlapping labelled object (0 / -1 / "" / "" / -1 when none
overlaps; difficulty -1 is also KITTI's "ignored"). n_points: points in front of the camera projecting
into [x1,x2) x [y1,y2). empty: no point in the padded box. distance: metres from the velodyne origin to
the object's 3D centroid, NaN for Background."""

FILES = ("maps.npy", "targets.npy", "labels.npy", "table.npy", "meta.json")
POINT_FILES = ("points.npy", "point_offsets.npy")
GEOMETRY_FILE = "geometry.npy"
GEOMETRY_DTYPE = np.dtype(
    [
        ("center", "f8", (3,)),
        ("hwl", "f8", (3,)),
        ("rotation_y", "f8"),
        ("frustum_angle", "f8"),
        ("rect_from_velo", "f8", (3, 4)),
    ]
)
"""One row a sample (``geometry.npy``, optional: stores of earlier versions lack it). center (3,) the matched
object's 3D centroid, hwl (3,) its height, width, length (metres) and rotation_y (radians), all in the
rectified camera frame (NaN for Background and unknown samples); frustum_angle: the yaw (radians) of the
ray through the proposal box's centre (`kitti.boxes3d.frustum_angle`); rect_from_velo (3,4): the frame's
velodyne -> rectified-camera transform, so that a sample's velodyne points can be taken to either frame."""
UNKNOWN_LABEL = -1
"""The label of a sample of an unlabelled pool before a person answers it."""
_HEADER_BYTES = 128  # fixed .npy header length of the streamed maps and points files (rewritten at the end)


@dataclass(frozen=True)
class SampleStore:
    """An opened store. maps: (N,2,S,S) float16 (a read-only memmap, or an array for a subset);
    targets (N,4) float32; labels (N,) int64; table (N,) `TABLE_DTYPE`; meta: the meta.json dict;
    path: the folder (None for an in-memory subset); points (M,4) float32 (a read-only memmap) and
    point_offsets (N+1,) int64: the frustum points (module doc), None in a store built without them."""

    maps: np.ndarray
    targets: np.ndarray
    labels: np.ndarray
    table: np.ndarray
    meta: dict[str, Any]
    path: Path | None = None
    points: np.ndarray | None = None
    point_offsets: np.ndarray | None = None
    geometry: np.ndarray | None = None

    def __len__(self) -> int:
        return int(self.labels.shape[0])

    @property
    def class_names(self) -> tuple[str, ...]:
        return tuple(self.meta["class_names"])

    @property
    def background(self) -> int | None:
        return self.meta.get("background")

    @property
    def normalisers(self) -> dict[str, float]:
        return dict(self.meta["normalisers"])

    @property
    def box_scale(self) -> BoxScale:
        """The box targets' normalisation (t = (w, l, h, d) / `BoxScale.scale`, metres)."""
        return BoxScale.from_mapping(self.meta["normalisers"], f"{self.path or 'store'}: normalisers")

    @property
    def size(self) -> int:
        return int(self.meta["size"])

    @property
    def has_points(self) -> bool:
        return self.points is not None and self.point_offsets is not None

    def frustum_points(self, i: int) -> np.ndarray:
        """(n_i, 4) float32 points of sample i's frustum: velodyne frame x, y, z (metres) + reflectance,
        those in front of the camera whose projection lies in the padded proposal box (the points its
        maps are drawn from), in the order of the frame's cloud. A ValueError names a store built
        without points; an IndexError an i outside 0..N-1."""
        if not self.has_points:
            raise ValueError(
                f"store {self.path or '(in memory)'}: built without frustum points "
                "(frustal extract --points, or a run with --annotator person)"
            )
        n = len(self)
        if not -n <= int(i) < n:
            raise IndexError(f"store {self.path or '(in memory)'}: sample {i} outside 0..{n - 1}")
        i = int(i) % n
        a, b = int(self.point_offsets[i]), int(self.point_offsets[i + 1])  # type: ignore[index]  # has_points
        return np.asarray(self.points[a:b], dtype=np.float32)  # type: ignore[index]

    def subset(self, indices: np.ndarray | Sequence[int]) -> SampleStore:
        """The samples at `indices` (ints or a boolean mask), loaded into memory (points too)."""
        idx = np.asarray(indices)
        if idx.dtype == bool:
            idx = np.flatnonzero(idx)
        idx = idx.astype(np.int64).reshape(-1)
        points = offsets = None
        if self.has_points:
            points, offsets = gather_points(self.points, self.point_offsets, idx)  # type: ignore[arg-type]
        return SampleStore(
            maps=np.asarray(self.maps[idx]),
            targets=self.targets[idx],
            labels=self.labels[idx],
            table=self.table[idx],
            meta=self.meta,
            path=None,
            points=points,
            point_offsets=offsets,
            geometry=None if self.geometry is None else self.geometry[idx],
        )


def offsets_from_counts(counts: np.ndarray | Sequence[int]) -> np.ndarray:
    """(N+1,) int64 offsets of N consecutive runs of `counts` rows (0 first)."""
    out = np.zeros(len(counts) + 1, dtype=np.int64)
    np.cumsum(np.asarray(counts, dtype=np.int64), out=out[1:])
    return out


def gather_points(points: np.ndarray, offsets: np.ndarray, idx: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The point runs of samples `idx` (in that order) as ((M',4) float32, (len(idx)+1,) int64 offsets)."""
    idx = np.asarray(idx, dtype=np.int64).reshape(-1)
    offsets = np.asarray(offsets, dtype=np.int64)
    starts, ends = offsets[idx], offsets[idx + 1]
    new = offsets_from_counts(ends - starts)
    rows = np.repeat(starts - new[:-1], ends - starts) + np.arange(new[-1])
    return np.asarray(points[rows], dtype=np.float32).reshape(-1, 4), new


def concat_stores(stores: Sequence[SampleStore]) -> SampleStore:
    """The samples of several stores one after another, loaded into memory (e.g. a store of ground-truth
    boxes and one of jittered boxes, trained on together). They must share the classes, the map size and
    the normalisers (a ValueError naming the store that differs); meta is the first one's, with
    ``"concatenated"``: the folders in order. One store is returned as it is."""
    stores = list(stores)
    if not stores:
        raise ValueError("concat_stores: no store given")
    if len(stores) == 1:
        return stores[0]
    ref = stores[0]
    for st in stores[1:]:
        for what, a, b in (
            ("classes", list(st.class_names), list(ref.class_names)),
            ("map size", st.size, ref.size),
            ("normalisers", st.normalisers, ref.normalisers),
        ):
            if a != b:
                raise ValueError(f"store {st.path}: {what} {a} differ from those of store {ref.path} ({b})")
    points = offsets = None
    if all(st.has_points for st in stores):  # points are kept only where every store has them
        points = np.concatenate([np.asarray(st.points) for st in stores])
        offsets = offsets_from_counts(np.concatenate([np.diff(st.point_offsets) for st in stores]))  # type: ignore[type-var]
    return SampleStore(
        maps=np.concatenate([np.asarray(st.maps) for st in stores]),
        targets=np.concatenate([st.targets for st in stores]),
        labels=np.concatenate([st.labels for st in stores]),
        table=np.concatenate([st.table for st in stores]),
        meta={**ref.meta, "concatenated": [str(st.path) for st in stores]},
        path=None,
        points=points,
        point_offsets=offsets,
        geometry=(
            np.concatenate([st.geometry for st in stores])
            if all(st.geometry is not None for st in stores)
            else None
        ),
    )


def open_store(path: str | Path) -> SampleStore:
    """Open a store folder (maps memory-mapped). A missing folder or file, or arrays whose lengths
    or shapes disagree with each other or with meta.json, is a ValueError / FileNotFoundError naming
    the folder and the file."""
    path = Path(path)
    if not path.is_dir():
        raise FileNotFoundError(f"{path}: no sample store here (not a folder)")
    for name in FILES:
        if not (path / name).is_file():
            raise FileNotFoundError(f"{path}: not a complete sample store ({name} is missing)")
    try:
        meta = json.loads((path / "meta.json").read_bytes().decode("utf-8"))
    except (json.JSONDecodeError, UnicodeDecodeError, RecursionError) as e:
        raise ValueError(f"{path / 'meta.json'}: not valid JSON ({e})") from None
    if not isinstance(meta, dict):
        raise ValueError(f"{path / 'meta.json'}: must be a JSON object, got {type(meta).__name__}")
    for key in ("class_names", "normalisers", "size"):
        if key not in meta:
            raise ValueError(f"{path / 'meta.json'}: key {key!r} is missing")
    size, names = meta["size"], meta["class_names"]
    if isinstance(size, bool) or not isinstance(size, int) or not 0 < size <= 4096:
        raise ValueError(f"{path / 'meta.json'}: key 'size' must be a map size in pixels, got {size!r}")
    if not isinstance(names, list) or not all(isinstance(c, str) for c in names):
        raise ValueError(f"{path / 'meta.json'}: key 'class_names' must be a list of names")
    if not isinstance(meta["normalisers"], dict):
        raise ValueError(f"{path / 'meta.json'}: key 'normalisers' must be a mapping")
    maps = _load_array(path, "maps.npy", mmap_mode="r")
    targets = _load_array(path, "targets.npy")
    labels = _load_array(path, "labels.npy")
    table = _load_array(path, "table.npy")
    if table.dtype != TABLE_DTYPE or not np.issubdtype(labels.dtype, np.integer) or labels.ndim != 1:
        raise ValueError(f"{path}: table.npy / labels.npy of the wrong type ({table.dtype}, {labels.dtype})")
    n = len(labels)
    S = int(meta["size"])
    checks = [
        ("maps.npy", maps.shape, (n, 2, S, S)),
        ("targets.npy", targets.shape, (n, 4)),
        ("table.npy", table.shape, (n,)),
    ]
    for name, got, want in checks:
        if tuple(got) != want:
            raise ValueError(f"{path / name}: shape {tuple(got)}, expected {want} (labels.npy has {n})")
    bad = _bad_label_ids(labels, meta)
    if bad:
        raise ValueError(f"{path / 'labels.npy'}: {bad}")
    points = offsets = None
    have = [name for name in POINT_FILES if (path / name).is_file()]
    if len(have) == 1:
        raise ValueError(f"{path}: {have[0]} without {({*POINT_FILES} - {*have}).pop()}")
    if have:
        points = _load_array(path, "points.npy", mmap_mode="r")
        offsets = _load_array(path, "point_offsets.npy")
        if not np.issubdtype(offsets.dtype, np.integer):
            raise ValueError(f"{path / 'point_offsets.npy'}: offsets must be integers, not {offsets.dtype}")
        if points.ndim != 2 or points.shape[1] != 4 or offsets.shape != (n + 1,):
            raise ValueError(
                f"{path}: points.npy {points.shape} / point_offsets.npy {offsets.shape}, expected (M,4) / "
                f"({n + 1},)"
            )
        if offsets[0] != 0 or offsets[-1] != len(points) or np.any(np.diff(offsets) < 0):
            raise ValueError(f"{path / 'point_offsets.npy'}: offsets must rise from 0 to {len(points)}")
    geometry = None
    if (path / GEOMETRY_FILE).is_file():
        try:
            geometry = np.load(path / GEOMETRY_FILE)
        except ValueError as e:
            raise ValueError(f"{path / GEOMETRY_FILE}: damaged ({e})") from None
        if geometry.dtype != GEOMETRY_DTYPE or geometry.shape != (n,):
            raise ValueError(
                f"{path / GEOMETRY_FILE}: {geometry.dtype} {geometry.shape}, expected {n} rows of "
                f"{GEOMETRY_DTYPE}"
            )
    return SampleStore(
        maps=maps,
        targets=targets,
        labels=labels,
        table=table,
        meta=meta,
        path=path,
        points=points,
        point_offsets=offsets,
        geometry=geometry,
    )


def _load_array(path: Path, name: str, **kw: Any) -> np.ndarray:
    """One array file of a store; a damaged one is a ValueError naming it."""
    try:
        return np.load(path / name, allow_pickle=False, **kw)
    except Exception as e:  # numpy's header parser raises many types (SyntaxError, TokenError, ...)
        raise ValueError(f"{path / name}: damaged array file ({type(e).__name__}: {e})") from None


def _bad_label_ids(labels: np.ndarray, meta: dict[str, Any]) -> str:
    """'' when every id is a class (or `UNKNOWN_LABEL` in an unlabelled pool), else what is wrong."""
    if not len(labels):
        return ""
    lo = UNKNOWN_LABEL if meta.get("unlabelled") else 0
    if labels.min() < lo or labels.max() >= len(meta["class_names"]):
        return f"ids outside {lo}..{len(meta['class_names']) - 1}"
    return ""


def _fsync(path: Path) -> None:
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def _npy_header(dtype: np.dtype, shape: tuple[int, ...]) -> bytes:
    """A version 1.0 .npy header padded to exactly `_HEADER_BYTES` (so it can be rewritten in place)."""
    d = f"{{'descr': {dtype.str!r}, 'fortran_order': False, 'shape': {shape!r}, }}"
    body_len = _HEADER_BYTES - 10
    if len(d) + 1 > body_len:
        raise ValueError(f"npy header too long for shape {shape}")
    body = d.ljust(body_len - 1) + "\n"
    return b"\x93NUMPY\x01\x00" + body_len.to_bytes(2, "little") + body.encode("latin1")


def _finish_npy(f: BinaryIO, dtype: np.dtype, shape: tuple[int, ...]) -> None:
    """Rewrite a streamed .npy file's header with its final shape, fsync and close it."""
    f.seek(0)
    f.write(_npy_header(dtype, shape))
    f.flush()
    os.fsync(f.fileno())
    f.close()


def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


class StoreWriter:
    """Streams samples into a temporary folder beside `path` and renames it onto `path` at `close`.

    ``append_maps`` may be called any number of times ((k,2,S,S) arrays, written as float16 straight
    to disk, so a KITTI-size store never sits in memory); `close` writes the small arrays and
    meta.json, fsyncs, and renames. Leaving the ``with`` block by an exception removes the temporary
    folder. A target that exists is a FileExistsError unless ``overwrite``.
    """

    def __init__(self, path: str | Path, size: int, overwrite: bool = False) -> None:
        self.path = Path(path)
        self.size = int(size)
        self.overwrite = overwrite
        if self.path.exists() and not overwrite:
            raise FileExistsError(f"{self.path}: exists (use --force to replace it)")
        if self.path.exists() and not self.path.is_dir():
            raise FileExistsError(f"{self.path}: exists and is not a folder")
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._remove_stale_temps()
        self.tmp = self.path.parent / f".{self.path.name}.tmp-{os.getpid()}"
        if self.tmp.exists():
            shutil.rmtree(self.tmp)
        self.tmp.mkdir()
        self.n = 0
        self._maps = open(self.tmp / "maps.npy", "wb")
        self._maps.write(_npy_header(np.dtype("<f2"), (0, 2, self.size, self.size)))
        self._points: BinaryIO | None = None  # opened by the first append_points
        self._point_counts: list[np.ndarray] = []
        self._closed = False

    def _remove_stale_temps(self) -> None:
        # Temporary folders of writers that were killed (their process no longer exists).
        for p in self.path.parent.glob(f".{self.path.name}.tmp-*"):
            try:
                pid = int(p.name.rsplit("-", 1)[1])
            except ValueError:  # not a writer's temporary folder (no pid): not ours to remove
                continue
            if pid != os.getpid() and not _pid_alive(pid):
                shutil.rmtree(p, ignore_errors=True)

    def append_maps(self, maps: np.ndarray) -> None:
        """Append (k,2,S,S) maps (any float dtype; stored as float16)."""
        maps = np.asarray(maps)
        if maps.ndim != 4 or maps.shape[1:] != (2, self.size, self.size):
            raise ValueError(f"StoreWriter: maps must be (k,2,{self.size},{self.size}), got {maps.shape}")
        self._maps.write(np.ascontiguousarray(maps, dtype="<f2").tobytes())
        self.n += maps.shape[0]

    def append_points(self, points: np.ndarray, offsets: np.ndarray) -> None:
        """Append the frustum points of the next k samples, in the order of their maps: (M,4) float32
        velodyne x y z + reflectance and (k+1,) offsets into them (module doc). At `close` the samples
        given points must be exactly those given maps (or none at all)."""
        points = np.asarray(points, dtype="<f4").reshape(-1, 4)
        offsets = np.asarray(offsets, dtype=np.int64)
        if offsets.ndim != 1 or len(offsets) < 1 or offsets[0] != 0 or offsets[-1] != len(points):
            raise ValueError(f"StoreWriter: offsets must run from 0 to {len(points)}, got {offsets[:3]}...")
        if self._points is None:
            self._points = open(self.tmp / "points.npy", "wb")
            self._points.write(_npy_header(np.dtype("<f4"), (0, 4)))
        self._points.write(np.ascontiguousarray(points).tobytes())
        self._point_counts.append(np.diff(offsets))

    def close(
        self,
        targets: np.ndarray,
        labels: np.ndarray,
        table: np.ndarray,
        meta: dict[str, Any],
        geometry: np.ndarray | None = None,
    ) -> Path:
        """Write the remaining files (`geometry`: (N,) `GEOMETRY_DTYPE`, optional) and publish the store;
        returns its path."""
        targets = np.asarray(targets, dtype=np.float32).reshape(-1, 4)
        labels = np.asarray(labels, dtype=np.int64).reshape(-1)
        table = np.asarray(table)
        if table.dtype != TABLE_DTYPE:
            raise ValueError(f"StoreWriter: table dtype {table.dtype}, expected {TABLE_DTYPE}")
        for name, arr in (("targets", targets), ("labels", labels), ("table", table)):
            if len(arr) != self.n:
                raise ValueError(f"StoreWriter: {len(arr)} {name} rows for {self.n} maps")
        bad = _bad_label_ids(labels, meta)
        if bad:
            raise ValueError(f"StoreWriter: label {bad}")
        meta = dict(meta)
        meta["size"] = self.size
        _finish_npy(self._maps, np.dtype("<f2"), (self.n, 2, self.size, self.size))
        if self._points is not None:
            counts = np.concatenate(self._point_counts)
            if len(counts) != self.n:
                raise ValueError(f"StoreWriter: frustum points of {len(counts)} samples for {self.n} maps")
            offsets = offsets_from_counts(counts)
            _finish_npy(self._points, np.dtype("<f4"), (int(offsets[-1]), 4))
            np.save(self.tmp / "point_offsets.npy", offsets, allow_pickle=False)
            _fsync(self.tmp / "point_offsets.npy")
        arrays: list[tuple[str, np.ndarray]] = [
            ("targets.npy", targets),
            ("labels.npy", labels),
            ("table.npy", table),
        ]
        if geometry is not None:
            geometry = np.asarray(geometry)
            if geometry.dtype != GEOMETRY_DTYPE or geometry.shape != (self.n,):
                raise ValueError(f"StoreWriter: geometry {geometry.dtype} {geometry.shape} for {self.n} maps")
            arrays.append((GEOMETRY_FILE, geometry))
        for name, arr in arrays:
            np.save(self.tmp / name, arr, allow_pickle=False)
            _fsync(self.tmp / name)
        # meta.json last: a folder without it is never a store.
        (self.tmp / "meta.json").write_text(json.dumps(meta, indent=2, sort_keys=False, default=json_default))
        _fsync(self.tmp / "meta.json")
        old = None
        if self.path.exists() and not self.overwrite:  # appeared while we were writing
            raise FileExistsError(f"{self.path}: was created by someone else while this store was written")
        if self.path.exists():
            old = self.path.parent / f".{self.path.name}.old-{os.getpid()}"
            os.replace(self.path, old)
        os.replace(self.tmp, self.path)
        if old is not None:
            shutil.rmtree(old, ignore_errors=True)
        self._closed = True
        return self.path

    def abort(self) -> None:
        """Drop the temporary folder (nothing is published)."""
        if not self._closed:
            self._maps.close()
            if self._points is not None:
                self._points.close()
            shutil.rmtree(self.tmp, ignore_errors=True)
            self._closed = True

    def __enter__(self) -> StoreWriter:
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        if exc_type is not None or not self._closed:
            self.abort()


def write_store(
    path: str | Path,
    maps: np.ndarray,
    targets: np.ndarray,
    labels: np.ndarray,
    table: np.ndarray,
    meta: dict[str, Any],
    overwrite: bool = False,
    points: np.ndarray | None = None,
    point_offsets: np.ndarray | None = None,
    geometry: np.ndarray | None = None,
) -> Path:
    """Write a whole store atomically (temporary folder + rename). maps (N,2,S,S); points (M,4) and
    point_offsets (N+1,), both or neither: the frustum points; geometry (N,) `GEOMETRY_DTYPE`; see module
    doc."""
    maps = np.asarray(maps)
    if maps.ndim != 4 or maps.shape[1] != 2 or maps.shape[2] != maps.shape[3]:
        raise ValueError(f"write_store: maps must be (N,2,S,S), got {maps.shape}")
    if (points is None) != (point_offsets is None):
        raise ValueError("write_store: give points and point_offsets together")
    with StoreWriter(path, maps.shape[2], overwrite=overwrite) as w:
        for start in range(0, len(maps), 4096):
            w.append_maps(maps[start : start + 4096])
        if points is not None:
            w.append_points(points, point_offsets)  # type: ignore[arg-type]  # given together (checked above)
        return w.close(targets, labels, table, meta, geometry=geometry)


def empty_geometry(n: int = 0) -> np.ndarray:
    """(n,) geometry rows with no object (NaN box) and a NaN frustum."""
    g = np.zeros(n, dtype=GEOMETRY_DTYPE)
    for name in ("center", "hwl", "rotation_y", "frustum_angle", "rect_from_velo"):
        g[name] = np.nan
    return g


def empty_table(n: int = 0) -> np.ndarray:
    """(n,) table rows with the 'none' values (gt_index -1, difficulty -1, distance NaN)."""
    t = np.zeros(n, dtype=TABLE_DTYPE)
    t["gt_index"] = -1
    t["difficulty"] = -1
    t["distance"] = np.nan
    return t
