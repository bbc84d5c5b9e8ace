"""The training checkpoint: everything a resumed run needs to continue as if never interrupted.

``checkpoint.pt`` in the run folder holds the model, optimiser and grad-scaler states, the epoch and
step reached, the best score so far, the RNG states of torch / numpy / Python, the metrics history
and the run's config. It is rewritten atomically (``harpnext.atomic``) after every epoch.

It holds only tensors and plain Python values (the numpy RNG state is stored as a tensor, the history
and config as JSON text), so it is read back with ``torch.load(weights_only=True)``: resuming never
unpickles arbitrary objects, even from a run folder someone else handed over.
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
    name, keys, pos, has_gauss, cached = np.random.get_state()
    state: dict[str, Any] = {
        "torch": torch.get_rng_state(),
        "numpy": {
            "bit_generator": str(name),
            "keys": torch.from_numpy(np.asarray(keys, np.int64)),
            "pos": int(pos),
            "has_gauss": int(has_gauss),
            "cached_gaussian": float(cached),
        },
        "python": random.getstate(),
    }
    if torch.cuda.is_available():
        state["cuda"] = torch.cuda.get_rng_state_all()
    return state


def set_rng_state(state: dict[str, Any]) -> None:
    """Restore what :func:`rng_state` returned."""
    torch.set_rng_state(state["torch"])
    n = state["numpy"]
    keys = n["keys"].numpy().astype(np.uint32)
    np.random.set_state((n["bit_generator"], keys, n["pos"], n["has_gauss"], n["cached_gaussian"]))
    random.setstate(state["python"])
    if "cuda" in state and torch.cuda.is_available():
        torch.cuda.set_rng_state_all(state["cuda"])


def save_checkpoint(state: dict[str, Any], path: Path) -> None:
    """Write ``state`` to ``path`` atomically (a crash leaves the previous checkpoint whole)."""
    with atomic_write(path) as fh:
        torch.save(state, fh)


def load_checkpoint(path: Path, model: torch.nn.Module, device: torch.device) -> dict[str, Any]:
    """Read a checkpoint and load its model state into ``model``; returns the whole state.

    Raises ``InputError`` for a truncated or foreign file, and for one holding anything but tensors
    and plain values (``weights_only=True`` with no allow-list: checkpoints of older harpnext
    versions, which pickled the numpy RNG state, are refused this way too).
    """
    try:
        state: dict[str, Any] = torch.load(path, map_location=device, weights_only=True)
        model.load_state_dict(state["model"])
    except Exception as exc:  # noqa: BLE001 - any failure to read a truncated or foreign checkpoint
        raise InputError(f"{path}: cannot resume from it ({' '.join(str(exc).split())[:160]})") from None
    return state
