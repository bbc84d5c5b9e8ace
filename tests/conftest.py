"""Fixtures shared by every test module: where ../shared is, and CPU thread settings."""

from __future__ import annotations

import os
from pathlib import Path

import pytest
import torch

from tests.helpers.shared import shared_path

# HARPNEXT_TEST_THREADS=1 for forking runners (mutmut): an OpenMP pool does not survive a fork
torch.set_num_threads(int(os.environ.get("HARPNEXT_TEST_THREADS", 0)) or max(1, min(2, os.cpu_count() or 1)))


@pytest.fixture(scope="session")
def shared() -> Path:
    """The shared folder; skips without it (fails under CI=true: see tests.helpers.shared)."""
    return shared_path()


@pytest.fixture(scope="module")
def one_torch_thread():
    """One intra-op thread for a module (``pytestmark = pytest.mark.usefixtures(...)``): on the
    shared 2-core CI machine a small forward pass costs less CPU that way."""
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)
