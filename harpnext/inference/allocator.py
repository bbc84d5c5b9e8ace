"""glibc malloc settings for CPU inference: keep freed blocks for the next scan instead of unmapping them.

A forward pass on the CPU allocates and frees the same few dozen large tensors for every scan (a
30,000-point nuScenes scan: 15-40 MB each; SemanticKITTI: up to 160 MB). glibc serves blocks over
its mmap threshold (dynamic, at most 32 MB) with a fresh ``mmap`` and gives them back with
``munmap`` when freed, so every such tensor is page-faulted in and zeroed by the kernel again on
every scan; below the threshold, freed memory at the top of the heap is trimmed and faulted in
again the same way. Profiled, that made fresh-output ops (``cat``, gathers, bias copies) run at a
fraction of the memory bandwidth. With both thresholds raised, freed blocks stay in the heap and
the next scan reuses them: the process keeps its peak heap and stops paying the kernel for it.

Kept memory is kept per malloc arena, and glibc gives threads their own arenas (up to eight per
core), so the threads that allocate (in ``harpnext label``, the decode and write threads beside
the network's) can each hold their own high-water mark. Measured on the 2-core dev machine, fp32, 30
nuScenes-sized scans (34,000 +- 10 % points): the label job peaked at 1,100 MiB with the
thresholds alone and at 921 MiB with the arenas capped at ``ARENAS`` here (881 MiB with
``MALLOC_ARENA_MAX=2`` set before the process starts), at the same pace. So the arenas are capped
too. A caller that frees a large batch of irregular buffers at once (the Parquet sink, after each
row group) hands the free pages back with :func:`release_freed_memory`.

The settings are process-wide, so the library never applies them on its own: the ``harpnext``
command line and its fleet workers call :func:`retain_freed_memory` at start, and a program that
uses :class:`~harpnext.inference.segmenter.Segmenter` directly may do the same.

``mallopt`` caps only the arenas made after it. A process whose threads already hold arenas when
our code first runs (a Ray actor: Ray's own threads start first) is started with the same settings
as glibc environment variables instead (:func:`malloc_environment`). Measured with ``harpnext
fleet --engine ray``, one actor, eight 16-scan bf16 logs: the actor's RSS climbed 577 -> 835 MiB
with the ``mallopt`` settings alone (glibc's defaults grew alike: 564 -> 756 MiB) and stayed at
613-629 MiB started with the variables; a local-engine worker, which calls
:func:`retain_freed_memory` before any other thread exists, stayed at 547 MiB.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import logging
import os
import sys
from collections.abc import Callable

log = logging.getLogger(__name__)

# mallopt parameters (glibc malloc.h)
_M_TRIM_THRESHOLD = -1
_M_MMAP_THRESHOLD = -3
_M_ARENA_MAX = -8
#: blocks up to this size come from the heap and are reused; beyond it glibc still maps them
MMAP_THRESHOLD_BYTES = 1 << 30
#: free memory at the top of the heap is handed back to the kernel only past this much
TRIM_THRESHOLD_BYTES = 1 << 30
#: malloc arenas shared by all threads, so freed blocks kept in one serve every thread
ARENAS = 2
#: a user who set glibc's own environment variables keeps them
_USER_SETTINGS = ("MALLOC_MMAP_THRESHOLD_", "MALLOC_TRIM_THRESHOLD_", "MALLOC_ARENA_MAX", "GLIBC_TUNABLES")
#: ``HARPNEXT_MALLOC`` in a process started with :func:`malloc_environment`'s variables
FROM_ENVIRONMENT = "environment"

_applied: bool | None = None
_malloc_trim: Callable[[int], int] | None = None  # glibc's, once retain_freed_memory applied


def retain_freed_memory() -> bool:
    """Raise glibc's mmap and trim thresholds for this process and cap its malloc arenas at
    ``ARENAS``; True when all three are set.

    Idempotent. Does nothing (False) off Linux, without glibc (musl has no ``mallopt``), when the
    environment already sets glibc's malloc variables or ``GLIBC_TUNABLES`` (unless they are the
    ones :func:`malloc_environment` gave this process: then the same values are set again), or when
    ``HARPNEXT_MALLOC=default`` asks for glibc's defaults.
    """
    global _applied, _malloc_trim
    if _applied is not None:
        return _applied
    _applied = False
    if not sys.platform.startswith("linux") or os.environ.get("HARPNEXT_MALLOC") == "default":
        return False
    ours = os.environ.get("HARPNEXT_MALLOC") == FROM_ENVIRONMENT  # set by malloc_environment
    if not ours and any(name in os.environ for name in _USER_SETTINGS):
        return False
    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6")
        mallopt = libc.mallopt
    except (OSError, AttributeError):
        return False
    mallopt.argtypes = [ctypes.c_int, ctypes.c_int]
    mallopt.restype = ctypes.c_int
    _applied = all(
        bool(mallopt(param, value))
        for param, value in (
            (_M_ARENA_MAX, ARENAS),
            (_M_MMAP_THRESHOLD, MMAP_THRESHOLD_BYTES),
            (_M_TRIM_THRESHOLD, TRIM_THRESHOLD_BYTES),
        )
    )
    log.debug("glibc malloc thresholds raised and arenas capped: %s", _applied)
    trim = getattr(libc, "malloc_trim", None)
    if _applied and trim is not None:
        trim.argtypes = [ctypes.c_size_t]
        trim.restype = ctypes.c_int
        _malloc_trim = trim
    return _applied


def malloc_environment() -> dict[str, str]:
    """The environment variables that give a process we start :func:`retain_freed_memory`'s
    settings from its first allocation, before any thread has an arena of its own.

    For worker processes that run other code before ours (Ray actors). Empty where
    :func:`retain_freed_memory` would not apply them either: off Linux, with
    ``HARPNEXT_MALLOC=default``, or when the user set glibc's variables (the child inherits those).
    ``HARPNEXT_MALLOC`` marks them as ours, so that ``retain_freed_memory`` in the child still
    counts as applied and :func:`release_freed_memory` works there.
    """
    if not sys.platform.startswith("linux") or os.environ.get("HARPNEXT_MALLOC") == "default":
        return {}
    if any(name in os.environ for name in _USER_SETTINGS):
        return {}
    return {
        "MALLOC_ARENA_MAX": str(ARENAS),
        "MALLOC_MMAP_THRESHOLD_": str(MMAP_THRESHOLD_BYTES),
        "MALLOC_TRIM_THRESHOLD_": str(TRIM_THRESHOLD_BYTES),
        "HARPNEXT_MALLOC": FROM_ENVIRONMENT,
    }


def release_freed_memory() -> None:
    """Hand the free pages of every arena back to the kernel now (glibc ``malloc_trim``), where
    :func:`retain_freed_memory` keeps them; nothing otherwise.

    For a caller that has just freed a large batch of buffers of irregular sizes that later work
    will not reuse as they are: kept, such batches fragment the heap, and each new one can raise the
    peak. The Parquet sink calls it after each row group (every 32 scans). The next scan faults in
    again what it needs, once.
    """
    if _malloc_trim is not None:
        _malloc_trim(0)
