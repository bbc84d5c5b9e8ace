"""Class colours for viewers: a 256-entry lookup table indexed by label, and PCL's packed ``rgb``.

Foxglove has no categorical colour table, so a cloud shows its classes only when each point carries
its colour: PointCloud2 as PCL writes it (a float32 ``rgb`` field holding the bits of 0x00RRGGBB),
foxglove.PointCloud as separate uint8 ``red``/``green``/``blue``/``alpha`` fields. Labels outside the
label set (255 = ignore, or ids past the last class) get one neutral grey.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

IGNORE_COLOR: tuple[int, int, int] = (128, 128, 128)


def color_table(colors: Sequence[Sequence[int]], ignore: Sequence[int] = IGNORE_COLOR) -> np.ndarray:
    """(256, 3) uint8 table: row ``c`` is class ``c``'s colour, every other row ``ignore``."""
    table = np.empty((256, 3), dtype=np.uint8)
    table[:] = np.asarray(ignore, dtype=np.uint8)
    if len(colors):
        table[: len(colors)] = np.asarray(colors, dtype=np.int64).clip(0, 255).astype(np.uint8)
    return table


def label_colors(labels: np.ndarray, table: np.ndarray) -> np.ndarray:
    """(N, 3) uint8 colour per label (one gather, no loop)."""
    return table[np.asarray(labels, dtype=np.uint8)]


def pack_rgb(rgb: np.ndarray) -> np.ndarray:
    """(N,) float32 whose bits are 0x00RRGGBB: PCL's packed ``rgb`` field."""
    rgb = np.asarray(rgb, dtype=np.uint32)
    word = (rgb[..., 0] << 16) | (rgb[..., 1] << 8) | rgb[..., 2]
    return word.astype(np.uint32).view(np.float32)


def unpack_rgb(packed: np.ndarray) -> np.ndarray:
    """(N, 3) uint8 from PCL's packed float32 ``rgb`` (the inverse of :func:`pack_rgb`)."""
    word = np.ascontiguousarray(packed, dtype=np.float32).view(np.uint32)
    return np.stack([(word >> 16) & 0xFF, (word >> 8) & 0xFF, word & 0xFF], axis=-1).astype(np.uint8)


def hex_color(rgb: Sequence[int]) -> str:
    """``#rrggbb`` for HTML and legends."""
    r, g, b = (int(v) for v in rgb[:3])
    return f"#{r:02x}{g:02x}{b:02x}"


def color_fields(codec_kind: str, labels: np.ndarray, table: np.ndarray) -> list[tuple[str, np.ndarray]]:
    """The colour fields a labelled cloud of this codec kind carries, as ``(name, (N,) array)``.

    PointCloud2 (``ros1``/``ros2``): one float32 ``rgb`` (packed 0x00RRGGBB, PCL's convention, read by
    Foxglove's "rgb" colour mode and by RViz). foxglove.PointCloud: uint8 ``red``, ``green``,
    ``blue``, ``alpha`` (Foxglove's "rgba (separate fields)" mode).
    """
    rgb = label_colors(labels, table)
    if codec_kind in ("ros1", "ros2"):
        return [("rgb", pack_rgb(rgb))]
    alpha = np.full(rgb.shape[0], 255, dtype=np.uint8)
    return [("red", rgb[:, 0]), ("green", rgb[:, 1]), ("blue", rgb[:, 2]), ("alpha", alpha)]
