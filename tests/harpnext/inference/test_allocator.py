"""``retain_freed_memory``: glibc keeps a freed large tensor's pages for the next one."""

from __future__ import annotations

import os
import subprocess
import sys

import pytest

from harpnext.inference.allocator import ARENAS

PROBE = """
import os, sys
import torch
from harpnext.inference.allocator import retain_freed_memory

def rss_mb():
    with open("/proc/self/statm") as f:
        return int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE") / 2**20

applied = retain_freed_memory()
assert retain_freed_memory() == applied  # idempotent
x = torch.ones(100 * 2**20 // 4)  # 100 MiB, over glibc's largest default mmap threshold
before = rss_mb()
del x
print(applied, round(before - rss_mb()))
"""


THREADS = """
import ctypes, ctypes.util, os, threading
from harpnext.inference.allocator import retain_freed_memory

libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6")
libc.malloc.restype = ctypes.c_void_p
libc.malloc.argtypes = [ctypes.c_size_t]
libc.free.argtypes = [ctypes.c_void_p]
libc.memset.argtypes = [ctypes.c_void_p, ctypes.c_int, ctypes.c_size_t]
SIZE = 40 * 2**20

def rss_mb():
    with open("/proc/self/statm") as f:
        return int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE") / 2**20

applied = retain_freed_memory()
turns = [threading.Event() for _ in range(9)]
done = threading.Event()

def work(i):
    libc.free(libc.malloc(64))  # the first allocation picks the thread's arena, all eight alive
    turns[i].wait()
    block = libc.malloc(SIZE)  # 40 MiB touched and freed, one thread after the other
    libc.memset(block, 1, SIZE)
    libc.free(block)
    turns[i + 1].set()
    done.wait()

threads = [threading.Thread(target=work, args=(i,)) for i in range(8)]
for t in threads:
    t.start()
before = rss_mb()
turns[0].set()
turns[8].wait()
kept = rss_mb() - before
done.set()
for t in threads:
    t.join()
print(applied, round(kept))
"""


RELEASE = """
import os
import torch
from harpnext.inference.allocator import release_freed_memory, retain_freed_memory

def rss_mb():
    with open("/proc/self/statm") as f:
        return int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE") / 2**20

applied = retain_freed_memory()
x = torch.ones(100 * 2**20 // 4)
del x
before = rss_mb()  # the freed 100 MiB is still resident, kept for reuse
release_freed_memory()
print(applied, round(before - rss_mb()))
"""


def _probe(script: str = PROBE, **env: str) -> tuple[bool, int]:
    clean = {
        k: v
        for k, v in os.environ.items()
        if not k.startswith(("MALLOC_", "GLIBC_TUNABLES", "HARPNEXT_MALLOC"))
    }
    out = subprocess.run(
        [sys.executable, "-c", script],
        env={**clean, **env},
        capture_output=True,
        text=True,
        timeout=120,
        check=True,
    ).stdout.split()
    return out[0] == "True", int(out[1])


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="glibc's mallopt is Linux-only")
def test_freed_blocks_stay_in_the_process():
    applied, released = _probe()
    assert applied
    assert released < 20  # kept for reuse: the next scan's tensors are not faulted in anew
    default, released_default = _probe(HARPNEXT_MALLOC="default")
    assert not default
    assert released_default > 80  # glibc's default: the block went straight back to the kernel


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="glibc's mallopt is Linux-only")
def test_user_settings_win():
    applied, _ = _probe(MALLOC_TRIM_THRESHOLD_="131072")
    assert not applied


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="glibc's mallopt is Linux-only")
def test_threads_share_the_kept_blocks():
    # eight live threads each free a 40 MiB block in turn (the decode and write threads of a label
    # job, torch's workers); with an arena per thread each would keep its own 40 MiB (320 MiB in
    # all), with the arenas capped at ARENAS they reuse the blocks kept in those
    applied, kept = _probe(THREADS)
    assert applied
    assert kept <= 40 * ARENAS + 10


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="glibc's mallopt is Linux-only")
def test_release_hands_the_kept_blocks_back():
    applied, released = _probe(RELEASE)
    assert applied
    assert released > 80
