"""Freed memory kept in the process (glibc's allocator), chosen when nvsaug is imported.

glibc hands a freed block above its mmap threshold back to the system, and trims the top of its heap beyond the
trim threshold; the next allocation of that size then faults every page in again. A training step allocates and
frees its (73,728 × 24..64) tensors, and oneDNN's weight gradients convert each (8,192 × 64) block to its own layout:
4,000–8,700 minor page faults a step (fp32, 2026-12-25). With the mmap threshold at 32 MiB (glibc's largest) and the
trim threshold at 1 GiB, the same step faulted no page and took 110 → 90, 87 → 83 and 119 → 83 ms in three
alternating process pairs. The memory a job frees stays with the process until it exits (up to the trim threshold at
the heap's top). A user's own ``MALLOC_MMAP_THRESHOLD_``, ``MALLOC_TRIM_THRESHOLD_`` or ``GLIBC_TUNABLES``, or
``NVSAUG_MALLOC=system``, leaves the allocator as it is; C libraries without ``mallopt`` (musl's does nothing, macOS
has none) are left alone.
"""

from __future__ import annotations

import ctypes
import os

M_TRIM_THRESHOLD = -1          # glibc's mallopt parameters (malloc.h)
M_MMAP_THRESHOLD = -3
MMAP_THRESHOLD = 32 << 20      # glibc refuses more than HEAP_MAX_SIZE / 2 = 32 MiB on 64-bit
TRIM_THRESHOLD = 1 << 30
USER_VARIABLES = ("MALLOC_MMAP_THRESHOLD_", "MALLOC_TRIM_THRESHOLD_", "GLIBC_TUNABLES")
OPT_OUT = "NVSAUG_MALLOC"


def wanted(environ) -> bool:
    """Whether to change the allocator: not where the user tuned it or opted out (``NVSAUG_MALLOC=system``)."""
    return not any(v in environ for v in USER_VARIABLES) and environ.get(OPT_OUT, "").strip().lower() != "system"


def keep_freed_memory(environ=os.environ) -> bool:
    """Set both thresholds in this process where :func:`wanted`; True when glibc took them."""
    if not wanted(environ):
        return False
    try:
        mallopt = ctypes.CDLL(None).mallopt
    except (OSError, AttributeError):
        return False
    mallopt.argtypes, mallopt.restype = [ctypes.c_int, ctypes.c_int], ctypes.c_int
    return mallopt(M_MMAP_THRESHOLD, MMAP_THRESHOLD) == 1 and mallopt(M_TRIM_THRESHOLD, TRIM_THRESHOLD) == 1
