"""``retain_freed_memory``: glibc keeps a freed large tensor's pages for the next one."""

from __future__ import annotations

import os
import subprocess
import sys

import pytest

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


def _probe(**env: str) -> tuple[bool, int]:
    clean = {
        k: v
        for k, v in os.environ.items()
        if not k.startswith(("MALLOC_", "GLIBC_TUNABLES", "HARPNEXT_MALLOC"))
    }
    out = subprocess.run(
        [sys.executable, "-c", PROBE],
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
