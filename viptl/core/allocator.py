"""glibc's allocator told to keep the memory a run frees, since a run frees and re-allocates the same buffers
over and over (a training step's activations, a trial's frames, a proposal's kernel matrices).

glibc serves an allocation above its mmap threshold (128 KiB at first, raised as such blocks are
freed) with a fresh ``mmap``, and hands the free top of its heap back to the OS once it exceeds the
trim threshold (128 KiB, raised likewise). A training step of the keypoint model frees and
re-allocates tens of MiB of activations, and with glibc's defaults thousands of their pages come
back every step as page faults, each zero-filled by the kernel before use. With the mmap threshold
at glibc's largest (32 MiB) and the trim threshold at 1 GiB, freed memory stays in the process and is
reused. What is computed does not change, only where the bytes live
(``benchmarks/results/keypoint_training.md`` measures it).
"""

from __future__ import annotations

import ctypes
import logging
import platform

log = logging.getLogger(__name__)

MMAP_THRESHOLD_BYTES = 32 << 20
"""Allocations up to this size come from the heap, not from a fresh mmap (glibc's maximum on 64-bit)."""
TRIM_THRESHOLD_BYTES = 1 << 30
"""The heap's free top is handed back to the OS only above this."""

# mallopt's parameter numbers (glibc's malloc.h).
_M_TRIM_THRESHOLD = -1
_M_MMAP_THRESHOLD = -3

_kept = False


def keep_freed_memory() -> bool:
    """Set glibc's two thresholds for this process; True once they are set (later calls only say so).

    False, and nothing changed, where the C library is not glibc (macOS, musl) or refuses the values.
    Both are set together or neither: fixing the trim threshold alone also fixes the mmap threshold at
    its first value, and every allocation above 128 KiB would then be a fresh mmap.
    """
    global _kept
    if _kept:
        return True
    if platform.system() != "Linux" or platform.libc_ver()[0] != "glibc":
        return False
    try:
        libc = ctypes.CDLL(None)
        mallopt = libc.mallopt
    except (OSError, AttributeError):
        return False
    mallopt.argtypes, mallopt.restype = [ctypes.c_int, ctypes.c_int], ctypes.c_int
    if mallopt(_M_MMAP_THRESHOLD, MMAP_THRESHOLD_BYTES) != 1:
        log.debug("glibc refused an mmap threshold of %d bytes; its allocator is left as it is", MMAP_THRESHOLD_BYTES)
        return False
    if mallopt(_M_TRIM_THRESHOLD, TRIM_THRESHOLD_BYTES) != 1:
        log.debug("glibc refused a trim threshold of %d bytes", TRIM_THRESHOLD_BYTES)
    _kept = True
    return True
