"""The intensity rule: what raw full scale an intensity field is in, read from its values.

The labeller scales intensity to the preset's training range (nuScenes 0..255, SemanticKITTI 0..1),
so it must first know what the sensor's numbers mean. ``source_range`` decides it from one scan
(a topic's first), in this order:

- a one-byte integer field: 0..255;
- every finite value within 0..1: 0..1;
- a float field within 0..2: 0..1, a calibrated reflectance (1 = white, retro-reflectors above);
- within 0..255: 0..255;
- within 0..65535: 0..65535 (a 16-bit field used in full);
- anything else (negative values, nothing finite, beyond 16 bits) fits no rule: 0..255 is assumed
  (or the scan's maximum, beyond 16 bits) and the caller warns.

A rule that fits but leaves every value under 1 % of its full scale (all zeros, a 0..1 field
holding 0..0.004) also warns: the network would see ≈ 0.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

#: below this share of the full scale, the whole scan reaches the network as ≈ 0
DIM_SHARE = 0.01


@dataclass(frozen=True)
class SourceRange:
    """An intensity field's raw range: 0..``full_scale``, why, and whether any rule fits."""

    full_scale: float  # the raw value of the brightest return
    reason: str  # the rule that decided (for info and the rule text)
    low: float | None = None  # the scan's finite extremes (None: nothing finite)
    high: float | None = None
    fits: bool = True  # False: no rule fits, or the values are ≈ 0 on the scale; warn

    @property
    def plain(self) -> bool:
        """True for the rules the range says by itself (8-bit field, within 0..1, within 0..255)."""
        return self.fits and self.reason in ("8-bit field", "within 0..1", "within 0..255")

    def warning(self) -> str:
        """What is wrong, for a warning; empty when the rule fits."""
        return "" if self.fits else f"{self.reason}; pass --intensity-scale to say the scale"


def source_range(values: np.ndarray) -> SourceRange:
    """The raw range of one scan's intensity ``values`` by the rules of this module."""
    finite = values[np.isfinite(values)] if values.dtype.kind == "f" else values
    lo = float(finite.min()) if finite.size else None
    hi = float(finite.max()) if finite.size else None
    if values.dtype.kind in "ui" and values.dtype.itemsize == 1:
        return _dimness(SourceRange(255.0, "8-bit field", lo, hi))
    if lo is None or hi is None:
        return SourceRange(255.0, "no finite values: no rule fits, 0..255 assumed", fits=False)
    if lo < 0.0:
        why = f"negative values ({lo:g}..{hi:g}): no rule fits, 0..255 assumed"
        return SourceRange(255.0, why, lo, hi, fits=False)
    if hi <= 1.0:
        return _dimness(SourceRange(1.0, "within 0..1", lo, hi))
    if values.dtype.kind == "f" and hi <= 2.0:
        return SourceRange(1.0, f"0..{hi:.3g}: a reflectance, over 1 on retro-reflectors", lo, hi)
    if hi <= 255.0:
        return _dimness(SourceRange(255.0, "within 0..255", lo, hi))
    if hi <= 65535.0:
        return _dimness(SourceRange(65535.0, "within 0..65535: 16-bit", lo, hi))
    return SourceRange(hi, f"0..{hi:g}, beyond 16 bits: no rule fits, scaled by its maximum", lo, hi, False)


def _dimness(found: SourceRange) -> SourceRange:
    """``found``, marked as not fitting when every value is under ``DIM_SHARE`` of its full scale."""
    if found.high is None or found.high >= DIM_SHARE * found.full_scale:
        return found
    return SourceRange(
        found.full_scale,
        f"{found.reason}, but at most {found.high:g}: ≈ 0 on that scale",
        found.low,
        found.high,
        fits=False,
    )
