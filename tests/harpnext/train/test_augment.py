"""Each augmentation changes a scan as specified and keeps labels with their points."""

import math

import numpy as np
import pytest

from harpnext.train import mixing
from harpnext.train.augment import (
    AugmentConfig,
    augment_scan,
    flip_x,
    flip_y,
    project,
    random_keep,
    random_scale,
    range_interpolation,
    rotate_z,
    translate_jitter,
)
from tests.helpers.training import aligned, ring_scan


@pytest.fixture
def scan():
    return ring_scan(np.random.default_rng(1))


def rng(seed=0):
    return np.random.default_rng(seed)


def test_rotate_z_keeps_radius_and_height(scan):
    pts, lab = scan
    out, ol = rotate_z(pts, lab, rng())
    assert np.allclose(np.linalg.norm(out[:, :2], axis=1), np.linalg.norm(pts[:, :2], axis=1), atol=1e-4)
    assert np.array_equal(out[:, 2], pts[:, 2]) and not np.allclose(out[:, :2], pts[:, :2])
    # one common angle for all points
    d = np.mod(np.arctan2(out[:, 1], out[:, 0]) - np.arctan2(pts[:, 1], pts[:, 0]), 2 * math.pi)
    assert np.ptp(np.cos(d)) < 1e-3 and aligned(out, ol)


def test_flips(scan):
    pts, lab = scan
    fx, lx = flip_x(pts, lab)
    fy, ly = flip_y(pts, lab)
    assert np.array_equal(fx[:, 0], -pts[:, 0]) and np.array_equal(fx[:, 1:], pts[:, 1:])
    assert np.array_equal(fy[:, 1], -pts[:, 1]) and np.array_equal(fy[:, [0, 2, 3]], pts[:, [0, 2, 3]])
    assert aligned(fx, lx) and aligned(fy, ly)


def test_scale_in_range_and_translation(scan):
    pts, lab = scan
    factors = []
    for s in range(20):
        out, ol = random_scale(pts, lab, rng(s))
        f = out[:, :3] / pts[:, :3]
        assert np.ptp(f) < 1e-5 and aligned(out, ol)
        factors.append(f.mean())
    assert 0.95 <= min(factors) < 0.99 and 1.01 < max(factors) <= 1.05
    out, ol = translate_jitter(pts, lab, rng(), std=0.1)
    shift = out[:, :3] - pts[:, :3]
    assert np.allclose(shift, shift[0], atol=1e-5) and np.abs(shift[0]).max() > 0 and aligned(out, ol)


def test_random_keep_fraction_and_order(scan):
    pts, lab = scan
    for s in range(10):
        out, ol = random_keep(pts, lab, rng(s))
        assert 0.9 * len(pts) - 1 <= len(out) <= len(pts)
        assert aligned(out, ol)
    ids = pts.copy()
    ids[:, 3] = np.arange(len(pts))
    out, _ = random_keep(ids, lab, rng(3), 0.5, 0.5)
    assert len(out) == len(pts) // 2 and np.all(np.diff(out[:, 3]) > 0)  # order preserved
    assert np.array_equal(ids[out[:, 3].astype(int)], out)


def test_range_interpolation_fills_gaps_between_neighbours():
    pts, lab = ring_scan(np.random.default_rng(0), columns=960)  # every other column of 1920 empty
    out, ol = range_interpolation(pts, lab, height=32, width=1920)
    assert np.array_equal(out[: len(pts)], pts) and np.array_equal(ol[: len(pts)], lab)
    new, new_lab = out[len(pts) :], ol[len(pts) :]
    assert len(new) > 0.8 * len(pts)
    rows, cols = project(new, 32, 1920, math.radians(10), math.radians(-30))
    prow, pcol = project(pts, 32, 1920, math.radians(10), math.radians(-30))
    occupied = set(zip(prow.tolist(), pcol.tolist(), strict=False))
    # every new point lands in a pixel that was empty (nearly all; rounding at the pixel edge aside)
    assert np.mean([(r, c) not in occupied for r, c in zip(rows, cols, strict=False)]) > 0.95
    # labels: kept where neighbours agree (intensity is their mean = label), 255 on class borders
    assert aligned(new, new_lab)
    mixed = new_lab == 255
    assert 0 < mixed.sum() < 0.1 * len(new)
    assert np.all(np.rint(new[mixed, 3]) != new[mixed, 3])  # mean of two different labels


def test_range_interpolation_hand_case():
    # three points on one ring at columns c, c+2 and far away: one new point between the first two
    w = 1920

    def col_yaw(c: float) -> float:
        return -((c + 0.5) / w * 2 - 1) * math.pi

    pts = np.array(
        [
            [10 * math.cos(col_yaw(c)), 10 * math.sin(col_yaw(c)), 0.0, i]
            for i, c in enumerate([100, 102, 500])
        ],
        np.float32,
    )
    out, ol = range_interpolation(pts, np.array([3, 3, 4], np.uint8), height=32, width=w)
    assert len(out) == 4 and ol[3] == 3
    assert np.allclose(out[3], (pts[0] + pts[1]) / 2)
    out, ol = range_interpolation(pts, np.array([3, 5, 4], np.uint8), height=32, width=w)
    assert len(out) == 4 and ol[3] == 255


def test_frustum_mix_rows_or_columns():
    a, la = ring_scan(rng(1))
    b, lb = ring_scan(rng(2), radius=20.0)
    b[:, 3] = lb  # intensity still encodes label
    seen = set()
    for s in range(12):
        out, ol = mixing.frustum_mix(a, la, b, lb, rng(s))
        assert aligned(out, ol)
        from_b = np.linalg.norm(out[:, :3], axis=1) > 15
        assert 0.15 < from_b.mean() < 0.85
        pitch = np.arcsin(out[:, 2] / np.linalg.norm(out[:, :3], axis=1))
        yaw = np.arctan2(out[:, 1], out[:, 0])
        # either the source is a function of pitch band (rows) or of a half-plane of azimuth (columns)
        by_yaw = (
            np.mod(yaw[from_b] - yaw[from_b].min(), 2 * math.pi).max() <= math.pi + 0.05
            or np.ptp(np.mod(yaw[from_b], 2 * math.pi)) <= math.pi + 0.05
        )
        seen.add("columns" if by_yaw and np.ptp(pitch[from_b]) > 0.6 else "rows")
    assert seen == {"rows", "columns"}


def test_instance_copy_adds_only_rare_classes():
    a, la = ring_scan(rng(1))
    b, lb = ring_scan(rng(2), radius=20.0)
    out, ol = mixing.instance_copy(a, la, b, lb, rng(), classes=np.array([1, 6]))
    assert np.array_equal(out[: len(a)], a)
    assert set(np.unique(ol[len(a) :]).tolist()) == {1, 6}
    assert len(out) - len(a) == np.isin(lb, [1, 6]).sum() and aligned(out, ol)


def test_polarmix_swaps_sector_and_pastes_rotated_instances():
    a, la = ring_scan(rng(1))
    b, lb = ring_scan(rng(2), radius=20.0)
    out, ol = mixing.polarmix(a, la, b, lb, rng(0), classes=np.array([5]), swap_prob=1.0)
    assert aligned(out, ol)
    n5 = (lb == 5).sum()
    from_b = np.linalg.norm(out[:, :3], axis=1) > 15
    # three copies (original + two rotations) of the class-5 points, plus the swapped sector
    assert (ol[from_b] == 5).sum() >= 3 * n5
    assert from_b.sum() > 3 * n5


def test_instance_cutmix_places_instances_on_surface():
    a, la = ring_scan(rng(1))
    a[:, 2] = -1.5  # a flat ground ring
    la[:] = np.where(np.arange(len(la)) % 2 == 0, 8, 12)  # road / building
    a[:, 3] = la
    b, lb = ring_scan(rng(2), radius=20.0)
    out, ol = mixing.instance_cutmix(
        a, la, b, lb, rng(0), classes=np.array([1, 5]), surface=np.array([8]), max_instances=3
    )
    assert aligned(out, ol)
    added, added_lab = out[len(a) :], ol[len(a) :]
    assert set(np.unique(added_lab).tolist()) <= {1, 5} and len(added) > 0
    # instances rest on the road: lowest point of the pasted points at road height, near the ring
    assert added[:, 2].min() == pytest.approx(-1.5, abs=0.3)
    r = np.linalg.norm(added[:, :2], axis=1)
    assert r.min() > 5 and r.max() < 16
    # at most 3 instances per class: per class, no more points than its 3 largest instances hold,
    # and fewer points than all its instances (the other scan has more than 3 of some class)
    idx, inst, cls = mixing.grid_instances(b, lb, np.array([1, 5]))
    sizes = np.bincount(inst, minlength=len(cls))
    assert max((cls == c).sum() for c in (1, 5)) > 3
    for c in (1, 5):
        assert (added_lab == c).sum() <= np.sort(sizes[cls == c])[-3:].sum()
    assert len(added) < len(idx)
    # without a binding cap every instance is pasted
    everything, _ = mixing.instance_cutmix(
        a, la, b, lb, rng(0), classes=np.array([1, 5]), surface=np.array([8]), max_instances=len(cls)
    )
    assert len(everything) - len(a) == len(idx)


def test_pipeline_applies_every_augmentation_with_its_probability():
    a, la = ring_scan(rng(1))
    b, lb = ring_scan(rng(2), radius=20.0)
    cfg = AugmentConfig.for_preset("semantickitti")
    cfg = AugmentConfig(
        **{
            **cfg.to_dict(),
            **dict.fromkeys(
                ("frustum_mix", "polarmix", "cutmix", "instance_copy", "range_interp", "keep"), 1.0
            ),
        }
    )
    la2 = np.where(la < 3, 8, la).astype(np.uint8)  # some road for cutmix
    a[:, 3] = la2
    out, ol, original = augment_scan(a, la2, rng(0), cfg, "semantickitti", other=(b, lb))
    assert aligned(out[original], ol[original])
    assert (~original).sum() > 0 and np.all(np.flatnonzero(~original) >= original.sum())
    off = AugmentConfig.none()
    same, sl, orig = augment_scan(a, la2, rng(0), off, "semantickitti", other=(b, lb))
    assert np.array_equal(same, a) and np.array_equal(sl, la2) and orig.all()


def test_pipeline_probability_is_respected():
    a, la = ring_scan(rng(1), columns=90)
    cfg = AugmentConfig(**{**AugmentConfig.none().to_dict(), "flip_x": 0.5})
    flipped = sum(not np.array_equal(augment_scan(a, la, rng(s), cfg, "nuscenes")[0], a) for s in range(200))
    assert 70 < flipped < 130


def test_unknown_class_name_is_an_error():
    a, la = ring_scan(rng(1), columns=90)
    cfg = AugmentConfig(
        **{
            **AugmentConfig.none().to_dict(),
            "instance_copy": 1.0,
            "instance_copy_classes": ("unicorn",),
        }
    )
    with pytest.raises(ValueError):
        augment_scan(a, la, rng(0), cfg, "nuscenes", other=(a, la))
