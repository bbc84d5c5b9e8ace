"""Pre-processing: the 8 encoder inputs, pixel indices and counts, padding rows, the shape ladder.

Points are placed at chosen pixels of the nuScenes range image (32 x 480, fov +10 / -30 degrees) by
inverting the projection, so every expected row, column and pixel index is known exactly.
"""

import itertools
import math

import numpy as np
import pytest
import torch

from harpnext import get_preset
from harpnext.model.preprocess import batch_index, ladder_size, preprocess

P = get_preset("nuscenes")
ROW_DEG = (P.fov_up_deg - P.fov_down_deg) / P.height  # 1.25 degrees per row
COL_DEG = 360.0 / P.width  # 0.75 degrees per column


def at_pixel(row: int, col: int, depth: float, intensity: float, dr: float = 0.5, dc: float = 0.5):
    """(x, y, z, intensity) of a point at ``depth`` seen at (row + dr, col + dc) of the range image."""
    yaw = math.radians(COL_DEG * (col + dc) - 180.0)  # the projection's yaw is -atan2(y, x)
    pitch = math.radians(P.fov_up_deg - ROW_DEG * (row + dr))
    return [
        depth * math.cos(pitch) * math.cos(-yaw),
        depth * math.cos(pitch) * math.sin(-yaw),
        depth * math.sin(pitch),
        intensity,
    ]


def two_scans() -> np.ndarray:
    """Scan 0: A and B share pixel (12, 100), C is alone at (3, 400); scan 1: D alone at (12, 100)."""
    return np.array(
        [
            at_pixel(12, 100, 10.0, 5.0, dr=0.3, dc=0.3),
            at_pixel(12, 100, 14.0, 7.0, dr=0.7, dc=0.6),
            at_pixel(3, 400, 20.0, 9.0),
            at_pixel(12, 100, 8.0, 11.0),
        ],
        dtype=np.float64,
    )


def image_pixel(scan: int, row: int, col: int) -> int:
    return (scan * P.height + row) * P.width + col


def test_features_pixels_and_counts():
    pts = two_scans()
    # a fifth column (e.g. ring) is ignored; float64 input becomes float32
    extra = np.concatenate([pts, np.full((4, 1), 99.0)], axis=1)
    b = preprocess(torch.from_numpy(extra), [3, 1], P)
    assert b.batch.tolist() == [0, 0, 0, 1]
    assert b.rows.tolist() == [12, 12, 3, 12] and b.cols.tolist() == [100, 100, 400, 100]
    expected_pixels = [image_pixel(0, 12, 100)] * 2 + [image_pixel(0, 3, 400), image_pixel(1, 12, 100)]
    assert b.pixel.tolist() == expected_pixels
    assert b.pixel.dtype == b.rows.dtype == b.cols.dtype == b.batch.dtype == torch.int64
    assert (b.batch_size, b.height, b.width) == (2, 32, 480)
    assert b.num_points == -1 and b.num_real == 4

    p32 = pts.astype(np.float32)
    assert b.points.dtype == torch.float32 and b.points.shape == (4, 4)
    np.testing.assert_array_equal(b.points.numpy(), p32)
    f = b.features.numpy()
    assert f.dtype == np.float32 and f.shape == (4, 8)
    np.testing.assert_array_equal(f[:, :4], p32)  # x, y, z, intensity as given
    np.testing.assert_allclose(f[:, 4], [10.0, 14.0, 20.0, 8.0], rtol=1e-6)  # depth
    # xyz minus the mean xyz of the point's pixel: A and B share one, C and D (other scan) are alone
    mean_ab = p32[:2, :3].mean(axis=0)
    np.testing.assert_allclose(f[:2, 5:], p32[:2, :3] - mean_ab, atol=1e-5)
    assert np.abs(f[:2, 5:]).min() > 0.01
    np.testing.assert_allclose(f[2:, 5:], 0.0, atol=1e-5)

    # one count per pixel of every image of the batch, real points only
    assert b.pixel_count.dtype == torch.int64 and b.pixel_count.shape == (2 * 32 * 480,)
    occupied = torch.nonzero(b.pixel_count).flatten().tolist()
    assert occupied == sorted(set(expected_pixels))
    assert b.pixel_count[occupied].tolist() == [1, 2, 1]  # (3, 400), (12, 100) twice, scan 1


def test_empty_scans_keep_their_place_in_the_batch():
    pts = two_scans()[[0, 2, 3]]
    b = preprocess(torch.from_numpy(pts), torch.tensor([1, 0, 2], dtype=torch.int32), P)
    assert b.batch.tolist() == [0, 2, 2] and b.batch_size == 3
    assert b.pixel.tolist() == [image_pixel(0, 12, 100), image_pixel(2, 3, 400), image_pixel(2, 12, 100)]
    assert b.pixel_count.shape == (3 * 32 * 480,)


@pytest.mark.parametrize("dtype", [np.int16, np.uint8, np.int64])
def test_batch_index_from_counts_of_any_integer_type(dtype):
    sizes = torch.from_numpy(np.array([2, 0, 3], dtype=dtype))
    index = batch_index(sizes, "cpu")
    assert index.dtype == torch.int64 and index.tolist() == [0, 0, 2, 2, 2]


@pytest.mark.parametrize("padded_size", [5, 8])
def test_padding_rows_copy_the_last_point(padded_size):
    pts = torch.from_numpy(two_scans())
    plain = preprocess(pts, [3, 1], P)
    b = preprocess(pts, [3, 1], P, padded_size=padded_size)
    assert b.num_points == 4 and b.num_real == 4 and b.batch_size == 2
    take = [0, 1, 2, 3] + [3] * (padded_size - 4)
    for name in ("points", "batch", "rows", "cols", "pixel", "features"):
        got, want = getattr(b, name), getattr(plain, name)
        assert got.shape[0] == padded_size and got.dtype == want.dtype, name
        assert torch.equal(got, want[take]), name
    assert torch.equal(b.pixel_count, plain.pixel_count)  # counts of real points only
    # stride indices of padding rows follow the copied point too
    assert b.pixel_at_stride(2).tolist() == plain.pixel_at_stride(2)[take].tolist()


def test_one_point_is_padded():
    pts = torch.tensor([at_pixel(5, 7, 3.0, 1.0)])
    b = preprocess(pts, [1], P, padded_size=3)
    assert b.num_real == 1 and b.points.shape == (3, 4)
    assert b.pixel.tolist() == [image_pixel(0, 5, 7)] * 3
    assert torch.equal(b.features, b.features[:1].expand(3, 8))


@pytest.mark.parametrize("padded_size", [None, 2, 4])
def test_no_padding_unless_larger_than_the_point_count(padded_size):
    b = preprocess(torch.from_numpy(two_scans()), [3, 1], P, padded_size=padded_size)
    assert b.num_points == -1 and b.num_real == 4 and b.features.shape == (4, 8)


def test_an_empty_batch_is_not_padded():
    b = preprocess(torch.zeros(0, 4), [0], P, padded_size=256)
    assert b.num_points == -1 and b.num_real == 0
    assert b.features.shape == (0, 8) and b.pixel.shape == (0,)
    assert b.pixel_count.shape == (32 * 480,) and int(b.pixel_count.sum()) == 0


def test_pixel_at_stride():
    # odd rows and columns: integer division matters
    pts = torch.tensor(
        [at_pixel(13, 101, 5.0, 0.0), at_pixel(31, 479, 5.0, 0.0), at_pixel(13, 101, 5.0, 0.0)]
    )
    b = preprocess(pts, [2, 1], P)
    assert b.rows.tolist() == [13, 31, 13] and b.cols.tolist() == [101, 479, 101]
    assert b.pixel_at_stride(1) is b.pixel
    # stride 2: a 16 x 240 image per scan; stride 4: 8 x 120
    s2 = b.pixel_at_stride(2)
    assert s2.dtype == torch.int64
    assert s2.tolist() == [6 * 240 + 50, 15 * 240 + 239, (16 + 6) * 240 + 50]
    s4 = b.pixel_at_stride(4)
    assert s4.dtype == torch.int64
    assert s4.tolist() == [3 * 120 + 25, 7 * 120 + 119, (8 + 3) * 120 + 25]


@pytest.mark.parametrize("shape", [(5, 3), (5,), (2, 5, 4)])
def test_points_of_the_wrong_shape_are_refused(shape):
    message = f"points must be (N, 4) x, y, z, intensity; got {shape}"
    with pytest.raises(ValueError) as err:
        preprocess(torch.ones(shape), [5], P)
    assert str(err.value) == message


def test_ladder_size_boundaries():
    assert [ladder_size(n) for n in (-5, 0, 1, 255, 256, 257)] == [0, 0, 256, 256, 256, 512]
    # from 2**k up the step is 2**(k - 3): 512 from 4,096, 2,048 from 16,384
    assert [ladder_size(n) for n in (4095, 4096, 4097, 4608, 4609)] == [4096, 4096, 4608, 4608, 5120]
    assert [ladder_size(n) for n in (16_383, 16_384, 16_385)] == [16_384, 16_384, 18_432]
    assert all(type(ladder_size(n)) is int for n in (0, 1, 3000, 100_000))


def test_ladder_has_112_rungs_up_to_2_pow_24():
    rungs, n = [], 1
    while n <= 2**24 and len(rungs) < 200:  # monotonic: the next rung is the size of the next count
        rungs.append(ladder_size(n))
        assert rungs[-1] >= n
        n = rungs[-1] + 1
    assert len(rungs) == 112 and rungs[-1] == 2**24
    assert all(ladder_size(r) == r for r in rungs)
    assert all(b - a <= a / 8 or b <= 2048 for a, b in itertools.pairwise(rungs))  # at most 12.5 % padding
