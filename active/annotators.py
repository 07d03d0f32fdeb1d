"""Annotators: who answers a query (Alg. 1, ``dataLabel(X*, A)``).

An answer is a class id and the object's box t = (w/w_max, l/l_max, h/h_max, d/d_max) (normalised with the
pool store's normalisers; zeros for Background), w l h in metres, d the Euclidean distance in metres from
the **velodyne origin** to the 3D box centroid (the store's convention).

`active.loop.ActiveRun` is given its annotator: any object with ``label(samples) -> Answers`` (the
`Annotator` protocol), or the name a run folder records (`annotator_for`).

- `SimulatedAnnotator` (``simulated``): answers from the pool store's ground truth (the paper's
  experiments).
- `PersonAnnotator` (``person``; ``file``, its older name): a person, who answers the run's pending batch
  later (`ActiveRun.pending_batch`, `ActiveRun.answer_batch`): on the labelling page
  (`active.labelling`), or through files: `export_batch` writes the batch (image crops with the proposal
  box, the depth and intensity maps as PNG, ``manifest.csv`` / ``manifest.json``, an ``answers.csv``
  template and a KITTI ``training`` folder) and `read_answers` parses the filled-in file, either
  ``sample,class,w,l,h,d`` or ``sample,kitti_label`` (a KITTI label line: type, ..., h w l, x y z, ry), or
  the corrected ``label_2`` folder. A bad line is a ValueError naming the file and line, and nothing is
  applied before every line is valid.
"""

from __future__ import annotations

import csv
import io
import json
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any, Protocol

import numpy as np

from core.io import refuse_links_below, remove_stale_temporaries, write_atomic, write_text
from core.registry import Registry

if TYPE_CHECKING:
    from active.ledger import Ledger
    from frustum.store import SampleStore
    from kitti import Calibration, KittiDataset

ANSWER_COLUMNS = ("sample", "class", "w", "l", "h", "d", "kitti_label")

PERSON_ANNOTATORS: tuple[str, ...] = ("person", "file")
"""Annotator names of a person answering through pending batches (``file``: the older name)."""


@dataclass(frozen=True)
class Answers:
    """samples (K,) pool indices, labels (K,) class ids, targets (K, 4) normalised t, sizes_m (K, 4) metres
    (w, l, h, d; NaN where the simulator did not need them)."""

    samples: np.ndarray
    labels: np.ndarray
    targets: np.ndarray
    sizes_m: np.ndarray

    def as_rows(self) -> dict[int, tuple[int, float, float, float, float]]:
        """{sample: (class id, w, l, h, d)} (metres)."""
        return {
            int(s): (int(lab), float(sz[0]), float(sz[1]), float(sz[2]), float(sz[3]))
            for s, lab, sz in zip(self.samples, self.labels, self.sizes_m)
        }


class Annotator(Protocol):
    """Answers class and box for pool samples (indices into the pool store): what `ActiveRun` is given.

    ``label`` is all an annotator needs. The run also reads, where the object has them:

    - ``name`` (str): recorded in the ledger's config (``simulated``, ``person``); default the class name.
    - ``ground_truth`` ((N_pool,) int class ids, or None): the labels it answers from, where it knows them
      all beforehand (a simulation). The ledger keeps them from the start and step 0 is a class-balanced
      set over them (`active.loop.balanced_initial_set`); without them (a person, most annotators of
      one's own) step 0 is a uniform random draw of ``initial_per_class x classes`` samples.

    The answers' sizes (``Answers.sizes_m``, metres) are kept in the ledger where they are given (finite),
    and later steps train on them; NaN sizes mean "the pool store's targets" (the simulator's).
    """

    def label(self, samples: np.ndarray) -> Answers: ...


class SimulatedAnnotator:
    """Ground truth from the pool store (``labels``, ``targets``)."""

    name = "simulated"

    def __init__(self, pool: SampleStore) -> None:
        self.pool = pool

    @property
    def ground_truth(self) -> np.ndarray:
        """(N_pool,) the pool store's class ids."""
        return np.asarray(self.pool.labels)

    def label(self, samples: np.ndarray) -> Answers:
        samples = np.asarray(samples, dtype=np.int64)
        labels = np.asarray(self.pool.labels, dtype=np.int64)[samples]
        targets = np.asarray(self.pool.targets, dtype=np.float32)[samples]
        return Answers(samples, labels, targets, np.full((len(samples), 4), np.nan))


@dataclass(frozen=True)
class PersonAnnotator:
    """A person: the answers come later, through the run's pending batch (`ActiveRun.pending_batch`,
    `ActiveRun.answer_batch`), from the labelling page or the file flow. ``name``: what the ledger
    records (``person``; ``file`` in older runs)."""

    name: str = "person"
    ground_truth = None

    def label(self, samples: np.ndarray) -> Answers:
        raise ValueError(
            "a person answers this run's batches later: frustal label RUN (the labelling page), or "
            "frustal active query / label RUN (files)"
        )


def _person(name: str) -> Callable[[SampleStore], Annotator]:
    return lambda pool: PersonAnnotator(name)


ANNOTATORS: Registry[Callable[[SampleStore], Annotator]] = Registry("annotator")
"""The annotators a run folder names (run.json's ``annotator``): name -> factory taking the pool store."""
ANNOTATORS.register("simulated", SimulatedAnnotator)
for _name in PERSON_ANNOTATORS:
    ANNOTATORS.register(_name, _person(_name))


def annotator_for(name: str, pool: SampleStore) -> Annotator:
    """The annotator a run folder names, for its pool store; ValueError listing the known names."""
    return ANNOTATORS.get(name)(pool)


def annotator_name(annotator: Annotator) -> str:
    """What a ledger records of ``annotator``: its ``name``, else its class name."""
    return str(getattr(annotator, "name", None) or type(annotator).__name__)


def ground_truth(annotator: Annotator) -> np.ndarray | None:
    """(N_pool,) the class ids ``annotator`` answers from (its ``ground_truth``), or None."""
    truth = getattr(annotator, "ground_truth", None)
    return None if truth is None else np.asarray(truth)


# --- a person's batch as files ---------------------------------------------------------------------------


def _write_png(path: Path, img: np.ndarray, within: Path) -> None:
    """Write a BGR image as PNG through `core.io` (atomic, never through a link below `within`; not
    flushed to disk: an export is cheap to make again)."""
    import cv2

    def write(tmp: Path) -> None:
        if not cv2.imwrite(str(tmp), img):
            raise ValueError(f"{path}: the image could not be written")

    write_atomic(path, write, fsync=False, within=within)


def _map_png(m: np.ndarray, path: Path, scale: int, within: Path) -> None:
    import cv2

    img = np.clip(np.asarray(m, dtype=np.float32), 0.0, 1.0)
    img8: np.ndarray = (img * 255).astype(np.uint8)
    if scale > 1:
        img8 = cv2.resize(img8, None, fx=scale, fy=scale, interpolation=cv2.INTER_NEAREST)
    colour = cv2.applyColorMap(img8, cv2.COLORMAP_JET)
    colour[img8 == 0] = 0  # empty pixels stay black: the maps are sparse
    _write_png(path, colour, within)


def crop_with_box(
    image_rgb: np.ndarray, box: Sequence[float], margin: float = 0.5
) -> tuple[np.ndarray, tuple[float, float, float]]:
    """The camera crop around a proposal ``box`` (x1 y1 x2 y2 pixels) with the box drawn in green, BGR
    uint8, enlarged to at least 128 px high, and where it lies: (x0, y0, scale), crop pixel = (image pixel -
    (x0, y0)) * scale."""
    import cv2

    h, w = image_rgb.shape[:2]
    x1, y1, x2, y2 = (float(v) for v in box)
    bw, bh = max(x2 - x1, 1.0), max(y2 - y1, 1.0)
    cx1, cy1 = int(max(0, x1 - margin * bw)), int(max(0, y1 - margin * bh))
    cx2, cy2 = int(min(w, x2 + margin * bw)), int(min(h, y2 + margin * bh))
    crop = cv2.cvtColor(image_rgb[cy1:cy2, cx1:cx2], cv2.COLOR_RGB2BGR).copy()
    cv2.rectangle(crop, (int(x1 - cx1), int(y1 - cy1)), (int(x2 - cx1), int(y2 - cy1)), (0, 255, 0), 2)
    f = 1.0
    if crop.shape[0] < 128:  # small boxes: enlarge for the person
        f = 128 / max(crop.shape[0], 1)
        crop = cv2.resize(crop, None, fx=f, fy=f, interpolation=cv2.INTER_LINEAR)
    return crop, (float(cx1), float(cy1), float(f))


def _crop_png(image_rgb: np.ndarray, box: Sequence[float], path: Path, within: Path) -> None:
    _write_png(path, crop_with_box(image_rgb, box)[0], within)


def location_on_ray(calib: Calibration, u: float, v: float, d: float, h: float) -> np.ndarray:
    """(3,) KITTI location (the box's bottom centre, rectified camera frame, metres) of a box of height
    `h` whose centre lies on the camera ray through pixel (u, v) at distance `d` metres from the
    velodyne origin (the store's d; `detector.pipeline.ray_points_velo`)."""
    from detector.pipeline import ray_points_velo

    centre = ray_points_velo(calib, np.array([[u, v]]), np.array([d]))[0]
    return centre + np.array([0.0, h / 2.0, 0.0])  # y points down: the bottom is h/2 below the centre


def label_template(pool: SampleStore, sample: int, calib: Calibration, kitti_type: str = "Car") -> str:
    """A KITTI label line to start from for pool sample `sample`: `kitti_type` at its mean size
    (`kitti.classes.MEAN_LWH`), the proposal's 2D box, rotation_y 0, its centre on the ray through the
    box centre at the median distance of the frustum's points in the unpadded box (20 m without
    points). A guess for a 3D tool to correct, not an answer."""
    from kitti.classes import MEAN_LWH

    r = pool.table[sample]
    x1, y1, x2, y2 = (float(r[k]) for k in ("x1", "y1", "x2", "y2"))
    l_, w, h = MEAN_LWH[kitti_type]
    d = 20.0
    if getattr(pool, "has_points", False):
        pts = pool.frustum_points(sample)[:, :3].astype(np.float64)
        if len(pts):
            uv, _ = calib.project_velo(pts)
            inside = (uv[:, 0] >= x1) & (uv[:, 0] < x2) & (uv[:, 1] >= y1) & (uv[:, 1] < y2)
            if inside.any():
                d = float(np.median(np.linalg.norm(pts[inside], axis=1)))
    loc = location_on_ray(calib, (x1 + x2) / 2, (y1 + y2) / 2, d, h)
    alpha = -np.arctan2(loc[0], loc[2])  # alpha = rotation_y - atan2(x, z), rotation_y 0
    return (
        f"{kitti_type} 0.00 0 {alpha:.2f} {x1:.2f} {y1:.2f} {x2:.2f} {y2:.2f} {h:.2f} {w:.2f} {l_:.2f} "
        f"{loc[0]:.2f} {loc[1]:.2f} {loc[2]:.2f} 0.00"
    )


def _kitti_sample_files(
    out: Path, s: int, fid: str, pool: SampleStore, ds: KittiDataset | None, has_points: bool
) -> dict[str, str]:
    """Sample s as a KITTI frame of the export (`export_batch`): its files, relative to `out`. A frame
    without its calibration or image is exported without them; a damaged one is an error naming it."""
    import shutil

    from kitti import write_calib, write_velodyne

    files = {"points": "", "calib": "", "image": "", "template": ""}
    unflushed: dict[str, Any] = {"fsync": False, "within": out}  # atomic; cheap to make again
    if has_points:
        points = pool.frustum_points(s)
        write_atomic(out / "velodyne" / f"{s}.bin", lambda tmp: write_velodyne(tmp, points), **unflushed)
        files["points"] = f"velodyne/{s}.bin"
    if ds is None or not ds.path("calib", fid).is_file():
        return files
    calib = ds.calib(fid)
    write_atomic(out / "calib" / f"{s}.txt", lambda tmp: write_calib(tmp, calib), **unflushed)
    files["calib"] = f"calib/{s}.txt"
    image = ds.path("image_2", fid)
    if image.is_file():
        write_atomic(out / "image_2" / f"{s}.png", lambda tmp: shutil.copyfile(image, tmp), **unflushed)
        files["image"] = f"image_2/{s}.png"
    line = label_template(pool, s, calib)
    write_atomic(out / "label_2" / f"{s}.txt", lambda tmp: tmp.write_bytes(f"{line}\n".encode()), **unflushed)
    files["template"] = line
    return files


def export_batch(
    out_dir: str | Path,
    step: int,
    samples: np.ndarray,
    scores: np.ndarray | None,
    pool: SampleStore,
    data_root: str | Path | None,
    class_names: Sequence[str],
) -> Path:
    """Write the batch for a person; returns the manifest path.

    Files: ``crops/<sample>.png`` (camera crop, proposal box in green; only if ``data_root`` has the image),
    ``maps/<sample>_depth.png`` and ``maps/<sample>_intensity.png`` (the frustum maps, colour-mapped, black =
    no point), ``manifest.csv`` + ``manifest.json`` (sample, frame_id, box x1 y1 x2 y2, score, files) and
    ``answers.csv`` (the template to fill in: ``sample,class,w,l,h,d,kitti_label``).

    For 3D annotation tools the folder is also a KITTI ``training`` folder whose frame ids are the sample
    ids: ``velodyne/<sample>.bin`` (the frustum's points only, float32 x y z reflectance, velodyne
    frame; where the pool keeps points), ``calib/<sample>.txt`` and ``image_2/<sample>.png`` (the frame's
    calibration and image) and ``label_2/<sample>.txt`` (one `label_template` line: a guess to correct).
    The corrected ``label_2`` folder is read back by `read_answers` (unedited templates are refused).

    Kill safe: every file is written atomically through `core.io`, ``answers.csv`` last (the export is
    complete once it is there), and the same export again after ``kill -9`` first removes the temporary
    files the killed one left: the folder then holds what an uninterrupted export writes. The images,
    maps and KITTI files are not flushed to disk one by one (after a power cut, export again).
    """
    out = Path(out_dir)
    if out.is_dir():
        refuse_links_below(out)  # a link planted in an earlier export is never written through
        remove_stale_temporaries(out)
    (out / "crops").mkdir(parents=True, exist_ok=True)
    (out / "maps").mkdir(parents=True, exist_ok=True)
    table = pool.table
    ds = None
    if data_root is not None and Path(data_root).is_dir():
        from kitti import KittiDataset

        ds = KittiDataset(data_root)
    rows = []
    images: dict[str, np.ndarray] = {}
    scale = max(1, 200 // int(pool.maps.shape[-1]))
    has_points = bool(getattr(pool, "has_points", False))
    for sub in ("velodyne", "calib", "image_2", "label_2"):
        (out / sub).mkdir(exist_ok=True)
    for k, s in enumerate(np.asarray(samples, dtype=np.int64).tolist()):
        r = table[s]
        fid = str(r["frame_id"])
        box = [float(r["x1"]), float(r["y1"]), float(r["x2"]), float(r["y2"])]
        maps = np.asarray(pool.maps[s], dtype=np.float32)
        depth_png, inten_png = out / "maps" / f"{s}_depth.png", out / "maps" / f"{s}_intensity.png"
        _map_png(maps[0], depth_png, scale, out)
        _map_png(maps[1], inten_png, scale, out)
        crop = ""
        if ds is not None and ds.path("image_2", fid).is_file():  # a damaged image: an error naming it
            if fid not in images:
                images = {fid: ds.image(fid)}  # one frame cached: batches are not sorted by frame
            _crop_png(images[fid], box, out / "crops" / f"{s}.png", out)
            crop = f"crops/{s}.png"
        kitti_files = _kitti_sample_files(out, s, fid, pool, ds, has_points)
        rows.append(
            {
                "sample": s,
                "frame_id": fid,
                "x1": box[0],
                "y1": box[1],
                "x2": box[2],
                "y2": box[3],
                "score": None if scores is None else float(scores[k]),
                "crop": crop,
                "depth_map": f"maps/{s}_depth.png",
                "intensity_map": f"maps/{s}_intensity.png",
                **kitti_files,
            }
        )
    f = io.StringIO(newline="")
    w = csv.DictWriter(f, fieldnames=list(rows[0]) if rows else ["sample"])
    w.writeheader()
    w.writerows(rows)
    write_text(out / "manifest.csv", f.getvalue(), within=out)
    manifest = {
        "step": int(step),
        "class_names": list(class_names),
        "normalisers": dict(pool.normalisers),
        "answer_format": (
            "answers.csv: one row a sample; either class,w,l,h,d (metres; d = distance from the LiDAR to "
            "the box centre; sizes may be empty for Background) or kitti_label (a KITTI label_2 line); "
            "or correct label_2/<sample>.txt (type Background for no object) and import that folder"
        ),
        "samples": rows,
    }
    write_text(out / "manifest.json", json.dumps(manifest, indent=1), within=out)
    f = io.StringIO(newline="")
    w2 = csv.writer(f)
    w2.writerow(ANSWER_COLUMNS)
    for r in rows:
        w2.writerow([r["sample"], "", "", "", "", "", ""])
    write_text(out / "answers.csv", f.getvalue(), within=out)  # last: the batch is complete once it is there
    return out / "manifest.json"


BACKGROUND_ANSWER = "Background"
"""The KITTI type a person gives for "no object here, or the box is wrong": the run's Background class.
DontCare means the same (`BACKGROUND_TYPES`); a run without a Background class refuses both."""

BACKGROUND_TYPES: tuple[str, ...] = (BACKGROUND_ANSWER, "DontCare")


def answer_from_kitti(
    line: str,
    sample: int,
    pool: SampleStore,
    class_names: Sequence[str],
    background: str | int | None,
    calib: Calibration | None,
) -> Answers:
    """One person's answer for pool sample `sample`: a KITTI label line -> `Answers` of one row.

    line: ``type truncated occluded alpha x1 y1 x2 y2 h w l x y z rotation_y [score]`` (15 or 16
    fields; dimensions metres, location the box's bottom centre in the rectified camera frame).
    ``Background`` / ``DontCare`` (alone or as a whole line) is the run's Background class (target 0).
    The KITTI type maps to the paper class (`kitti.paper_class`); a paper class that is not one of
    the run's `class_names` is Background where the run has it (the second setting: Truck, Tram and
    Misc count as Background, as in the stores), else refused. d = the distance from the velodyne
    origin to the box centre, through `calib` (the sample's frame's `kitti.Calibration`).
    background: the Background class's name or id, or None.

    Raises ValueError with a person-readable message (nothing else is done) on: a malformed line, an
    unknown type, a size <= 0 or outside the type's plausible range (`kitti.classes.size_range`), a
    centre beyond `kitti.classes.MAX_DISTANCE_M`, a Background answer in a run without Background, a
    sample outside the pool.
    """
    from kitti import KITTI_TYPES, paper_class

    names = list(class_names)
    bg = names.index(background) if isinstance(background, str) else background
    n = len(pool)
    if not 0 <= int(sample) < n:
        raise ValueError(f"sample {sample} is not in the pool (0..{n - 1})")
    parts = str(line).split()
    if not parts:
        raise ValueError("the answer is empty: give a KITTI label line or Background")
    ktype = parts[0]
    one = np.array([int(sample)], dtype=np.int64)
    if ktype in BACKGROUND_TYPES:
        if bg is None:
            raise ValueError(
                f"{ktype}: this run has no {BACKGROUND_ANSWER} class (classes: {', '.join(names)}); "
                "every sample is an object"
            )
        return Answers(one, np.array([bg], np.int64), np.zeros((1, 4), np.float32), np.zeros((1, 4)))
    if ktype not in KITTI_TYPES:
        raise ValueError(
            f"unknown type {ktype!r}; known: {', '.join(KITTI_TYPES)}, {', '.join(BACKGROUND_TYPES)}"
        )
    if len(parts) not in (15, 16):
        raise ValueError(f"a KITTI label line has 15 fields (16 with a score), this one {len(parts)}")
    try:
        vals = np.array([float(p) for p in parts[1:15]], dtype=np.float64)
    except ValueError:
        raise ValueError("a field of the KITTI label line is not a number") from None
    if not np.all(np.isfinite(vals)):
        raise ValueError("a field of the KITTI label line is not a finite number")
    h, w, l_ = vals[7:10]
    d = centre = None
    if calib is not None:
        centre_rect = vals[10:13] - np.array([0.0, h / 2.0, 0.0])  # location: bottom centre, y down
        centre = calib.rect_to_velo(centre_rect[None, :])[0][:3]
        d = float(np.linalg.norm(centre))
    return object_answer(
        int(sample), ktype, paper_class(ktype), (w, l_, h, d), pool, names, bg, centre, calib
    )


def object_answer(
    sample: int,
    what: str,
    cls: str,
    sizes: Sequence[float | None],
    pool: SampleStore,
    class_names: Sequence[str],
    background: int | None,
    centre_velo: np.ndarray | None = None,
    calib: Calibration | None = None,
) -> Answers:
    """The checks of an object answer (`answer_from_kitti`): `what` (a KITTI type or paper class) sets
    the plausible size range, `cls` is the paper class, sizes w, l, h, d metres (d None: unknown);
    centre_velo (3,) the box centre (velodyne frame, metres) and calib the frame's calibration, where
    known. The box is checked against its sample by `active.plausibility.check_answer`."""
    from active.plausibility import check_answer

    names = list(class_names)
    if any(v is None for v in sizes[:3]):
        raise ValueError(f"{what} needs all of w, l, h, d (metres)")
    w, l_, h, d = sizes
    if any(v is not None and not (np.isfinite(v) and v > 0) for v in sizes):
        raise ValueError(f"sizes must be positive metres, got w l h d = {list(sizes)}")
    check_answer(what, sizes, pool, sample, centre_velo, calib)
    one = np.array([sample], dtype=np.int64)
    if cls not in names:
        if background is None:
            raise ValueError(f"{what} ({cls}) is not one of this run's classes: {', '.join(names)}")
        return Answers(one, np.array([background], np.int64), np.zeros((1, 4), np.float32), np.zeros((1, 4)))
    if d is None:
        raise ValueError(f"{what} needs the distance d (a KITTI label line: the frame's calibration)")
    sz = np.array([[w, l_, h, d]], dtype=np.float64)
    return Answers(one, np.array([names.index(cls)], np.int64), pool.box_scale.normalise(sz), sz)


def concat_answers(parts: Sequence[Answers]) -> Answers:
    """Answers one after another (e.g. one `answer_from_kitti` a sample)."""
    if not parts:
        z = np.zeros(0, np.int64)
        return Answers(z, z, np.zeros((0, 4), np.float32), np.zeros((0, 4)))
    fields = ("samples", "labels", "targets", "sizes_m")
    return Answers(*(np.concatenate([getattr(a, f) for a in parts]) for f in fields))


def read_answers(
    path: str | Path,
    expected: np.ndarray,
    pool: SampleStore,
    class_names: Sequence[str],
    background: int | None,
    data_root: str | Path | None = None,
) -> Answers:
    """Parse and validate a person's answers for the pending batch ``expected`` (K,) pool indices.

    path: a CSV (``sample,class,w,l,h,d`` in metres, or ``sample,kitti_label``), a JSON list of such
    mappings, or a folder of KITTI label files ``<sample>.txt`` (one line each: the file flow's
    ``label_2`` after a 3D tool edited it). Every answer goes through the checks of `answer_from_kitti`
    (`object_answer`); KITTI lines take d from the frame's calibration under ``data_root``.

    Every expected sample must be answered exactly once; a bad answer, an unknown or missing sample
    is a ValueError naming the file and line, and nothing is applied. Returns the answers in the
    order of ``expected``.
    """
    from kitti import paper_class

    path = Path(path)
    lines = _answer_rows(path)
    names = list(class_names)
    expected = np.asarray(expected, dtype=np.int64)
    want = set(expected.tolist())
    calibs: dict[str, Calibration] = {}

    def calib_of(s: int) -> Calibration:
        if data_root is None or not Path(data_root).is_dir():
            raise ValueError("a KITTI label line needs the run's data folder (calibration) to give d")
        from kitti import KittiDataset

        fid = str(pool.table[s]["frame_id"])
        if fid not in calibs:
            calibs[fid] = KittiDataset(data_root).calib(fid)
        return calibs[fid]

    templates = _export_templates(path)
    got: dict[int, Answers] = {}
    for where, row in lines:
        if not isinstance(row, dict):
            raise ValueError(f"{where}: expected a mapping with 'sample'")
        s = sample_id(row.get("sample", ""))
        if s is None:
            raise ValueError(f"{where}: sample {str(row.get('sample'))[:40]!r} is not an integer")
        if s not in want:
            raise ValueError(f"{where}: sample {s} is not in the pending batch")
        if s in got:
            raise ValueError(f"{where}: sample {s} answered twice")
        kline = str(row.get("kitti_label") or "").strip()
        if kline and " ".join(kline.split()) == templates.get(s):
            raise ValueError(
                f"{where}: sample {s} still holds its exported template (a guess): correct the box, "
                f"or write {BACKGROUND_ANSWER} where there is no object"
            )
        try:
            if kline:
                calib = None if kline.split()[0] in BACKGROUND_TYPES else calib_of(s)
                got[s] = answer_from_kitti(kline, s, pool, names, background, calib)
            else:
                got[s] = _csv_answer(row, s, pool, names, background, paper_class)
        except ValueError as e:
            raise ValueError(f"{where}: {e}") from None
    missing = [s for s in expected.tolist() if s not in got]
    if missing:
        raise ValueError(
            f"{path}: {len(missing)} sample(s) of the batch not answered: {missing[:10]}"
            + (" ..." if len(missing) > 10 else "")
        )
    return concat_answers([got[s] for s in expected.tolist()])


def committed_answers(
    ledger: Ledger,
    path: str | Path,
    pool: SampleStore,
    class_names: Sequence[str],
    background: int | None,
    data_root: str | Path | None = None,
) -> int | None:
    """The finished step whose batch the answers at ``path`` answer with just what ``ledger`` holds (an
    import given again after it committed, e.g. after ``kill -9`` before it said so), or None where they
    answer no batch of the last finished step (`read_answers` refuses them for it).

    Answers of that batch that differ from the ledger's are a ValueError saying how many: a committed
    step is never changed."""
    last = ledger.last_step()
    if last is None:
        return None
    samples, _labels, lstep = ledger.labelled()
    batch = samples[lstep == last]
    try:
        answers = read_answers(path, batch, pool, class_names, background, data_root)
    except ValueError:
        return None
    have = ledger.answers()
    differ = [s for s, row in answers.as_rows().items() if not _same_answer(row, have.get(s))]
    if differ:
        raise ValueError(
            f"{path}: step {last} is already in the ledger with other answers for {len(differ)} of its "
            f"{len(batch)} samples (e.g. sample {differ[0]}); a committed step is not changed"
        )
    return int(last)


def _same_answer(a: tuple[Any, ...], b: tuple[Any, ...] | None) -> bool:
    """Whether two (label, w, l, h, d) rows are the same answer (NaN and None: a size not given)."""
    if b is None or int(a[0]) != int(b[0]):
        return False
    for x, y in zip(a[1:], b[1:]):
        x, y = (np.nan if v is None else float(v) for v in (x, y))
        if not (np.isnan(x) and np.isnan(y) or np.isclose(x, y, rtol=1e-9, atol=1e-9)):
            return False
    return True


def sample_id(value: Any) -> int | None:
    """A pool index from an int or a text of 1 to 12 ASCII digits (not "١٠٨", "+5" or "1_0"), else None."""
    if isinstance(value, bool):
        return None
    if isinstance(value, (int, np.integer)):
        return int(value) if value >= 0 else None
    text = str(value).strip()
    return int(text) if text.isascii() and text.isdigit() and len(text) <= 12 else None


def _export_templates(path: Path) -> dict[int, str]:
    """sample -> its exported `label_template` line, for a ``label_2`` folder of an `export_batch`."""
    manifest = path.parent / "manifest.json" if path.is_dir() else None
    if manifest is None or not manifest.is_file():
        return {}
    why = "the export's manifest tells its templates (guesses) from answers"
    try:
        data = json.loads(_text(manifest))
    except (json.JSONDecodeError, RecursionError) as e:
        raise ValueError(f"{manifest}: not valid JSON ({e}); {why}") from None
    rows = data.get("samples") if isinstance(data, dict) else None
    if not isinstance(rows, list):  # another tool's manifest beside the folder: no templates of ours
        return {}
    try:
        return {int(r["sample"]): " ".join(str(r["template"]).split()) for r in rows if r.get("template")}
    except (AttributeError, KeyError, TypeError, ValueError):
        raise ValueError(f"{manifest}: a sample row without its sample or template; {why}") from None


def _answer_rows(path: Path) -> list[tuple[str, Any]]:
    """(where, row mapping) of every answer in a CSV, a JSON list or a folder of ``<sample>.txt``."""
    if path.is_dir():
        rows = []
        for f in sorted(path.glob("*.txt")):
            body = [ln for ln in _text(f).splitlines() if ln.strip()]
            if len(body) != 1:
                raise ValueError(f"{f}: a sample's label file holds one line, this one {len(body)}")
            rows.append((f"{f}: line 1", {"sample": f.stem, "kitti_label": body[0]}))
        if not rows:
            raise ValueError(f"{path}: no <sample>.txt label files in this folder")
        return rows
    if not path.is_file():
        raise FileNotFoundError(f"{path}: answers file not found")
    if path.suffix.lower() == ".json":
        try:
            data = json.loads(_text(path))
        except json.JSONDecodeError as e:
            raise ValueError(f"{path}: not valid JSON ({e})") from None
        except RecursionError:
            raise ValueError(f"{path}: not valid JSON (nested too deeply)") from None
        items = data.get("answers", data) if isinstance(data, dict) else data
        if not isinstance(items, list):
            raise ValueError(f"{path}: expected a list of answers")
        return [(f"{path}: entry {i + 1}", it) for i, it in enumerate(items)]
    reader = csv.DictReader(io.StringIO(_text(path), newline=""))
    try:
        if reader.fieldnames is None or "sample" not in reader.fieldnames:
            raise ValueError(f"{path}: line 1: header must name the columns, at least 'sample'")
        bad_cols = sorted(set(reader.fieldnames) - set(ANSWER_COLUMNS))
        if bad_cols:
            raise ValueError(f"{path}: line 1: unknown column(s) {bad_cols}; known: {list(ANSWER_COLUMNS)}")
        return [(f"{path}: line {reader.line_num}", row) for row in reader]
    except csv.Error as e:
        raise ValueError(f"{path}: line {reader.line_num}: not a CSV row ({e})") from None


def _text(path: Path) -> str:
    """The UTF-8 text of an answers file; a binary or unreadable one is a ValueError naming it."""
    try:
        return path.read_bytes().decode("utf-8")
    except UnicodeDecodeError as e:
        raise ValueError(f"{path}: not UTF-8 text (byte {e.start}: {e.reason}), not answers") from None
    except OSError as e:
        raise ValueError(f"{path}: cannot be read ({e.strerror})") from None


def _csv_answer(
    row: dict[str, Any], s: int, pool: SampleStore, names: list[str], background: int | None, paper_class: Any
) -> Answers:
    """A ``class,w,l,h,d`` row (paper class or KITTI type; metres) -> one answer."""
    cls = str(row.get("class") or "").strip()
    if cls in names and background is not None and names.index(cls) == background:
        cls = BACKGROUND_ANSWER
    sizes: list[float | None] = []
    for k in ("w", "l", "h", "d"):
        v = str(row.get(k) if row.get(k) is not None else "").strip()
        if v == "":
            sizes.append(None)
            continue
        try:
            sizes.append(float(v))
        except ValueError:
            raise ValueError(f"{k}={v!r} is not a number") from None
    if cls in BACKGROUND_TYPES:
        if any(v is not None and v != 0 for v in sizes):
            raise ValueError(f"{BACKGROUND_ANSWER} has no box, leave w l h d empty")
        return answer_from_kitti(BACKGROUND_ANSWER, s, pool, names, background, None)
    if cls in names:
        paper = cls
    else:
        try:
            paper = paper_class(cls)
        except ValueError:
            raise ValueError(f"unknown class {cls!r}; known: {', '.join(names)}") from None
    if sizes[3] is None:
        raise ValueError(f"class {cls!r} needs all of w, l, h, d (metres)")
    return object_answer(s, cls, paper, sizes, pool, names, background)
