"""Where the ConvNet trains and predicts: the CPU or a CUDA GPU.

One process-wide choice, the environment variable ``FRUSTAL_DEVICE`` (``auto``, ``cpu``, ``cuda`` or
``cuda:N``; unset = ``auto``: the first CUDA GPU when torch sees one, else the CPU). The commands that
train or predict (``frustal train``, ``frustal active``, ``detect``) set it from ``--device``, so the worker
processes they spawn (grid cells, ensemble members) inherit it. Functions that take ``device=None`` use it.

Data stay on the CPU (stores, memmaps, numpy); each batch is copied to the device and the results back.
Networks come back from training on the CPU, so checkpoints load anywhere and the rest of the code never
sees a device tensor.
"""

from __future__ import annotations

import contextlib
import os
from collections.abc import Iterator
from typing import TYPE_CHECKING

if TYPE_CHECKING:  # torch is imported by the functions that need it: `--device` parsing stays light
    import argparse

    import torch

    from detector.model import NetConfig

ENV = "FRUSTAL_DEVICE"
CHOICES = ("auto", "cpu", "cuda", "cuda:N")


def resolve_device(spec: str | None = None) -> torch.device:
    """The torch device for `spec` (None: ``$FRUSTAL_DEVICE``, else ``auto``).

    Raises ValueError for an unknown spec, or for ``cuda`` when torch has no usable GPU (a CPU build of
    torch, no driver, or a GPU index out of range), naming what torch reports.
    """
    import torch

    s = (spec if spec is not None else os.environ.get(ENV, "") or "auto").strip().lower()
    if s == "auto":
        return torch.device("cuda") if torch.cuda.is_available() else torch.device("cpu")
    if s == "cpu":
        return torch.device("cpu")
    if s == "cuda" or s.startswith("cuda:"):
        idx = s.partition(":")[2]
        if idx and not idx.isdigit():
            raise ValueError(f"device {s!r}: the GPU index must be a number (cuda:0, cuda:1, ...)")
        if not torch.cuda.is_available():
            raise ValueError(
                f"device {s!r} requested, but torch {torch.__version__} sees no CUDA GPU "
                f"(built with CUDA: {torch.version.cuda or 'no'}); use --device cpu or auto"
            )
        n = torch.cuda.device_count()
        if idx and int(idx) >= n:
            raise ValueError(f"device {s!r}: torch sees {n} CUDA GPU(s), cuda:0..cuda:{n - 1}")
        return torch.device(s)
    where = "" if spec is not None else f" (from ${ENV})"
    raise ValueError(f"unknown device {s!r}{where}; choose one of {', '.join(CHOICES)}")


def set_default_device(spec: str) -> torch.device:
    """Check `spec` and make it this process's (and its future children's) device: ``$FRUSTAL_DEVICE``."""
    dev = resolve_device(spec)
    os.environ[ENV] = spec.strip().lower()
    return dev


@contextlib.contextmanager
def model_on(model: torch.nn.Module, device: torch.device) -> Iterator[torch.nn.Module]:
    """`model` moved to `device` for the block and back to the CPU after it (a no-op on the CPU).
    ``Module.to`` works in place, so callers keep holding a CPU model."""
    if device.type == "cpu":
        yield model
        return
    model.to(device)
    try:
        yield model
    finally:
        model.to("cpu")


def rng_devices(device: torch.device) -> list[int]:
    """The CUDA devices whose RNG `torch.random.fork_rng` must save and restore for work on `device`."""
    import torch

    if device.type != "cuda":
        return []
    return [device.index if device.index is not None else torch.cuda.current_device()]


def add_device_argument(parser: argparse.ArgumentParser | argparse._ArgumentGroup) -> None:
    """``--device`` for a command that trains or predicts (argparse parser or group)."""
    parser.add_argument(
        "--device",
        default=None,
        metavar="auto|cpu|cuda[:N]",
        help=f"where the ConvNet trains and predicts (default: ${ENV}, else auto: a CUDA GPU when torch sees "
        "one, else the CPU)",
    )


def apply_device_argument(spec: str | None) -> torch.device:
    """The device of a command's ``--device`` value (None: ``$FRUSTAL_DEVICE`` / auto), checked, and made
    the default of this process and its workers."""
    return resolve_device(None) if spec is None else set_default_device(spec)


#: The largest activation (bytes) one CPU batch may hold in a pass without gradients. Above glibc's kept heap
#: every batch maps its buffers afresh and faults them in, even with `core.allocator`'s tuning, and the
#: page faults cost more than the larger batch saves (benchmarks/README.md, "CPU inference batch").
CPU_ACTIVATION_BUDGET = 64 * 2**20
DEFAULT_INFERENCE_BATCH = 512


def cpu_batch_cap(net_cfg: NetConfig | None, batch_size: int, device: torch.device) -> int:
    """`batch_size`, on the CPU cut so that a conv layer's output for the batch (channels x S x S float32)
    fits `CPU_ACTIVATION_BUDGET` (elsewhere, or without a net config, unchanged)."""
    if device.type != "cpu" or net_cfg is None:
        return int(batch_size)
    per_sample = 4 * int(getattr(net_cfg, "channels", 32)) * int(getattr(net_cfg, "size", 32)) ** 2
    return max(1, min(int(batch_size), CPU_ACTIVATION_BUDGET // per_sample))


def inference_batch(net_cfg: NetConfig | None, batch_size: int | None, device: torch.device) -> int:
    """The batch of an inference pass: `batch_size` when given; else `DEFAULT_INFERENCE_BATCH`, cut on the
    CPU by `cpu_batch_cap`. S=32 networks keep 512; the paper's S=100 gets 52."""
    if batch_size is not None:
        return int(batch_size)
    return cpu_batch_cap(net_cfg, DEFAULT_INFERENCE_BATCH, device)
