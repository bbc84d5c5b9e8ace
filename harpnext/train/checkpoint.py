"""The training checkpoint: everything a resumed run needs to continue as if never interrupted.

``checkpoint.pt`` in the run folder holds the model, optimiser and grad-scaler states, the epoch and
step reached, the best score so far, the RNG states of torch / numpy / Python, the metrics history
and the run's config. It is rewritten atomically (``harpnext.atomic``) after every epoch.
"""

from __future__ import annotations

import random
from pathlib import Path
from typing import Any

import numpy as np
import torch

from harpnext.atomic import atomic_write
from harpnext.errors import InputError

CHECKPOINT = "checkpoint.pt"


def rng_state() -> dict[str, Any]:
    """The state of every random generator a training run draws from."""
    state: dict[str, Any] = {
        "torch": torch.get_rng_state(),
        "numpy": np.random.get_state(),
        "python": random.getstate(),
    }
    if torch.cuda.is_available():
        state["cuda"] = torch.cuda.get_rng_state_all()
    return state


def set_rng_state(state: dict[str, Any]) -> None:
    """Restore what :func:`rng_state` returned."""
    torch.set_rng_state(state["torch"])
    np.random.set_state(state["numpy"])
    random.setstate(state["python"])
    if "cuda" in state and torch.cuda.is_available():
        torch.cuda.set_rng_state_all(state["cuda"])


def save_checkpoint(state: dict[str, Any], path: Path) -> None:
    """Write ``state`` to ``path`` atomically (a crash leaves the previous checkpoint whole)."""
    with atomic_write(path) as fh:
        torch.save(state, fh)


def load_checkpoint(path: Path, model: torch.nn.Module, device: torch.device) -> dict[str, Any]:
    """Read a checkpoint and load its model state into ``model``; returns the whole state.

    Raises ``InputError`` for a truncated or foreign file.
    """
    try:
        # the checkpoint holds numpy / Python RNG states and the run's history besides tensors; it is
        # written by this module into the user's own run folder
        state: dict[str, Any] = torch.load(path, map_location=device, weights_only=False)
        model.load_state_dict(state["model"])
    except Exception as exc:  # noqa: BLE001 - any failure to read a truncated or foreign checkpoint
        raise InputError(f"{path}: cannot resume from it ({' '.join(str(exc).split())[:160]})") from None
    return state
