"""Where the project's shared/ folder (reference cases, real samples) is, if anywhere.

A user's clone has no ../shared: tests that need it skip cleanly. Under CI (``CI=true``) a missing
shared folder or file fails those tests instead, so the proofs against the official code and the
real recordings can never silently drop out of CI.
"""

from __future__ import annotations

import os
from pathlib import Path

import pytest

NUSCENES_SWEEP = (
    "samples/nuscenes/samples/LIDAR_TOP/n015-2018-07-24-11-22-45+0800__LIDAR_TOP__1532402927647951.pcd.bin"
)
VLP16_BAG = "samples/velodyne-vlp16/1673400471837873222"


def shared_dir() -> Path | None:
    """``../shared`` beside the checkout, else $HARPNEXT_SHARED, else None."""
    candidates = [Path(__file__).resolve().parents[3] / "shared"]
    if os.environ.get("HARPNEXT_SHARED"):
        candidates.append(Path(os.environ["HARPNEXT_SHARED"]))
    return next((p for p in candidates if p.is_dir()), None)


def missing_shared(what: str) -> None:
    """Skip the calling test, or fail it when running under CI, because ``what`` is absent."""
    if os.environ.get("CI", "").lower() == "true":
        pytest.fail(f"{what} is absent, and CI must run the tests that need it", pytrace=False)
    pytest.skip(f"{what} is absent (reference cases and samples live in ../shared)")


def shared_path(relative: str = "") -> Path:
    """``shared/<relative>`` (a file or folder), or skip / fail the calling test as ``missing_shared``."""
    base = shared_dir()
    if base is None:
        missing_shared("../shared")
    assert base is not None
    path = base / relative if relative else base
    if not path.exists():
        missing_shared(f"shared/{relative}")
    return path


def shared_samples() -> Path:
    """``shared/samples``, or skip / fail the calling test."""
    return shared_path("samples")
