"""Which classes of a label set can move between scans, and which are flat ground (voted apart)."""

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


#: class names, over the bundled label sets, of flat ground: where one ends and the next begins (a
#: kerb, a road's edge) is what a scan sees best from close by, so another scan's view counts less
FLAT_NAMES = frozenset(
    {
        "driveable_surface",
        "other_flat",
        "sidewalk",
        "terrain",
        "road",
        "parking",
        "other-ground",
    }
)


def _mask(labelset: str, names: frozenset[str], device: torch.device | str) -> torch.Tensor:
    classes = get_labelset(labelset).class_names
    return torch.tensor([n in names for n in classes], dtype=torch.bool, device=device)


def movable_mask(labelset: str, device: torch.device | str = "cpu") -> torch.Tensor:
    """(C,) bool: True for the classes of ``labelset`` that may move."""
    return _mask(labelset, MOVABLE_NAMES, device)


def flat_mask(labelset: str, device: torch.device | str = "cpu") -> torch.Tensor:
    """(C,) bool: True for the classes of ``labelset`` that are flat ground."""
    return _mask(labelset, FLAT_NAMES, device)
