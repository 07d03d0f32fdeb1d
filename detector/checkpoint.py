"""Detector checkpoints: weights + NetConfig + meta (class names, normalisers, frustal version).

File format: a `torch.save` dict ``{"format": "frustal-detector", "format_version": 1, "frustal_version",
"net_config": {...}, "state_dict": {...}, "meta": {...}}``, loaded with ``weights_only=True`` (no pickled
code). A missing file is FileNotFoundError; a corrupt or foreign file is a ValueError naming the file.

A checkpoint written by any frustal version loads when this version can use it; what it cannot use is a
ValueError that names the file and which part does not fit (`INCOMPATIBLE`): the **network layout** (a
`NetConfig` key this version does not know, or weights that do not fit the config), the **class list**
(missing, or not one name per network output, or another than the caller expects) or the
**normalisers** (missing or not positive, or other than the caller expects). A `NetConfig` key added
after a checkpoint was written takes its default, which is the layout that checkpoint was trained with.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import torch

from core.io import write_atomic
from core.version import __version__
from detector.model import FrustumNet, NetConfig
from frustum.targets import BoxScale

FORMAT = "frustal-detector"
FORMAT_VERSION = 1
#: the units of the box outputs t = (w, l, h, d) / normalisers (metres, `frustum.targets.BoxScale`);
#: depth_max (the maps') may be absent
NORMALISER_KEYS = BoxScale.KEYS
INCOMPATIBLE = ("network layout", "class list", "normalisers")


def _save_to(blob: dict[str, Any], path: Path) -> None:
    with open(path, "wb") as f:
        torch.save(blob, f)


def save_checkpoint(path: str | Path, model: FrustumNet, net_cfg: NetConfig, meta: dict[str, Any]) -> None:
    """Write `model` atomically (`core.io.write_atomic`). meta should hold ``class_names``, ``background``
    and ``normalisers`` ({w_max, l_max, h_max, d_max, depth_max}); the version is added here."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    meta = dict(meta)
    meta["version"] = __version__
    blob = {
        "format": FORMAT,
        "format_version": FORMAT_VERSION,
        "frustal_version": __version__,
        "net_config": dataclasses.asdict(net_cfg),
        "state_dict": {k: v.detach().cpu().contiguous() for k, v in model.state_dict().items()},
        "meta": meta,
    }
    # through a file object: the archive's records are then not named after the temporary file, so the
    # same network gives the same bytes (the ledger's checkpoint_sha)
    write_atomic(path, lambda tmp: _save_to(blob, tmp))


def load_checkpoint(
    path: str | Path,
    class_names: Sequence[str] | None = None,
    normalisers: Mapping[str, float] | None = None,
) -> tuple[FrustumNet, dict[str, Any]]:
    """(model in eval mode, meta). meta gets ``net_config`` (the NetConfig) added.

    `class_names` / `normalisers`, when given, are what the caller's data has (a store's): a checkpoint
    with other ones is refused (only the `NORMALISER_KEYS`, and ``depth_max`` when both have it, are
    compared)."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{path}: checkpoint not found")
    try:
        blob = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as e:  # torch raises several types for truncated/garbage files
        raise ValueError(f"{path}: not a readable detector checkpoint ({type(e).__name__}: {e})") from None
    if not isinstance(blob, dict) or blob.get("format") != FORMAT:
        raise ValueError(f"{path}: not a frustal detector checkpoint (no format tag {FORMAT!r})")
    if blob.get("format_version") != FORMAT_VERSION:
        raise ValueError(f"{path}: checkpoint format {blob.get('format_version')}, expected {FORMAT_VERSION}")
    written = f"written by frustal {blob.get('frustal_version')}, this is frustal {__version__}"

    def refuse(part: str, why: str) -> ValueError:
        return ValueError(f"{path}: incompatible {part} ({written}): {why}")

    raw = blob.get("net_config")
    if not isinstance(raw, dict):
        raise refuse("network layout", "no network config")
    unknown = sorted(set(raw) - {f.name for f in dataclasses.fields(NetConfig)})
    if unknown:
        raise refuse("network layout", f"unknown NetConfig key(s) {unknown}")
    try:
        cfg = NetConfig(**raw)
    except (TypeError, ValueError) as e:
        raise refuse("network layout", f"bad network config ({e})") from None
    model = FrustumNet(cfg)
    try:
        model.load_state_dict(blob["state_dict"], strict=True)
    except (RuntimeError, KeyError) as e:
        first = (str(e).strip().splitlines() or [""])[0]
        raise refuse("network layout", f"weights do not fit the stored network config ({first})") from None
    meta = dict(blob.get("meta") or {})
    _check_classes(meta, cfg, class_names, refuse)
    _check_normalisers(meta, normalisers, refuse)
    model.eval()
    meta["net_config"] = cfg
    return model, meta


def _check_classes(meta: dict[str, Any], cfg: NetConfig, expected: Sequence[str] | None, refuse) -> None:
    names = meta.get("class_names")
    if not isinstance(names, (list, tuple)) or not all(isinstance(n, str) for n in names):
        raise refuse("class list", f"no list of class names in the checkpoint (got {names!r})")
    if len(names) != cfg.num_classes:
        raise refuse("class list", f"{len(names)} class names {list(names)} for {cfg.num_classes} outputs")
    bg = meta.get("background")
    if bg is not None and not (isinstance(bg, int) and 0 <= bg < len(names)):
        raise refuse("class list", f"background index {bg!r} is not one of the {len(names)} classes")
    if expected is not None and list(names) != list(expected):
        raise refuse("class list", f"the checkpoint has {list(names)}, the data {list(expected)}")


def _check_normalisers(meta: dict[str, Any], expected: Mapping[str, float] | None, refuse) -> None:
    norm: Any = meta.get("normalisers")
    try:  # a mapping with every key, each a positive finite number
        BoxScale.from_mapping(norm, "the checkpoint's normalisers")
    except ValueError as e:
        raise refuse("normalisers", str(e)) from None
    if expected is not None:
        keys = [*NORMALISER_KEYS, *(["depth_max"] if "depth_max" in norm and "depth_max" in expected else [])]
        differ = [k for k in keys if float(norm[k]) != float(expected[k])]
        if differ:
            got = {k: norm[k] for k in differ}
            want = {k: expected[k] for k in differ}
            raise refuse("normalisers", f"the checkpoint has {got}, the data {want}")
