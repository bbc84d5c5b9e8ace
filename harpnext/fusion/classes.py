"""Which classes of a label set can move between scans (their votes are never carried across space)."""

from __future__ import annotations

import torch

from harpnext.data.labelsets import get_labelset

#: class names, over the bundled label sets, of things that may move: vehicles, riders and people
MOVABLE_NAMES = frozenset(
    {
        "bicycle",
        "bus",
        "car",
        "construction_vehicle",
        "motorcycle",
        "pedestrian",
        "trailer",
        "truck",
        "other-vehicle",
        "person",
        "bicyclist",
        "motorcyclist",
    }
)


def movable_mask(labelset: str, device: torch.device | str = "cpu") -> torch.Tensor:
    """(C,) bool: True for the classes of ``labelset`` that may move."""
    names = get_labelset(labelset).class_names
    return torch.tensor([n in MOVABLE_NAMES for n in names], dtype=torch.bool, device=device)
