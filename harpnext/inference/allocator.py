"""glibc malloc settings for CPU inference: keep freed blocks for the next scan instead of unmapping them.

A forward pass on the CPU allocates and frees the same few dozen large tensors for every scan (a
30,000-point nuScenes scan: 15-40 MB each; SemanticKITTI: up to 160 MB). glibc serves blocks over
its mmap threshold (dynamic, at most 32 MB) with a fresh ``mmap`` and gives them back with
``munmap`` when freed, so every such tensor is page-faulted in and zeroed by the kernel again on
every scan; below the threshold, freed memory at the top of the heap is trimmed and faulted in
again the same way. Profiled, that made fresh-output ops (``cat``, gathers, bias copies) run at a
fraction of the memory bandwidth. With both thresholds raised, freed blocks stay in the heap and
the next scan reuses them: the process keeps its peak heap (which it reaches on the first scan
anyway) and stops paying the kernel for it.

The settings are process-wide, so the library never applies them on its own: the ``harpnext``
command line and its fleet workers call :func:`retain_freed_memory` at start, and a program that
uses :class:`~harpnext.inference.segmenter.Segmenter` directly may do the same.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import logging
import os
import sys

log = logging.getLogger(__name__)

# mallopt parameters (glibc malloc.h)
_M_TRIM_THRESHOLD = -1
_M_MMAP_THRESHOLD = -3
#: blocks up to this size come from the heap and are reused; beyond it glibc still maps them
MMAP_THRESHOLD_BYTES = 1 << 30
#: free memory at the top of the heap is handed back to the kernel only past this much
TRIM_THRESHOLD_BYTES = 1 << 30
#: a user who set glibc's own environment variables keeps them
_USER_SETTINGS = ("MALLOC_MMAP_THRESHOLD_", "MALLOC_TRIM_THRESHOLD_", "GLIBC_TUNABLES")

_applied: bool | None = None


def retain_freed_memory() -> bool:
    """Raise glibc's mmap and trim thresholds for this process; True when they are set.

    Idempotent. Does nothing (False) off Linux, without glibc (musl has no ``mallopt``), when the
    environment already sets glibc's malloc variables or ``GLIBC_TUNABLES``, or when
    ``HARPNEXT_MALLOC=default`` asks for glibc's defaults.
    """
    global _applied
    if _applied is not None:
        return _applied
    _applied = False
    if not sys.platform.startswith("linux") or os.environ.get("HARPNEXT_MALLOC") == "default":
        return False
    if any(name in os.environ for name in _USER_SETTINGS):
        return False
    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6")
        mallopt = libc.mallopt
    except (OSError, AttributeError):
        return False
    mallopt.argtypes = [ctypes.c_int, ctypes.c_int]
    mallopt.restype = ctypes.c_int
    _applied = bool(mallopt(_M_MMAP_THRESHOLD, MMAP_THRESHOLD_BYTES)) and bool(
        mallopt(_M_TRIM_THRESHOLD, TRIM_THRESHOLD_BYTES)
    )
    log.debug("glibc malloc thresholds raised: %s", _applied)
    return _applied
