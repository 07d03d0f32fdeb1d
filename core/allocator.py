"""Process-wide tuning of the C allocator for large, short-lived buffers.

glibc's malloc serves every block above its mmap threshold (128 KiB at first, raised as blocks are freed,
at most 32 MiB on 64-bit) with a fresh ``mmap`` and returns it with ``munmap`` when freed. A convolution at
S=100 maps with the pooling after conv 4 (the paper's layout) allocates activations of ~80 MB a batch, so
every forward and backward pass maps new pages and faults each one in: on the 2-core machine half of a
training's CPU time went to the kernel (19 M minor page faults in a 34 s run). `keep_freed_memory` makes
malloc serve such blocks from the heap and keep what is freed for the next batch.
`benchmarks/bench_allocator.py` measures it against the default allocator in the same run: training 1.64x
the samples/s at S=100 (pool after conv 4) and 1.32x at S=32, inference 1.66x at S=32 and unchanged at
S=100 (its 512-sample batches outgrow the kept heap), for 1.2-1.7x the peak memory. The outputs are the
same: a smoke grid's curves, calibration and sparsification agree to the last digit.

Only glibc has ``mallopt``; elsewhere (musl, macOS) this does nothing. ``FRUSTAL_MALLOC=default`` in the
environment leaves the allocator alone.
"""

from __future__ import annotations

import ctypes
import os

# mallopt parameters (glibc <malloc.h>)
_M_TRIM_THRESHOLD = -1
_M_MMAP_MAX = -4
TRIM_THRESHOLD = 1 << 30  # free memory above the heap's top is given back to the OS only beyond 1 GiB


def keep_freed_memory() -> bool:
    """Serve large blocks from the heap and keep freed memory in the process (glibc ``mallopt``:
    M_MMAP_MAX = 0, M_TRIM_THRESHOLD = 1 GiB). Affects later allocations of this process only; call it
    early in a command or a worker. Returns whether the allocator was changed."""
    if os.environ.get("FRUSTAL_MALLOC", "") == "default":
        return False
    try:
        mallopt = ctypes.CDLL(None).mallopt  # the C library this process already uses
    except (OSError, AttributeError):  # not glibc (no mallopt): the allocator stays as it is, said by False
        return False
    mallopt.argtypes = [ctypes.c_int, ctypes.c_int]
    mallopt.restype = ctypes.c_int
    return mallopt(_M_MMAP_MAX, 0) == 1 and mallopt(_M_TRIM_THRESHOLD, TRIM_THRESHOLD) == 1
