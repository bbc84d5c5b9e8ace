"""Where the project's shared/ folder (reference cases, real samples) is, if anywhere.

A user's clone has no ../shared: tests that need it skip cleanly.
"""

from __future__ import annotations

import os
from pathlib import Path


def shared_dir() -> Path | None:
    """``../shared`` beside the checkout, else $HARPNEXT_SHARED, else None."""
    candidates = [Path(__file__).resolve().parents[3] / "shared"]
    if os.environ.get("HARPNEXT_SHARED"):
        candidates.append(Path(os.environ["HARPNEXT_SHARED"]))
    return next((p for p in candidates if p.is_dir()), None)


def shared_samples() -> Path | None:
    """``shared/samples`` if present."""
    base = shared_dir()
    return base / "samples" if base is not None and (base / "samples").is_dir() else None
