"""Weights out of a training run: a network in our safetensors format, a run's best (or last) weights
with the training facts in the file's metadata."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import torch

from harpnext.presets import Preset

METRICS = "metrics.jsonl"
BEST = "best.safetensors"
LAST = "last.safetensors"

# metadata keys the weights format writes itself; a re-export does not copy them
_FORMAT_KEYS = (
    "format",
    "format_version",
    "preset",
    "preset_config",
    "labelset",
    "class_names",
    "num_classes",
    "harpnext_version",
    "dtype",
)


def export_weights(
    model: torch.nn.Module,
    path: Path,
    preset: Preset,
    metadata: dict[str, Any],
    dtype: torch.dtype | None = None,
) -> Path:
    """Write ``model`` in our safetensors format (``harpnext.inference.weights_file``), optionally
    cast (fp16)."""
    from harpnext.inference.weights_file import save_weights

    save_weights(
        model,
        path,
        preset,
        extra_metadata={k: str(v) for k, v in metadata.items()},
        dtype=dtype or torch.float32,
    )
    return path


def export_run_weights(
    run: str | Path,
    path: str | Path,
    fp16: bool = False,
    metadata: dict[str, Any] | None = None,
    which: str = BEST,
) -> Path:
    """Copy a run's best (or last) weights to ``path``, in fp16 if asked, with the run's preset (its
    ``preset_config``) and training facts (epochs, steps, scans, best validation mIoU, the run's
    config) in the file's metadata."""
    from harpnext.inference.weights_file import file_preset, load_weights, save_weights

    run = Path(run)
    source = run / which
    state, meta = load_weights(source)
    config = json.loads((run / "config.json").read_text()) if (run / "config.json").is_file() else {}
    history = []
    if (run / METRICS).is_file():
        history = [json.loads(line) for line in (run / METRICS).read_text().splitlines() if line.strip()]
    extra = {k: v for k, v in meta.items() if k not in _FORMAT_KEYS}
    extra.update(
        {
            "train_config": json.dumps(config, sort_keys=True),
            "train_epochs_done": str(len(history)),
            "train_steps": str(history[-1]["step"]) if history else "0",
            "train_scans_seen": str(sum(h.get("train_scans", 0) for h in history)),
        }
    )
    extra.update({str(k): str(v) for k, v in (metadata or {}).items()})
    return save_weights(
        state,
        path,
        file_preset(meta, source),
        extra_metadata=extra,
        dtype=torch.float16 if fp16 else torch.float32,
    )
