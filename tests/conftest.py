"""Fixtures shared by every test module: where ../shared is, and CPU thread settings."""

from __future__ import annotations

import os
from pathlib import Path

import pytest
import torch

from tests.helpers.shared import shared_dir

torch.set_num_threads(max(1, min(2, os.cpu_count() or 1)))


@pytest.fixture(scope="session")
def shared() -> Path:
    path = shared_dir()
    if path is None:
        pytest.skip("../shared is absent (reference cases and samples live there)")
    return path
