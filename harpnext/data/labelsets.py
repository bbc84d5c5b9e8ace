"""Label sets (class names, colours, raw-id maps) read from ``schemas/labelsets/*.json``."""

from __future__ import annotations

from dataclasses import dataclass
from functools import cache

import numpy as np

from harpnext.errors import UnknownNameError
from harpnext.resources import load_json, schema_dir

IGNORE_INDEX = 255


@dataclass(frozen=True)
class LabelSet:
    """A closed set of semantic classes plus the map from a dataset's raw ids."""

    name: str
    class_names: tuple[str, ...]
    colors: tuple[tuple[int, int, int], ...]
    raw_to_class: dict[int, int]
    ignore_index: int = IGNORE_INDEX

    @property
    def num_classes(self) -> int:
        return len(self.class_names)

    def lookup_table(self, size: int = 1 << 16) -> np.ndarray:
        """uint8 table ``t`` with ``t[raw] = class id`` (255 for unmapped raw ids)."""
        table = np.full(size, self.ignore_index, dtype=np.uint8)
        for raw, cls in self.raw_to_class.items():
            if raw < size:
                table[raw] = cls
        return table


def _rgb(values: list[int]) -> tuple[int, int, int]:
    r, g, b = (int(v) for v in values)
    return r, g, b


@cache
def get_labelset(name: str) -> LabelSet:
    """Load a label set by name (``nuscenes16`` or ``semantickitti19``)."""
    if not (schema_dir() / "labelsets" / f"{name}.json").is_file():
        raise UnknownNameError(f"unknown label set {name!r}; known: {', '.join(available_labelsets())}")
    data = load_json(f"labelsets/{name}.json")
    classes = sorted(data["classes"], key=lambda c: c["id"])
    if [c["id"] for c in classes] != list(range(len(classes))):
        raise ValueError(f"label set {name}: class ids must be 0..C-1")
    raw = {int(r): int(c["id"]) for c in classes for r in c.get("raw_ids", [])}
    return LabelSet(
        name=data["name"],
        class_names=tuple(c["name"] for c in classes),
        colors=tuple(_rgb(c["color"]) for c in classes),
        raw_to_class=raw,
        ignore_index=int(data.get("ignore_index", IGNORE_INDEX)),
    )


def available_labelsets() -> list[str]:
    return sorted(p.stem for p in (schema_dir() / "labelsets").glob("*.json"))
