"""Fixtures shared by every test module: where ../shared is, and CPU thread settings."""
from __future__ import annotations

import os
from pathlib import Path

import pytest
import torch

torch.set_num_threads(max(1, min(2, os.cpu_count() or 1)))


def shared_dir() -> Path | None:
    """The project's shared/ folder (samples, reference cases), or None in a user's clone."""
    env = os.environ.get("HARPNEXT_SHARED")
    candidates = [Path(env)] if env else []
    candidates.append(Path(__file__).resolve().parents[2] / "shared")
    for path in candidates:
        if path.is_dir():
            return path
    return None


@pytest.fixture(scope="session")
def shared() -> Path:
    path = shared_dir()
    if path is None:
        pytest.skip("../shared is absent (reference cases and samples live there)")
    return path
