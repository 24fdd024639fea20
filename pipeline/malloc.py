"""glibc malloc tuning for stages that cycle through large tensors: the reward stage's attention
maps (~150 MB per tensor at the quick shapes, allocated and freed several times per step), and the
activations that every IQL, IPL and SAC update allocates and frees again (1-3 MB each at batch 256 x
256 units x 5-10 members; the policy and IPL stages call it too).

glibc serves every block over its mmap threshold (at most 32 MB) with a fresh ``mmap`` and returns
it with ``munmap`` on free, so each step page-faults its large tensors in again: measured on a
10-epoch reward stage, 26 of its 63 s were system time. Serving them from the heap and keeping
freed memory for reuse (``M_MMAP_MAX = 0``, trimming only past 2 GB free), together with the
attention changes of pipeline/reward/transformer.py, took the same run to 44.5 s (4.1 s system
time), at the cost of the process keeping its peak heap until it exits. The numbers a stage
computes do not change (benchmarks/malloc_retain.py hashes IQL's trained tensors under both). On
the compiled 5-seed IQL update (1 thread, a 2-core AVX2 EPYC VM) it gained 1.15-1.24x seed-steps/s
beside two other jobs and nothing on the quiet machine (0.99x, glibc's dynamic mmap threshold then
keeps those blocks on the heap by itself). PyTorch's CPU tuning guide recommends a caching allocator (jemalloc,
tcmalloc) for the same reason; this needs none installed.
"""

from __future__ import annotations

import ctypes
import ctypes.util

M_TRIM_THRESHOLD, M_MMAP_MAX = -1, -4  # mallopt parameters, from glibc's malloc.h
NO_TRIM = 2**31 - 1  # the largest int mallopt takes: trim only past 2 GB of free heap


def retain_freed_memory() -> bool:
    """Serve large blocks from the heap and never trim it; True when glibc took both settings
    (False elsewhere, e.g. musl or macOS, where the process goes on with its default allocator)."""
    name = ctypes.util.find_library("c")
    if name is None:
        return False
    try:
        mallopt = ctypes.CDLL(name).mallopt
    except (OSError, AttributeError):
        return False
    mallopt.argtypes, mallopt.restype = [ctypes.c_int, ctypes.c_int], ctypes.c_int
    return bool(mallopt(M_MMAP_MAX, 0)) and bool(mallopt(M_TRIM_THRESHOLD, NO_TRIM))
