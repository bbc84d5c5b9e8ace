"""Pictures of a labelled scan: bird's-eye view and range image coloured by class, with a legend.

Rasterised with numpy (one scatter per image, no loop over points): the bird's-eye view draws
points from low to high so the top surface shows; the range image draws far to near so the nearest
point of a pixel shows. With ground truth the picture has three columns (truth, prediction,
disagreement: wrong points red, right ones grey). Pillow composes and encodes the PNG; the panel
geometry goes into the PNG's text chunk ``harpnext.panels`` so a reader can map metres to pixels.
"""

from __future__ import annotations

import io
import json
from collections.abc import Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from harpnext.data.labelsets import IGNORE_INDEX
from pipeline.pointcloud.colors import color_table

if TYPE_CHECKING:
    from PIL import Image, ImageDraw, ImageFont

    Font = ImageFont.FreeTypeFont | ImageFont.ImageFont

BACKGROUND = (18, 18, 22)
TEXT = (230, 230, 230)
WRONG = (255, 40, 40)
RIGHT = (90, 90, 90)
_PAD, _HEAD, _LEGEND_W = 8, 26, 230  # picture layout (pixels): margin, one-line title band, legend width
_TITLE_PX, _TITLE_LINE = 16, 20  # title font size and line height (pixels)

#: a panel's place in the picture: left, top and size (or width, height) in pixels, BEV extent in metres
Panels = dict[str, dict[str, float]]


@dataclass(frozen=True)
class RenderOptions:
    """Picture geometry: BEV side in pixels and half-extent in metres; range image size."""

    bev_px: int = 480
    extent_m: float = 50.0
    range_w: int = 960
    range_h: int = 64
    point_px: int = 2


def bev_pixel(x: np.ndarray, y: np.ndarray, extent: float, size: int) -> tuple[np.ndarray, np.ndarray]:
    """(row, col) in a BEV panel: +x (forward) up, +y (left) to the left, the sensor at the centre."""
    scale = size / (2.0 * extent)
    row = np.floor((extent - np.asarray(x)) * scale).astype(np.int64)
    col = np.floor((extent - np.asarray(y)) * scale).astype(np.int64)
    return row, col


def _splat(img: np.ndarray, row: np.ndarray, col: np.ndarray, rgb: np.ndarray, px: int) -> None:
    """Write ``rgb`` at (row, col) as px x px squares; later points overwrite earlier ones."""
    h, w = img.shape[:2]
    ok = (row >= 0) & (row <= h - px) & (col >= 0) & (col <= w - px)
    idx, rgb = row[ok] * w + col[ok], rgb[ok]
    flat = img.reshape(-1, img.shape[2])
    for dr in range(px):  # px*px vectorised writes, not a loop over points
        for dc in range(px):
            flat[idx + (dr * w + dc)] = rgb


def bev_image(xyz: np.ndarray, rgb: np.ndarray, opts: RenderOptions) -> np.ndarray:
    """(S, S, 3) uint8 bird's-eye view of points with per-point colours."""
    img = np.empty((opts.bev_px, opts.bev_px, 3), dtype=np.uint8)
    img[:] = BACKGROUND
    finite = np.isfinite(xyz).all(axis=1)
    order = np.argsort(np.where(finite, xyz[:, 2], -np.inf), kind="stable")[np.count_nonzero(~finite) :]
    row, col = bev_pixel(xyz[order, 0], xyz[order, 1], opts.extent_m, opts.bev_px)
    _splat(img, row, col, rgb[order], opts.point_px)
    return img


def range_image(xyz: np.ndarray, rgb: np.ndarray, opts: RenderOptions) -> np.ndarray:
    """(H, W, 3) uint8 spherical projection (azimuth across, elevation down), nearest point on top."""
    img = np.empty((opts.range_h, opts.range_w, 3), dtype=np.uint8)
    img[:] = BACKGROUND
    finite = np.isfinite(xyz).all(axis=1)
    pts, col_rgb = xyz[finite], rgb[finite]
    depth = np.linalg.norm(pts, axis=1)
    keep = depth > 1e-3
    pts, col_rgb, depth = pts[keep], col_rgb[keep], depth[keep]
    if len(pts) == 0:
        return img
    az = np.arctan2(pts[:, 1], pts[:, 0])
    el = np.arcsin(np.clip(pts[:, 2] / depth, -1.0, 1.0))
    lo, hi = float(el.min()), float(el.max())
    span = max(hi - lo, 1e-6)
    col = np.floor((1.0 - (az + np.pi) / (2 * np.pi)) * opts.range_w).astype(np.int64) % opts.range_w
    row = np.floor((hi - el) / span * (opts.range_h - 1)).astype(np.int64)
    order = np.argsort(-depth, kind="stable")
    _splat(img, row[order], col[order], col_rgb[order], 1)
    return img


def _font(size: int) -> Font:
    """Pillow's default font at ``size`` pixels, or its fixed bitmap font without FreeType."""
    from PIL import ImageFont

    try:
        return ImageFont.load_default(size=size)
    except TypeError:  # Pillow without FreeType: the fixed bitmap font
        return ImageFont.load_default()


def _break_word(word: str, font: Font, width: int) -> list[str]:
    """``word`` cut into pieces no wider than ``width`` pixels (a long file name has no spaces)."""
    pieces = [""]
    for ch in word:
        if pieces[-1] and font.getlength(pieces[-1] + ch) > width:
            pieces.append("")
        pieces[-1] += ch
    return pieces


def title_lines(title: str, font: Font, width: int) -> list[str]:
    """``title`` wrapped at spaces into lines no wider than ``width`` pixels in ``font``.

    Words wider than a line (a long log name) are cut; the separating spaces are kept inside a
    line and dropped at a break, so the words read in order.
    """
    lines: list[str] = []
    line = ""
    for word in title.split(" "):
        candidate = f"{line} {word}" if line else word
        if not line or font.getlength(candidate) <= width:
            line = candidate
        else:
            lines.append(line.rstrip())
            line = word
        if font.getlength(line) > width:
            *done, line = _break_word(line, font, width)
            lines += done
    if line.strip() or not lines:
        lines.append(line.rstrip())
    return lines


def _draw_title(draw: ImageDraw.ImageDraw, lines: list[str], font: Font) -> None:
    """The title's lines, one under the other, in the band at the top of the picture."""
    for i, line in enumerate(lines):
        draw.text((_PAD, 5 + i * _TITLE_LINE), line, fill=TEXT, font=font)


def _columns(labels: np.ndarray, truth: np.ndarray | None, table: np.ndarray) -> list[tuple[str, np.ndarray]]:
    """(title, per-point colours) of each picture column: the prediction, or truth | prediction | diff."""
    if truth is None:
        return [("prediction", table[labels])]
    wrong = (truth != labels) & (truth != IGNORE_INDEX)
    diff = np.where(wrong[:, None], np.array(WRONG, np.uint8), np.array(RIGHT, np.uint8))
    acc = 1.0 - wrong.sum() / max(int(np.count_nonzero(truth != IGNORE_INDEX)), 1)
    return [
        ("truth", table[truth]),
        ("prediction", table[labels]),
        (f"disagreement ({wrong.sum():,} pts, acc {acc:.1%})", diff),
    ]


def _draw_column(
    canvas: Image.Image,
    draw: ImageDraw.ImageDraw,
    font: Font,
    left: int,
    head: int,
    name: str,
    xyz: np.ndarray,
    rgb: np.ndarray,
    opts: RenderOptions,
) -> Panels:
    """One picture column at ``left``, below ``head``: its BEV with the range image under it; returns
    their places."""
    from PIL import Image

    top, key = head + 18, name.split(" ")[0]
    range_w, range_h = opts.bev_px, max(opts.range_h * 2, 32)
    draw.text((left, head), f"{name}: bird's-eye view", fill=TEXT, font=font)
    canvas.paste(Image.fromarray(bev_image(xyz, rgb, opts)), (left, top))
    rtop = top + opts.bev_px + _PAD + 18
    draw.text((left, top + opts.bev_px + _PAD), f"{key}: range image", fill=TEXT, font=font)
    rimg = Image.fromarray(range_image(xyz, rgb, opts)).resize((range_w, range_h), Image.Resampling.NEAREST)
    canvas.paste(rimg, (left, rtop))
    return {
        f"bev_{key}": {"left": left, "top": top, "size": opts.bev_px, "extent_m": opts.extent_m},
        f"range_{key}": {"left": left, "top": rtop, "width": range_w, "height": range_h},
    }


def _draw_legend(
    draw: ImageDraw.ImageDraw,
    font: Font,
    lx: int,
    head: int,
    labels: np.ndarray,
    truth: np.ndarray | None,
    class_names: Sequence[str],
    table: np.ndarray,
) -> None:
    """The classes present (in truth or prediction) with their predicted share, at column ``lx``."""
    draw.text((lx, head), "classes (predicted share)", fill=TEXT, font=font)
    counts = np.bincount(labels, minlength=256)
    shown = counts + (np.bincount(truth, minlength=256) if truth is not None else 0)
    total = max(int(counts.sum()), 1)
    y = head + 22
    entries = [(c, class_names[c]) for c in range(len(class_names)) if shown[c]]
    if shown[IGNORE_INDEX]:
        entries.append((IGNORE_INDEX, "ignored"))
    for c, name in entries:
        draw.rectangle((lx, y + 2, lx + 12, y + 14), fill=tuple(int(v) for v in table[c]))
        draw.text((lx + 18, y), f"{name} {counts[c] / total:.1%}", fill=TEXT, font=font)
        y += 18
    if truth is not None:
        draw.rectangle((lx, y + 8, lx + 12, y + 20), fill=WRONG)
        draw.text((lx + 18, y + 6), "prediction != truth", fill=TEXT, font=font)


def render_scan(
    xyz: np.ndarray,
    labels: np.ndarray,
    class_names: Sequence[str],
    colors: Sequence[Sequence[int]],
    truth: np.ndarray | None = None,
    title: str = "",
    opts: RenderOptions | None = None,
) -> tuple[Image.Image, Panels]:
    """A PIL image of one scan: BEV panels on top, range images below, a legend on the right.

    With ``truth`` (same length as ``labels``): columns truth | prediction | disagreement.
    Returns (image, panels) where panels maps a panel name to its (left, top, width, height) and
    the BEV extent, for :func:`png_bytes`.
    """
    from PIL import Image, ImageDraw

    opts = opts or RenderOptions()
    xyz = np.asarray(xyz, dtype=np.float32).reshape(-1, 3)
    labels = np.asarray(labels, dtype=np.uint8).reshape(-1)
    if truth is not None:
        truth = np.asarray(truth, dtype=np.uint8).reshape(-1)
    table = color_table(colors)
    columns = _columns(labels, truth, table)
    ncol = len(columns)
    width = _PAD + ncol * (opts.bev_px + _PAD) + _LEGEND_W
    title_font = _font(_TITLE_PX)
    lines = title_lines(title, title_font, width - 2 * _PAD) if title else []
    head = _HEAD + max(len(lines) - 1, 0) * _TITLE_LINE  # the panels move down by the extra title lines
    height = head + 18 + opts.bev_px + _PAD + 18 + max(opts.range_h * 2, 32) + _PAD
    canvas = Image.new("RGB", (width, height), BACKGROUND)
    draw = ImageDraw.Draw(canvas)
    _draw_title(draw, lines, title_font)
    small = _font(13)
    panels: Panels = {}
    for i, (name, rgb) in enumerate(columns):
        panels.update(
            _draw_column(canvas, draw, small, _PAD + i * (opts.bev_px + _PAD), head, name, xyz, rgb, opts)
        )
    _draw_legend(draw, small, _PAD + ncol * (opts.bev_px + _PAD), head, labels, truth, class_names, table)
    return canvas, panels


def png_bytes(image: Image.Image, panels: Panels | None = None) -> bytes:
    """The PNG encoding of ``image``, with ``panels`` as the ``harpnext.panels`` text chunk."""
    from PIL.PngImagePlugin import PngInfo

    info = PngInfo()
    if panels is not None:
        info.add_text("harpnext.panels", json.dumps(panels))
    buf = io.BytesIO()
    image.save(buf, format="PNG", pnginfo=info, compress_level=4)
    return buf.getvalue()
