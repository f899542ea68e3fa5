"""Process memory tuning for the commands that build and drop large arrays (the verifier).

glibc serves large allocations with mmap, but after a large block is freed it raises that
threshold (up to 32 MiB) so that later arrays of that size come from the heap, where freed
memory stays in the process. The verifier builds and drops arrays of tens of MB property after
property, so its resident size grew ~50 MB above what it ever held at once. A fixed threshold
keeps such arrays mmapped: returned to the system when freed. 8 MiB, not less: the interval
iteration allocates arrays of ~1 MB every step, and mmapping those costs a page fault per page
(measured at λ = 0.935, peak RSS / system time: no setting 385–411 MiB / 0.6–1.0 s; 1 MiB
350 MiB / 1.4–2.0 s; 8 MiB 351–355 MiB / 1.0–1.2 s; 16 MiB 374–386 MiB / ~0.95 s). Called by
the CLI, which owns its process; libraries never call it.
"""
from __future__ import annotations

import ctypes
import sys

M_MMAP_THRESHOLD = -3  # glibc's mallopt parameter


def return_large_frees(threshold: int = 8 << 20) -> bool:
    """Allocations of `threshold` bytes and more are mmapped and unmapped when freed (glibc;
    elsewhere nothing happens). True if the setting took effect."""
    if not sys.platform.startswith("linux"):
        return False
    try:
        mallopt = ctypes.CDLL(None).mallopt
    except (OSError, AttributeError):  # not glibc (musl has no mallopt)
        return False
    mallopt.argtypes = [ctypes.c_int, ctypes.c_int]
    mallopt.restype = ctypes.c_int
    return bool(mallopt(M_MMAP_THRESHOLD, int(threshold)))
