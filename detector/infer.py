"""Inference: class probabilities (softmax, MC-dropout samples, ensemble members) and boxes.

Shapes follow one contract (as in baal): probabilities are (N, C, S) float32 numpy arrays, S = number of
stochastic samples (1 for one deterministic pass, T for MC-dropout, E for an ensemble), so every query
function scores from one array. Boxes are the normalised t = (w/w_max, l/l_max, h/h_max, d/d_max), (N, 4).

`maps` may be a float16 memmap (a store's ``maps``): it is converted to float32 batch by batch, so a
large pool is never copied whole. MC-dropout runs the trunk (convs + pool + FC1) once per batch and the
dropout head T times, each pass's masks seeded by (seed, batch, pass) (`mask_seed`), so MC samples are
reproducible and torch's own RNG stream is left as it was. One loop (`_passes`) serves `predict`
(``detect``, ``frustal train``), `deterministic_pass` and `mc_dropout_probs` (the active loop's
estimators). ``device`` (None = ``$FRUSTAL_DEVICE``, `detector.device`): where the passes run; the model
is moved there for the call and back, the results are numpy arrays on the CPU.
"""

from __future__ import annotations

from collections.abc import Iterator, Sequence
from typing import TYPE_CHECKING

import numpy as np
import torch

from detector.box_stage import BoxStage, Frustums, predict_box3d
from detector.device import inference_batch, model_on, resolve_device, rng_devices
from detector.model import FrustumNet, decode_heading

if TYPE_CHECKING:
    from frustum.maps import MapRows


def _batches(maps: MapRows, batch_size: int) -> Iterator[torch.Tensor]:
    for i in range(0, len(maps), batch_size):
        x = maps[i : i + batch_size]
        if isinstance(x, torch.Tensor):
            yield x.float()
        else:
            yield torch.from_numpy(np.ascontiguousarray(np.asarray(x, dtype=np.float32)))


def _check(model: FrustumNet, maps: MapRows) -> None:
    cfg = getattr(model, "cfg", None)
    if cfg is None:  # a FrustumNet-like model without a config: nothing to check against
        return
    shape = tuple(maps.shape[1:])
    if shape != (cfg.in_channels, cfg.size, cfg.size):
        raise ValueError(
            f"maps are {shape} per sample, the network expects ({cfg.in_channels}, {cfg.size}, {cfg.size})"
        )


def mask_seed(seed: int, batch_index: int, t: int, t_total: int) -> int:
    """The torch seed of MC-dropout pass `t` (of `t_total`) on batch `batch_index`."""
    # One seed per (batch, pass): the dropout masks of pass t on batch b are fixed by (seed, b, t), so the
    # cached-trunk and the naive computations draw exactly the same masks.
    return (int(seed) * 1_000_003 + batch_index * t_total + t) % (2**63 - 1)


@torch.inference_mode()
def _passes(
    model: FrustumNet,
    maps: MapRows,
    deterministic: bool,
    mc_samples: int,
    seed: int,
    batch_size: int | None,
    cache_trunk: bool,
    device: str | torch.device | None,
) -> dict[str, np.ndarray]:
    """The one loop of every inference: per batch, the trunk once (``cache_trunk``), the head without
    dropout (``deterministic``) and `mc_samples` seeded dropout passes of the head."""
    _check(model, maps)
    dev = device if isinstance(device, torch.device) else resolve_device(device)
    batch_size = inference_batch(getattr(model, "cfg", None), batch_size, dev)
    # each module's mode, restored exactly afterwards; a model already in eval mode (detect's, every
    # frame) is not walked by train()/eval() twice a call
    modes = [m.training for m in model.modules()]
    if any(modes):
        model.eval()
    probs, boxes, mcp, mcb, alphas = [], [], [], [], []
    cfg = getattr(model, "cfg", None)
    with_heading = deterministic and getattr(cfg, "heading", "none") != "none"
    try:
        # the MC passes reseed torch's RNG (and the GPU's, on a GPU): the caller's stream is restored
        with torch.random.fork_rng(devices=rng_devices(dev), enabled=mc_samples > 0), model_on(model, dev):
            for b, x in enumerate(_batches(maps, batch_size)):
                x = x.to(dev)
                f = model.trunk(x) if cache_trunk or deterministic else None
                if deterministic:
                    assert f is not None  # the trunk ran: deterministic
                    logits, box = model.head(f, mc=False)
                    probs.append(torch.softmax(logits.float(), dim=1).cpu().numpy())
                    boxes.append(box.float().cpu().numpy())
                if with_heading:
                    # with_heading: the model has a config (getattr's None is for one without)
                    alphas.append(decode_heading(model.heading(f).float(), cfg).cpu().numpy())  # type: ignore[arg-type]
                if mc_samples > 0:
                    ps, bs = [], []
                    for t in range(mc_samples):
                        torch.manual_seed(mask_seed(seed, b, t, mc_samples))
                        feats = f if cache_trunk and f is not None else model.trunk(x)
                        logits, box = model.head(feats, mc=True)
                        ps.append(torch.softmax(logits.float(), dim=1))
                        bs.append(box.float())
                    mcp.append(torch.stack(ps, dim=2).cpu().numpy())
                    mcb.append(torch.stack(bs, dim=2).cpu().numpy())
    finally:
        if any(modes):
            for m, mode in zip(model.modules(), modes):
                m.training = mode
    c = model.cfg.num_classes

    def cat(parts: list[np.ndarray], shape: tuple[int, ...]) -> np.ndarray:
        return np.concatenate(parts).astype(np.float32, copy=False) if parts else np.zeros(shape, np.float32)

    out = {}
    if deterministic:
        out["probs"], out["boxes"] = cat(probs, (0, c)), cat(boxes, (0, 4))
    if with_heading:
        out["alpha"] = cat(alphas, (0,))
    if mc_samples > 0:
        out["mc_probs"] = cat(mcp, (0, c, mc_samples))
        out["mc_boxes"] = cat(mcb, (0, 4, mc_samples))
    return out


def predict(
    model: FrustumNet,
    maps: MapRows,
    mc_samples: int = 0,
    seed: int = 0,
    batch_size: int | None = None,
    device: str | torch.device | None = None,
) -> dict[str, np.ndarray]:
    """One pass over `maps` (N, 2, S, S).

    Returns ``probs`` (N, C) softmax of the deterministic pass (dropout off), ``boxes`` (N, 4) its t, and
    with `mc_samples` = T > 0 also ``mc_probs`` (N, C, T) and ``mc_boxes`` (N, 4, T) from T dropout passes
    of the head on the trunk's features, the masks of pass t on batch b seeded by (`seed`, b, t)
    (`mask_seed`): the same seed, maps and batch size give the same samples. batch_size: None =
    `detector.device.inference_batch` (512, less on the CPU for large maps). A network with a heading
    output also gives ``alpha`` (N,) radians (`detector.model.decode_heading`).
    """
    return _passes(model, maps, True, mc_samples, seed, batch_size, True, device)


def deterministic_pass(
    model: FrustumNet, maps: MapRows, batch_size: int | None = None, device: str | torch.device | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """One pass without dropout: (probs (N, C), boxes (N, 4) normalised t), float32."""
    out = _passes(model, maps, True, 0, 0, batch_size, True, device)
    return out["probs"], out["boxes"]


def mc_dropout_probs(
    model: FrustumNet,
    maps: MapRows,
    T: int,
    seed: int = 0,
    batch_size: int | None = None,
    cache_trunk: bool = True,
    device: str | torch.device | None = None,
) -> np.ndarray:
    """MC-dropout samples (N, C, T) float32 of a `FrustumNet`-like model (``trunk(x)``, ``head(f, mc)``).

    cache_trunk=True: trunk once per batch, the dropout head T times (the estimator). False: T full passes
    ``head(trunk(x), mc=True)``, the naive reference -- same masks (seeded per batch and pass), same output.
    Torch's global RNG (and the GPU's, on a GPU) is restored afterwards. batch_size: None =
    `detector.device.inference_batch` (the masks depend on it: they are seeded per batch).
    """
    return mc_dropout_samples(model, maps, T, seed, batch_size, cache_trunk, device)[0]


def mc_dropout_samples(
    model: FrustumNet,
    maps: MapRows,
    T: int,
    seed: int = 0,
    batch_size: int | None = None,
    cache_trunk: bool = True,
    device: str | torch.device | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """`mc_dropout_probs`' passes with their boxes: (probs (N, C, T), boxes (N, 4, T) normalised t), both
    float32. The boxes vary over the passes only where the box output passes the dropout layers
    (``NetConfig.box_dropout``); otherwise every pass gives the same box."""
    if T < 1:
        raise ValueError(f"MC-dropout needs T >= 1 passes, got {T}")
    out = _passes(model, maps, False, T, seed, batch_size, cache_trunk, device)
    return out["mc_probs"], out["mc_boxes"]


def predict_probs(
    model: FrustumNet,
    maps: MapRows,
    mc_samples: int = 0,
    seed: int = 0,
    batch_size: int | None = None,
    device: str | torch.device | None = None,
) -> np.ndarray:
    """(N, C, S) class probabilities: S = 1 (one pass, no dropout) or S = `mc_samples` dropout passes."""
    if mc_samples > 0:
        return mc_dropout_probs(model, maps, mc_samples, seed=seed, batch_size=batch_size, device=device)
    return deterministic_pass(model, maps, batch_size=batch_size, device=device)[0][:, :, None]


def predict_boxes(
    model: FrustumNet, maps: MapRows, batch_size: int | None = None, device: str | torch.device | None = None
) -> np.ndarray:
    """(N, 4) normalised t of the deterministic pass (dropout off)."""
    return deterministic_pass(model, maps, batch_size=batch_size, device=device)[1]


def predict_members(
    models: Sequence[FrustumNet],
    maps: MapRows,
    mc_samples: int = 0,
    seed: int = 0,
    device: str | torch.device | None = None,
    box_stage: BoxStage | None = None,
    frustums: Frustums | None = None,
    class_names: Sequence[str] | None = None,
) -> dict[str, np.ndarray]:
    """`predict` of an ensemble (`detect`'s): ``probs`` (N, C) and ``boxes`` (N, 4) are the members'
    means (a deep ensemble's prediction); with `mc_samples` = T, ``mc_probs`` (N, C, E*T) and
    ``mc_boxes`` (N, 4, E*T) hold every member's T dropout passes (member e's masks seeded by `seed` + e);
    ``alpha`` (when every member has a heading) the members' circular mean. One member = `predict` itself.

    With a `box_stage` (`detector.box_stage`) and the samples' `frustums`, the 3D box of each sample's
    predicted class (the argmax of ``probs``, named by `class_names`) comes from the stage: ``box3d``
    (N, 7) (`detector.box_stage.BOX_COLUMNS`, rectified camera frame; NaN where the class has no box) and,
    with T > 0, ``mc_box3d`` (N, 7, T) its dropout samples."""
    outs = [
        predict(m, maps, mc_samples=mc_samples, seed=seed + e, device=device) for e, m in enumerate(models)
    ]
    if len(outs) == 1:
        res = dict(outs[0])
    else:
        res = {k: np.mean([o[k] for o in outs], axis=0) for k in ("probs", "boxes")}
        if all("alpha" in o for o in outs):
            a = np.stack([o["alpha"] for o in outs])
            res["alpha"] = np.arctan2(np.sin(a).mean(0), np.cos(a).mean(0)).astype(np.float32)
        if mc_samples > 0:
            for k in ("mc_probs", "mc_boxes"):
                res[k] = np.concatenate([o[k] for o in outs], axis=2)
    if box_stage is not None:
        if frustums is None or class_names is None:
            raise ValueError("predict_members: a box stage needs the samples' frustums and class names")
        res.update(
            predict_box3d(
                box_stage, frustums, class_names, res["probs"].argmax(1), mc_samples=mc_samples, seed=seed
            )
        )
    return res
