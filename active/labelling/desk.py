"""The labelling desk of one ledger: what the page shows and what it writes (no web here).

A person answers the pending batch of a run (`ActiveRun.pending_batch`, a run whose annotator is a
`PersonAnnotator`) one sample at a time.
Each answer is a 3D box in the **velodyne frame** (centre x y z = the box's 3D centroid in metres, w l h
metres, yaw radians about z, 0 = along +x) and a KITTI type; the desk turns it into a KITTI label line
(rectified camera frame, with the frame's calibration) and checks it with `answer_from_kitti`, the check
the file flow uses too, so the store's target t = (w, l, h, d) follows by its conventions (d: metres from
the velodyne origin to the 3D centroid).

Every answer is written atomically on submit to ``RUN/labelling/<strategy>__r<r>/step_NNN/<sample>.json``
(with the times it was shown and submitted), so a killed server or a closed page loses at most the
sample on screen. When every sample of the batch is answered, `LabelDesk.complete` commits the batch in
one ledger transaction (`ActiveRun.answer_batch`, with the seconds per sample), which trains the step, and
takes the next step's pending batch (unless the run has all its steps).

"Skip" is an answer too: the sample is left out of the step and stays unlabelled in the pool (a later
query may draw it again). Background answers enter the ledger as the run's Background class.
"""

from __future__ import annotations

import json
import math
import time
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from active.annotators import answer_from_kitti, concat_answers, crop_with_box
from core.io import write_json
from kitti import BACKGROUND, KITTI_TYPES, paper_class
from kitti.classes import MEAN_LWH, RESULT_TYPE_OF

if TYPE_CHECKING:
    from active.loop import ActiveRun, PendingBatch

SKIP = "Skip"


def mean_wlh(paper_class_name: str) -> tuple[float, float, float]:
    """(w, l, h) metres: the mean size of a paper class's result type (`kitti.classes.MEAN_LWH`), the
    prefill of a step without a network yet (step 0) or of a box the network predicts as Background."""
    l_, w, h = MEAN_LWH[RESULT_TYPE_OF.get(paper_class_name, "Misc")]
    return w, l_, h


BOX_KEYS = ("x", "y", "z", "w", "l", "h", "yaw")
BOX_LIMITS = {"x": 1000.0, "y": 1000.0, "z": 1000.0, "w": 100.0, "l": 100.0, "h": 100.0, "yaw": 1000.0}
"""The largest magnitude of each box value the page may send (metres, radians): physical bounds far
beyond any object, before the plausibility checks against the sample (`active.plausibility`)."""


@dataclass(frozen=True)
class VeloBox:
    """A 3D box in the velodyne frame: centroid x y z (m), sizes w l h (m), yaw (rad about z, 0 = +x;
    l lies along the heading)."""

    x: float
    y: float
    z: float
    w: float
    l: float  # noqa: E741 (KITTI's name)
    h: float
    yaw: float

    @staticmethod
    def from_dict(d: Any) -> VeloBox:
        """From the page's JSON; a missing key, a value that is not a finite number or one outside
        `BOX_LIMITS` is a ValueError."""
        if not isinstance(d, dict):
            raise ValueError("the answer has no box")
        vals = []
        for k in BOX_KEYS:
            v = d.get(k)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
                raise ValueError(f"box {k} must be a finite number, got {str(v)[:40]!r}")
            if abs(v) > BOX_LIMITS[k]:
                raise ValueError(f"box {k} = {str(v)[:20]} is outside +-{BOX_LIMITS[k]:g}")
            vals.append(float(v))
        return VeloBox(*vals)

    def as_dict(self) -> dict[str, float]:
        return {k: float(getattr(self, k)) for k in BOX_KEYS}


def kitti_line(kitti_type: str, box: VeloBox, box2d: np.ndarray, calib: Any) -> str:
    """The KITTI label line of ``box`` (velodyne frame) in the rectified camera frame of ``calib``.

    location: the bottom centre (the centroid lowered by h/2; rect y points down); rotation_y: the angle
    about rect y of the box's l axis, which maps to rect (cos ry, 0, -sin ry) (`kitti.box3d_corners`);
    alpha: rotation_y less the ray's angle. box2d (4,) x1 y1 x2 y2 pixels (the proposal). Truncation and
    occlusion are unknown to the person: written 0.
    """
    centre = calib.velo_to_rect(np.array([[box.x, box.y, box.z]]))[0]
    heading = calib.T_rect_from_velo[:3, :3] @ np.array([math.cos(box.yaw), math.sin(box.yaw), 0.0])
    ry = math.atan2(-heading[2], heading[0])
    loc = centre + np.array([0.0, box.h / 2.0, 0.0])
    alpha = (ry - math.atan2(loc[0], loc[2]) + math.pi) % (2 * math.pi) - math.pi
    x1, y1, x2, y2 = (float(v) for v in box2d)
    return (
        f"{kitti_type} 0.00 0 {alpha:.4f} {x1:.2f} {y1:.2f} {x2:.2f} {y2:.2f} "
        f"{box.h:.4f} {box.w:.4f} {box.l:.4f} {loc[0]:.4f} {loc[1]:.4f} {loc[2]:.4f} {ry:.4f}"
    )


def background_line(box2d: np.ndarray) -> str:
    """A Background answer as a KITTI line (DontCare's placeholder values, the type Background)."""
    x1, y1, x2, y2 = (float(v) for v in box2d)
    return f"{BACKGROUND} -1 -1 -10 {x1:.2f} {y1:.2f} {x2:.2f} {y2:.2f} -1 -1 -1 -1000 -1000 -1000 -10"


def _shipped_box_stage() -> Any:
    """The shipped box stage (`detector.pipeline.DEFAULT_BOX_STAGE`) for the prefill, None where it is not
    installed."""
    from detector.pipeline import DEFAULT_BOX_STAGE

    if not DEFAULT_BOX_STAGE.is_file():
        return None
    from detector.box_stage import load_box_stage

    return load_box_stage(DEFAULT_BOX_STAGE)


def desk_dir(run_dir: str | Path, run_name: str) -> Path:
    """Where the answers of one ledger are kept: ``RUN/labelling/<strategy>__r<r>/``."""
    return Path(run_dir) / "labelling" / run_name


def _now() -> str:
    return time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())


class LabelDesk:
    """The pending batch of ``run`` (an `ActiveRun` a person labels: `ActiveRun.pending_batch`, which
    refuses any other) and its answers.

    data_root: the KITTI-layout folder of the run's frames (calibration and images). Not thread-safe:
    one thread calls it (the server keeps one worker thread for it).
    """

    def __init__(self, run: ActiveRun, data_root: str | Path | None) -> None:
        if data_root is None or not Path(data_root).is_dir():
            raise ValueError(
                f"{run.run_dir}: the labelling page needs the run's data folder (calibration, images); "
                f"not found: {data_root} (give it with --data)"
            )
        from kitti import KittiDataset

        self.run = run
        self.pool = run.pool
        self.dataset = KittiDataset(data_root)
        self.root = desk_dir(run.run_dir, run.name)
        self.class_names = list(run.class_names)
        self.background_name = None if run.background is None else self.class_names[run.background]
        self.types = self._types()
        self._calib: dict[str, Any] = {}
        self._image: tuple[str, np.ndarray] | None = None
        self._crops: dict[int, tuple[bytes, tuple[float, float, float]]] = {}
        self._answers: dict[int, dict[str, Any]] | None = None
        self._shown: dict[int, float] = {}
        self._undone: dict[int, dict[str, Any]] = {}
        self._prefill: dict[int, dict[str, Any]] = {}
        self._pending: PendingBatch | None = None
        self._stage: Any = _shipped_box_stage()
        self.step: int | None = None
        self.batch = np.zeros(0, np.int64)
        self.scores: np.ndarray | None = None
        self.refresh()

    # --- the batch ----------------------------------------------------------------------------------------

    def _types(self) -> dict[str, str]:
        """KITTI type -> the run's class it answers (types of paper classes the run does not learn count as
        its Background, as in the second setting's stores; without a Background they are not offered)."""
        out = {}
        for t in KITTI_TYPES:
            c = paper_class(t)
            if c in self.class_names:
                out[t] = c
            elif self.background_name is not None:
                out[t] = self.background_name
        if self.background_name is not None:
            out[BACKGROUND] = self.background_name
        return out

    @property
    def finished(self) -> bool:
        return self.step is None

    def refresh(self) -> None:
        """Take the run's pending batch (`ActiveRun.pending_batch`: the ledger's, or the next step's drawn
        now); none when the run is finished."""
        self._pending = pend = self.run.pending_batch()
        if pend is None:
            self.step, self.batch, self.scores = None, np.zeros(0, np.int64), None
            return
        self.step, self.batch, self.scores = pend.step, pend.samples, pend.pool_scores
        self._prefill = {}
        self._shown = {}
        self._undone = {}
        self._crops = {}
        self._answers = None

    def step_dir(self, step: int) -> Path:
        return self.root / f"step_{int(step):03d}"

    def answers(self) -> dict[int, dict[str, Any]]:
        """The saved answers of the pending batch: sample -> record (in the batch's order). Read from disk
        once a batch (the files are the truth after a restart), then kept up to date in memory."""
        if self.step is None:
            return {}
        if self._answers is None:
            folder = self.step_dir(self.step)
            self._answers = {}
            for s in self.batch.tolist():
                p = folder / f"{int(s)}.json"
                if p.is_file():
                    self._answers[int(s)] = json.loads(p.read_text())
        return {s: self._answers[s] for s in self.batch.tolist() if s in self._answers}

    def current(self, answers: dict[int, dict[str, Any]] | None = None) -> int | None:
        """The first sample of the batch without an answer (None when all are answered)."""
        answers = self.answers() if answers is None else answers
        for s in self.batch.tolist():
            if int(s) not in answers:
                return int(s)
        return None

    def check_sample(self, sample: Any) -> int:
        """``sample`` as a pool index of the pending batch, else a ValueError the page shows."""
        if self.step is None:
            raise ValueError("the run is finished: nothing is pending")
        if isinstance(sample, bool) or not isinstance(sample, (int, str)):
            raise ValueError(f"sample must be an integer, got {sample!r}")
        text = str(sample).strip()
        if not (text.isascii() and text.isdigit()) or len(text) > 12:  # "١٠٨" is not sample 108
            raise ValueError(f"sample must be an integer, got {str(sample)[:40]!r}")
        s = int(text)
        if s not in set(self.batch.tolist()):
            raise ValueError(f"sample {s} is not in the pending batch (step {self.step})")
        return s

    def state(self) -> dict[str, Any]:
        """What the page needs to go on: step, counter, the earlier answers, the sample to show."""
        if self.step is None:
            last = self.run.ledger.last_step()
            return {"finished": True, "last_step": last, "run": self.run.name}
        answers = self.answers()
        return {
            "finished": False,
            "run": self.run.name,
            "step": self.step,
            "n": len(self.batch),
            "answered": len(answers),
            "current": self.current(answers),
            "batch": [int(s) for s in self.batch.tolist()],
            "answers": [
                {k: r.get(k) for k in ("sample", "type", "class", "w", "l", "h", "d", "seconds")}
                for r in answers.values()
            ],
            "types": self.types,
            "mean_lwh": {t: list(MEAN_LWH[t]) for t in self.types if t in MEAN_LWH},
            "classes": self.class_names,
            "background": self.background_name,
        }

    # --- one sample's view ---------------------------------------------------------------------------------

    def calib(self, frame_id: str) -> Any:
        if frame_id not in self._calib:
            self._calib[frame_id] = self.dataset.calib(frame_id)
        return self._calib[frame_id]

    def points(self, sample: int) -> np.ndarray:
        """(N, 4) float32 frustum points of ``sample``: velodyne x y z (m) + intensity."""
        return np.ascontiguousarray(self.pool.frustum_points(int(sample)), dtype=np.float32)

    def crop_png(self, sample: int) -> tuple[bytes, tuple[float, float, float]]:
        """(PNG bytes of the camera crop with the proposal box, (x0, y0, scale): crop pixel = (image pixel
        - (x0, y0)) * scale)."""
        import cv2

        if sample in self._crops:  # the page asks for it once with the item, once as the image
            return self._crops[sample]
        fid = str(self.pool.table[sample]["frame_id"])
        if self._image is None or self._image[0] != fid:
            self._image = (fid, self.dataset.image(fid))  # one frame kept: batches are not sorted by frame
        crop, where = crop_with_box(self._image[1], self._box2d(sample))
        ok, buf = cv2.imencode(".png", crop, [cv2.IMWRITE_PNG_COMPRESSION, 1])
        if not ok:
            raise RuntimeError(f"sample {sample}: the crop could not be encoded")
        self._crops[sample] = (buf.tobytes(), where)
        return self._crops[sample]

    def _box2d(self, sample: int) -> np.ndarray:
        r = self.pool.table[sample]
        return np.array([r["x1"], r["y1"], r["x2"], r["y2"]], dtype=np.float64)

    def _ray(self, sample: int, calib: Any, distance: np.ndarray) -> np.ndarray:
        """(K,3) velodyne points at ``distance`` (K,) m on the ray through the proposal box's centre."""
        from detector.pipeline import ray_points_velo

        b = self._box2d(sample)
        uv = np.array([[(b[0] + b[2]) / 2, (b[1] + b[3]) / 2]])
        rect = ray_points_velo(calib, np.repeat(uv, len(distance), 0), distance)
        return calib.rect_to_velo(rect)

    def _predictions(self) -> None:
        """The current network's class and box for every sample of the batch (once a batch)."""
        step = self.step
        names, scale = self.class_names, self.pool.box_scale.scale
        probs = boxes = None
        if step is not None and step > 0:
            from active.loop import IndexedMaps

            pred = self.run.estimator_for(step - 1).predict(IndexedMaps(self.pool.maps, self.batch))
            probs = pred.extra_probs if pred.extra_probs is not None else pred.fair_probs
            boxes = pred.extra_boxes if pred.extra_boxes is not None else pred.fair_boxes
        objects = [c for c in names if c != self.background_name]
        for k, s in enumerate(self.batch.tolist()):
            if probs is not None and boxes is not None:
                c = int(np.argmax(probs[k]))
                cls, prob = names[c], float(probs[k, c])
                obj = cls if cls != self.background_name else objects[int(np.argmax(np.delete(probs[k], c)))]
                wlhd = np.clip(boxes[k].astype(np.float64), 0.0, None) * scale
                if cls == self.background_name or not np.all(wlhd[:3] > 0):
                    wlhd[:3] = mean_wlh(obj)
            else:
                cls, prob, obj = objects[0], None, objects[0]
                wlhd = np.array([*mean_wlh(obj), 0.0])
            self._prefill[int(s)] = {"class": cls, "object_class": obj, "prob": prob, "wlhd": wlhd}

    def item(self, sample: Any) -> dict[str, Any]:
        """One sample's view data (JSON types): its place in the batch, frame, proposal, the camera matrix
        of the crop (velodyne -> crop pixels, 3x4), the prefilled box (velodyne frame) and type, and its
        saved answer if any. Marks the sample shown (the labelling time runs from its first showing)."""
        s = self.check_sample(sample)
        if not self._prefill:
            self._predictions()
        row = self.pool.table[s]
        fid = str(row["frame_id"])
        calib = self.calib(fid)
        pf = self._prefill[s]
        wlhd = pf["wlhd"]
        d = float(wlhd[3])
        if not d > 0:
            # no network yet: the frustum points' median distance (mostly the object's near surface) plus
            # half the box's mean depth across w and l
            pts = self.points(s)
            near = float(np.median(np.linalg.norm(pts[:, :3], axis=1))) if len(pts) else 15.0
            d = near + (wlhd[0] + wlhd[1]) / 4
        centre = self._ray(s, calib, np.array([d, d + 1.0]))
        ray = centre[1] - centre[0]
        ptype = RESULT_TYPE_OF.get(pf["object_class"], KITTI_TYPES[0])
        box = VeloBox(*map(float, centre[0]), *map(float, wlhd[:3]), 0.0)
        staged = None
        if self._stage is not None and pf["class"] != self.background_name:
            from active.labelling.boxes import stage_prefill

            # the box stage's box from the frustum's points: the page's box is the first thing a person
            # corrects, so the better it is the fewer seconds a label costs
            staged = stage_prefill(self._stage, self.points(s), self._box2d(s), pf["object_class"], calib)
        if staged is not None:
            box = VeloBox(*map(float, staged[0]), *map(float, staged[1]), float(staged[2]))
        prefill = {
            "type": BACKGROUND if pf["class"] == self.background_name else ptype,
            "class": pf["class"],
            "prob": pf["prob"],
            "box": box.as_dict(),
            "box_source": "box stage" if staged is not None else "network",
        }
        answers = self.answers()
        saved = answers.get(s) or self._undone.get(s)
        if s not in answers:
            self._shown.setdefault(s, time.time())
        to_crop = None
        try:
            _png, (x0, y0, f) = self.crop_png(s)
            crop_from_image = np.array([[f, 0, -f * x0], [0, f, -f * y0], [0, 0, 1]])
            to_crop = crop_from_image @ calib.P2 @ calib.T_rect_from_velo
        except (FileNotFoundError, ValueError):  # no image or a bad one: the views work; /api/crop says why
            pass
        return {
            "sample": s,
            "step": self.step,
            "index": int(np.flatnonzero(self.batch == s)[0]),
            "n": len(self.batch),
            "frame_id": fid,
            "box2d": [float(v) for v in self._box2d(s)],
            "proposal_score": float(row["score"]),
            "query_score": None
            if self.scores is None or not np.isfinite(self.scores[s])
            else float(self.scores[s]),
            "ray": [float(ray[0]), float(ray[1])],
            "velo_to_crop": None if to_crop is None else to_crop.tolist(),
            "prefill": prefill,
            "answer": saved,
            "answered": s in answers,
        }

    # --- answers -------------------------------------------------------------------------------------------

    def submit(self, step: Any, sample: Any, kitti_type: Any, box: Any) -> dict[str, Any]:
        """Check and save one answer. kitti_type: a KITTI type, ``Background`` or ``Skip``; box: the
        `VeloBox` keys (ignored for Background and Skip). Returns the saved record. Raises ValueError with
        a message for the person, and writes nothing, on a bad answer."""
        if self.step is None:
            raise ValueError("the run is finished: nothing is pending")
        if isinstance(step, bool) or not isinstance(step, int):
            raise ValueError(f"step must be an integer, got {step!r}")
        if step != self.step:
            done = self.run.ledger.finished_steps()
            if step in done:
                raise ValueError(f"step {step} is already committed; the pending batch is step {self.step}")
            raise ValueError(f"step {step} is not pending; the pending batch is step {self.step}")
        s = self.check_sample(sample)
        if not isinstance(kitti_type, str) or (kitti_type not in self.types and kitti_type != SKIP):
            shown = str(kitti_type)[:40]
            raise ValueError(f"unknown class {shown!r}; this run takes {', '.join([*self.types, SKIP])}")
        fid = str(self.pool.table[s]["frame_id"])
        calib = self.calib(fid)
        record: dict[str, Any] = {"sample": s, "step": step, "frame_id": fid, "type": kitti_type}
        if kitti_type == SKIP:
            answers = self.answers()
            others = [r for k, r in answers.items() if k != s]
            if len(others) == len(self.batch) - 1 and all(r["type"] == SKIP for r in others):
                raise ValueError("every sample of the batch would be skipped: answer at least one")
            record.update({"class": None, "kitti_label": None, "box": None})
        else:
            vbox = None if kitti_type == BACKGROUND else VeloBox.from_dict(box)
            line = (
                background_line(self._box2d(s))
                if vbox is None
                else kitti_line(kitti_type, vbox, self._box2d(s), calib)
            )
            ans = answer_from_kitti(line, s, self.pool, self.class_names, self.background_name, calib)
            w, l_, h, d = (None if not math.isfinite(v) else round(float(v), 4) for v in ans.sizes_m[0])
            record.update(
                {
                    "class": self.class_names[int(ans.labels[0])],
                    "kitti_label": line,
                    "box": None if vbox is None else vbox.as_dict(),
                    "w": w,
                    "l": l_,
                    "h": h,
                    "d": d,
                }
            )
        now = time.time()
        path = self.step_dir(step) / f"{s}.json"
        before = json.loads(path.read_text()).get("seconds", 0.0) if path.is_file() else 0.0
        shown = self._shown.pop(s, now)
        record.update(
            {
                "shown_at": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime(shown)),
                "submitted_at": _now(),
                "submitted_unix": now,
                # an answer changed later adds the new look's time: the person spent both
                "seconds": round(float(before) + max(0.0, now - shown), 3),
            }
        )
        write_json(path, record, within=self.run.run_dir)  # no link below the run folder is followed
        self.answers()  # the cache is loaded; it takes the record once its file is in place
        assert self._answers is not None
        self._answers[s] = record
        self._undone.pop(s, None)
        return record

    def fit(self, sample: Any, box: Any) -> dict[str, float]:
        """The page's box (`VeloBox` keys) fitted to the sample's frustum points (`frustum.boxfit`: its size
        kept, the yaw within 30 degrees, the visible edges on the points) -> the fitted box's keys."""
        from active.labelling.boxes import fit_to_points

        s = self.check_sample(sample)
        b = VeloBox.from_dict(box)
        calib = self.calib(str(self.pool.table[s]["frame_id"]))
        c, wlh, yaw = fit_to_points(
            np.array([b.x, b.y, b.z]), np.array([b.w, b.l, b.h]), b.yaw, self.points(s), calib
        )
        return VeloBox(*map(float, c), *map(float, wlh), float(yaw)).as_dict()

    def undo(self) -> int | None:
        """Take back the batch's latest answer (its file removed); returns its sample, or None if none.
        The page shows that sample again with the taken-back answer filled in."""
        answers = self.answers()
        if not answers:
            return None
        s, rec = max(answers.items(), key=lambda kv: kv[1].get("submitted_unix", 0.0))
        self._undone[s] = rec
        (self.step_dir(rec["step"]) / f"{s}.json").unlink()
        assert self._answers is not None
        self._answers.pop(s, None)
        # the time already spent stays counted when the answer comes back
        self._shown[s] = time.time() - float(rec.get("seconds", 0.0))
        return s

    def complete_ready(self) -> bool:
        return self.step is not None and len(self.answers()) == len(self.batch)

    def complete(self) -> dict[str, Any]:
        """Commit the fully answered batch (one ledger transaction; trains the step) and draw the next
        batch. Returns the step's row. The answers are checked again (a file edited by hand)."""
        if not self.complete_ready():
            raise ValueError("the batch is not fully answered")
        assert self._pending is not None
        recs = [r for r in self.answers().values() if r["type"] != SKIP]
        if not recs:
            raise ValueError("every sample of the batch was skipped: answer at least one")
        parts = [
            answer_from_kitti(
                r["kitti_label"],
                int(r["sample"]),
                self.pool,
                self.class_names,
                self.background_name,
                self.calib(str(r["frame_id"])),
            )
            for r in recs
        ]
        answers = concat_answers(parts)
        seconds = np.array([float(r.get("seconds", 0.0)) for r in recs])
        row = self.run.answer_batch(self._pending, answers, label_seconds=seconds)
        self.refresh()
        return row
