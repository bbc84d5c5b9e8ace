"""The intensity rule read from the values: which raw full scale a field is in, and when none fits."""

from __future__ import annotations

import numpy as np
import pytest

from pipeline.pointcloud import find_intensity
from pipeline.pointcloud.intensity import source_range


@pytest.mark.parametrize(
    ("values", "dtype", "scale", "fits"),
    [
        ([0, 7, 200], "u1", 255.0, True),
        ([0.0, 0.3, 1.0], "<f4", 1.0, True),
        ([0.0, 0.4, 1.97], "<f4", 1.0, True),  # Luminar: a reflectance, retro-reflectors over 1
        ([0, 1, 2], "<u2", 255.0, False),  # an integer 0..2 is no reflectance, and ≈ 0 of 0..255
        ([0.0, 30.0, 254.0], "<f4", 255.0, True),
        ([0, 300, 65535], "<u2", 65535.0, True),  # a 16-bit field in full
        ([0.0, 0.001, 0.004], "<f4", 1.0, False),  # 8-bit values divided by 65535: ≈ 0
        ([0, 0, 0], "u1", 255.0, False),
        ([-3.0, 5.0], "<f4", 255.0, False),
        ([np.nan, np.nan], "<f4", 255.0, False),
        ([0.0, 1e6], "<f4", 1e6, False),
    ],
)
def test_source_range(values, dtype, scale, fits):
    found = source_range(np.array(values, dtype=dtype))
    assert (found.full_scale, found.fits) == (scale, fits)
    assert bool(found.warning()) is not fits


def test_the_rule_says_why():
    found = source_range(np.array([0.0, 0.5, 1.8], "<f4"))
    assert found.reason == "0..1.8: a reflectance, over 1 on retro-reflectors" and not found.plain
    assert source_range(np.array([0.0, 0.5], "<f4")).plain
    dim = source_range(np.array([0.0, 0.002], "<f4"))
    assert (
        dim.warning()
        == "within 0..1, but at most 0.002: ≈ 0 on that scale; pass --intensity-scale to say the scale"
    )


def test_intensity_names_any_case_and_cloudcompare():
    assert find_intensity(("x", "scalar_Intensity")) == "scalar_Intensity"
    assert find_intensity(("X", "Intensity")) == "Intensity"
    assert find_intensity(("x", "reflectance")) == "reflectance"
    assert find_intensity(("Intensity", "intensity")) == "intensity"  # the exact name first
    assert find_intensity(("reflectance", "i")) == "i"  # by preference, as before
    assert find_intensity(("x", "scalar_time")) is None
