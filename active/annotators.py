"""Annotators: who answers a query (Alg. 1, ``dataLabel(X*, A)``).

An answer is a class id and the object's box t = (w/w_max, l/l_max, h/h_max, d/d_max) (normalised with the
pool store's normalisers; zeros for Background), w l h in metres, d the Euclidean distance in metres from
the **velodyne origin** to the 3D box centroid (the store's convention).

- `SimulatedAnnotator`: answers from the pool store's ground truth (the paper's experiments).
- `FileAnnotator`: a person. `export_batch` writes the batch (image crops with the proposal box, the depth
  and intensity maps as PNG, ``manifest.csv`` / ``manifest.json`` and an ``answers.csv`` template) and
  `read_answers` parses the filled-in file, either ``sample,class,w,l,h,d`` or ``sample,kitti_label`` (a
  KITTI label line: type, ..., h w l, x y z, ry). A bad line is a ValueError naming the file and line, and
  nothing is applied before every line is valid.
"""

from __future__ import annotations

import csv
import json
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Protocol

import numpy as np

ANSWER_COLUMNS = ("sample", "class", "w", "l", "h", "d", "kitti_label")


@dataclass(frozen=True)
class Answers:
    """samples (K,) pool indices, labels (K,) class ids, targets (K, 4) normalised t, sizes_m (K, 4) metres
    (w, l, h, d; NaN where the simulator did not need them)."""

    samples: np.ndarray
    labels: np.ndarray
    targets: np.ndarray
    sizes_m: np.ndarray

    def as_rows(self) -> dict[int, tuple[int, float, float, float, float]]:
        return {
            int(s): (int(lab), *map(float, sz)) for s, lab, sz in zip(self.samples, self.labels, self.sizes_m)
        }


class Annotator(Protocol):
    """Answers class and box for pool samples (indices into the pool store)."""

    def label(self, samples: np.ndarray) -> Answers: ...


class SimulatedAnnotator:
    """Ground truth from the pool store (``labels``, ``targets``)."""

    def __init__(self, pool: Any) -> None:
        self.pool = pool

    def label(self, samples: np.ndarray) -> Answers:
        samples = np.asarray(samples, dtype=np.int64)
        labels = np.asarray(self.pool.labels, dtype=np.int64)[samples]
        targets = np.asarray(self.pool.targets, dtype=np.float32)[samples]
        return Answers(samples, labels, targets, np.full((len(samples), 4), np.nan))


# --- the file annotator ---------------------------------------------------------------------------------


def _map_png(m: np.ndarray, path: Path, scale: int) -> None:
    import cv2

    img = np.clip(np.asarray(m, dtype=np.float32), 0.0, 1.0)
    img8 = (img * 255).astype(np.uint8)
    if scale > 1:
        img8 = cv2.resize(img8, None, fx=scale, fy=scale, interpolation=cv2.INTER_NEAREST)
    colour = cv2.applyColorMap(img8, cv2.COLORMAP_JET)
    colour[img8 == 0] = 0  # empty pixels stay black: the maps are sparse
    cv2.imwrite(str(path), colour)


def _crop_png(image_rgb: np.ndarray, box: Sequence[float], path: Path, margin: float = 0.5) -> None:
    import cv2

    h, w = image_rgb.shape[:2]
    x1, y1, x2, y2 = (float(v) for v in box)
    bw, bh = max(x2 - x1, 1.0), max(y2 - y1, 1.0)
    cx1, cy1 = int(max(0, x1 - margin * bw)), int(max(0, y1 - margin * bh))
    cx2, cy2 = int(min(w, x2 + margin * bw)), int(min(h, y2 + margin * bh))
    crop = cv2.cvtColor(image_rgb[cy1:cy2, cx1:cx2], cv2.COLOR_RGB2BGR).copy()
    cv2.rectangle(crop, (int(x1 - cx1), int(y1 - cy1)), (int(x2 - cx1), int(y2 - cy1)), (0, 255, 0), 2)
    if crop.shape[0] < 128:  # small boxes: enlarge for the person
        f = 128 / max(crop.shape[0], 1)
        crop = cv2.resize(crop, None, fx=f, fy=f, interpolation=cv2.INTER_LINEAR)
    cv2.imwrite(str(path), crop)


def export_batch(
    out_dir: str | Path,
    step: int,
    samples: np.ndarray,
    scores: np.ndarray | None,
    pool: Any,
    data_root: str | Path | None,
    class_names: Sequence[str],
) -> Path:
    """Write the batch for a person; returns the manifest path.

    Files: ``crops/<sample>.png`` (camera crop, proposal box in green; only if ``data_root`` has the image),
    ``maps/<sample>_depth.png`` and ``maps/<sample>_intensity.png`` (the frustum maps, colour-mapped, black =
    no point), ``manifest.csv`` + ``manifest.json`` (sample, frame_id, box x1 y1 x2 y2, score, files) and
    ``answers.csv`` (the template to fill in: ``sample,class,w,l,h,d,kitti_label``).
    """
    out = Path(out_dir)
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
    for k, s in enumerate(np.asarray(samples, dtype=np.int64).tolist()):
        r = table[s]
        fid = str(r["frame_id"])
        box = [float(r["x1"]), float(r["y1"]), float(r["x2"]), float(r["y2"])]
        maps = np.asarray(pool.maps[s], dtype=np.float32)
        depth_png, inten_png = out / "maps" / f"{s}_depth.png", out / "maps" / f"{s}_intensity.png"
        _map_png(maps[0], depth_png, scale)
        _map_png(maps[1], inten_png, scale)
        crop = ""
        if ds is not None:
            try:
                if fid not in images:
                    images = {fid: ds.image(fid)}  # one frame cached: batches are not sorted by frame
                _crop_png(images[fid], box, out / "crops" / f"{s}.png")
                crop = f"crops/{s}.png"
            except (FileNotFoundError, ValueError):
                crop = ""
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
            }
        )
    with open(out / "manifest.csv", "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(rows[0]) if rows else ["sample"])
        w.writeheader()
        w.writerows(rows)
    manifest = {
        "step": int(step),
        "class_names": list(class_names),
        "normalisers": dict(pool.normalisers),
        "answer_format": (
            "answers.csv: one row a sample; either class,w,l,h,d (metres; d = distance from the LiDAR to "
            "the box centre; sizes may be empty for Background) or kitti_label (a KITTI label_2 line)"
        ),
        "samples": rows,
    }
    (out / "manifest.json").write_text(json.dumps(manifest, indent=1))
    with open(out / "answers.csv", "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(ANSWER_COLUMNS)
        for r in rows:
            w.writerow([r["sample"], "", "", "", "", "", ""])
    return out / "manifest.json"


def _kitti_line_to_answer(
    line: str, frame_id: str, data_root: str | Path | None, where: str
) -> tuple[str, float, float, float, float]:
    """A KITTI label line -> (kitti type, w, l, h, d metres); d from the frame's calibration."""
    parts = line.split()
    if len(parts) not in (15, 16):
        raise ValueError(f"{where}: KITTI label line has {len(parts)} fields, expected 15 (16 with score)")
    try:
        vals = [float(p) for p in parts[1:15]]
    except ValueError:
        raise ValueError(f"{where}: KITTI label line has a non-number field") from None
    h, w, l_ = vals[7:10]
    loc = np.array(vals[10:13], dtype=np.float64)
    if data_root is None:
        raise ValueError(f"{where}: a KITTI label line needs the run's data folder (calibration) to get d")
    from kitti import KittiDataset

    calib = KittiDataset(data_root).calib(frame_id)
    centre_rect = loc - np.array([0.0, h / 2.0, 0.0])  # label location is the bottom centre, y points down
    centre_velo = calib.rect_to_velo(centre_rect[None, :])[0]
    return parts[0], w, l_, h, float(np.linalg.norm(centre_velo[:3]))


def read_answers(
    path: str | Path,
    expected: np.ndarray,
    pool: Any,
    class_names: Sequence[str],
    background: int | None,
    data_root: str | Path | None = None,
) -> Answers:
    """Parse and validate a person's answers for the pending batch ``expected`` (K,) pool indices.

    Every expected sample must be answered exactly once; unknown classes, unknown or missing samples,
    negative or missing sizes (for an object class) and malformed KITTI lines are ValueErrors naming the
    file and line. Returns the answers in the order of ``expected``.
    """
    from kitti import BACKGROUND, paper_class

    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{path}: answers file not found")
    if path.suffix.lower() == ".json":
        try:
            data = json.loads(path.read_text())
        except json.JSONDecodeError as e:
            raise ValueError(f"{path}: not valid JSON ({e})") from None
        items = data.get("answers", data) if isinstance(data, dict) else data
        if not isinstance(items, list):
            raise ValueError(f"{path}: expected a list of answers")
        lines = [(i + 1, it) for i, it in enumerate(items)]
        what = "entry"
    else:
        with open(path, newline="") as f:
            reader = csv.DictReader(f)
            if reader.fieldnames is None or "sample" not in reader.fieldnames:
                raise ValueError(f"{path}: line 1: header must name the columns, at least 'sample'")
            bad_cols = sorted(set(reader.fieldnames) - set(ANSWER_COLUMNS))
            if bad_cols:
                raise ValueError(
                    f"{path}: line 1: unknown column(s) {bad_cols}; known: {list(ANSWER_COLUMNS)}"
                )
            lines = [(reader.line_num, row) for row in reader]
        what = "line"
    names = list(class_names)
    norm = pool.normalisers
    expected = np.asarray(expected, dtype=np.int64)
    want = set(expected.tolist())
    got: dict[int, tuple[int, np.ndarray, np.ndarray]] = {}
    for lineno, row in lines:
        where = f"{path}: {what} {lineno}"
        if not isinstance(row, dict):
            raise ValueError(f"{where}: expected a mapping with 'sample'")
        try:
            s = int(str(row.get("sample", "")).strip())
        except ValueError:
            raise ValueError(f"{where}: sample {row.get('sample')!r} is not an integer") from None
        if s not in want:
            raise ValueError(f"{where}: sample {s} is not in the pending batch")
        if s in got:
            raise ValueError(f"{where}: sample {s} answered twice")
        kline = str(row.get("kitti_label") or "").strip()
        cls = str(row.get("class") or "").strip()
        if kline:
            fid = str(pool.table[s]["frame_id"])
            ktype, w, l_, h, d = _kitti_line_to_answer(kline, fid, data_root, where)
            try:
                cls = paper_class(ktype)
            except ValueError:
                raise ValueError(
                    f"{where}: unknown KITTI type {ktype!r} (DontCare cannot be an answer)"
                ) from None
            sizes: list[float | None] = [w, l_, h, d]
        else:
            raw = [str(row.get(k) if row.get(k) is not None else "").strip() for k in ("w", "l", "h", "d")]
            sizes = []
            for k, v in zip("wlhd", raw):
                if v == "":
                    sizes.append(None)
                    continue
                try:
                    sizes.append(float(v))
                except ValueError:
                    raise ValueError(f"{where}: {k}={v!r} is not a number") from None
        if cls not in names:
            raise ValueError(f"{where}: unknown class {cls!r}; known: {', '.join(names)}")
        lab = names.index(cls)
        is_bg = background is not None and lab == background
        if is_bg:
            if any(v is not None and v != 0 for v in sizes):
                raise ValueError(f"{where}: {BACKGROUND} has no box, leave w l h d empty")
            t = np.zeros(4, np.float32)
            sz = np.zeros(4)
        else:
            if any(v is None for v in sizes):
                raise ValueError(f"{where}: class {cls!r} needs all of w, l, h, d (metres)")
            if any(not np.isfinite(v) or v <= 0 for v in sizes):  # type: ignore[arg-type]
                raise ValueError(f"{where}: sizes must be positive metres, got w l h d = {sizes}")
            sz = np.asarray(sizes, dtype=np.float64)
            t = (sz / np.array([norm["w_max"], norm["l_max"], norm["h_max"], norm["d_max"]])).astype(
                np.float32
            )
        got[s] = (lab, t, sz)
    missing = [s for s in expected.tolist() if s not in got]
    if missing:
        raise ValueError(
            f"{path}: {len(missing)} sample(s) of the batch not answered: {missing[:10]}"
            + (" ..." if len(missing) > 10 else "")
        )
    labels = np.array([got[s][0] for s in expected.tolist()], dtype=np.int64)
    targets = (
        np.stack([got[s][1] for s in expected.tolist()]) if len(expected) else np.zeros((0, 4), np.float32)
    )
    sizes_m = np.stack([got[s][2] for s in expected.tolist()]) if len(expected) else np.zeros((0, 4))
    return Answers(expected, labels, targets.astype(np.float32), sizes_m)
