"""``retain_freed_memory``: glibc keeps a freed large tensor's pages for the next one."""

from __future__ import annotations

import os
import subprocess
import sys

import pytest

from harpnext.inference.allocator import ARENAS, malloc_environment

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


def _edited(script: str, old: str, new: str) -> str:
    assert old in script, old
    return script.replace(old, new)


# THREADS with retain_freed_memory called only after the eight threads made their first allocation
EARLY = _edited(
    _edited(THREADS, "applied = retain_freed_memory()\nturns", "turns"),
    "for t in threads:\n    t.start()\n",
    "for t in threads:\n    t.start()\n"
    "import time\ntime.sleep(0.5)  # each has its arena now\napplied = retain_freed_memory()\n",
)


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


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="glibc's mallopt is Linux-only")
def test_threads_older_than_the_settings_need_them_from_the_environment():
    # as in a Ray actor: eight threads hold their arenas before retain_freed_memory runs, and mallopt
    # caps only arenas made after it, so each old arena keeps its own 40 MiB; started with
    # malloc_environment()'s variables the process has ARENAS arenas from its first allocation
    env = malloc_environment()
    assert env["MALLOC_ARENA_MAX"] == str(ARENAS)
    applied, kept = _probe(EARLY)
    assert applied and kept > 40 * ARENAS + 10
    applied, kept = _probe(EARLY, **env)
    assert applied  # the variables are ours: retain_freed_memory still counts as applied
    assert kept <= 40 * ARENAS + 10
    applied, released = _probe(RELEASE, **env)
    assert applied and released > 80  # so release_freed_memory works in such a process too


def test_no_environment_where_the_settings_would_not_apply(monkeypatch):
    for name in ("MALLOC_ARENA_MAX", "MALLOC_MMAP_THRESHOLD_", "MALLOC_TRIM_THRESHOLD_", "GLIBC_TUNABLES"):
        monkeypatch.delenv(name, raising=False)
    monkeypatch.delenv("HARPNEXT_MALLOC", raising=False)
    assert malloc_environment() or not sys.platform.startswith("linux")
    monkeypatch.setenv("MALLOC_ARENA_MAX", "4")  # the user's own: the child inherits it as it is
    assert malloc_environment() == {}
    monkeypatch.delenv("MALLOC_ARENA_MAX")
    monkeypatch.setenv("HARPNEXT_MALLOC", "default")
    assert malloc_environment() == {}
