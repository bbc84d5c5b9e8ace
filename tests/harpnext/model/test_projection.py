"""Spherical projection against the paper's formula, seam and FOV edge cases, nearest-point winner."""

import math

import numpy as np
import pytest
import torch

from harpnext import get_preset
from harpnext.model.preprocess import preprocess
from harpnext.model.projection import nearest_winner, spherical_projection

P = get_preset("nuscenes")


def formula(xyz: np.ndarray, h: int, w: int, up_deg: float, down_deg: float):
    """Eq. 1 of the paper in float64, clamped."""
    up, down = math.radians(up_deg), math.radians(down_deg)
    fov = abs(up) + abs(down)
    d = np.linalg.norm(xyz, axis=1)
    u = 0.5 * (1 - np.arctan2(xyz[:, 1], xyz[:, 0]) / math.pi) * w
    v = (1 - (np.arcsin(xyz[:, 2] / d) + abs(down)) / fov) * h
    return (
        np.clip(np.floor(v), 0, h - 1).astype(int),
        np.clip(np.floor(u), 0, w - 1).astype(int),
        u,
        v,
    )


def project(xyz: np.ndarray, preset=P):
    rows, cols = spherical_projection(
        torch.from_numpy(xyz.astype(np.float32)),
        preset.height,
        preset.width,
        preset.fov_up,
        preset.fov_down,
    )
    return rows.numpy(), cols.numpy()


@pytest.mark.parametrize("name", ["nuscenes", "semantickitti"])
def test_random_points_match_formula(name):
    preset = get_preset(name)
    rng = np.random.default_rng(0)
    xyz = rng.normal(0, 20, (20000, 3))
    xyz[:, 2] *= 0.2
    xyz = xyz.astype(np.float32)
    rows, cols = project(xyz, preset)
    ref_r, ref_c, u, v = formula(
        xyz.astype(np.float64), preset.height, preset.width, preset.fov_up_deg, preset.fov_down_deg
    )
    # float32 vs float64 may disagree only for points within rounding of a pixel border
    near_border_u = np.abs(u - np.round(u)) < 1e-3
    near_border_v = np.abs(v - np.round(v)) < 1e-3
    assert np.all((cols == ref_c) | near_border_u)
    assert np.all((rows == ref_r) | near_border_v)
    assert (cols != ref_c).sum() + (rows != ref_r).sum() <= 5


def test_azimuth_seam_and_axes():
    xyz = np.array(
        [
            [-10.0, 0.0, 0.0],  # yaw = -pi -> u = 0
            [-10.0, -0.0, 0.0],  # atan2(-0, -10) = -pi -> yaw = +pi -> u = W, clamped
            [-10.0, 1e-4, 0.0],  # just left of the seam
            [-10.0, -1e-4, 0.0],  # just right of the seam
            [10.0, 0.0, 0.0],  # straight ahead -> centre column
            [0.0, 10.0, 0.0],
        ],  # left (+y) -> yaw = -pi/2 -> quarter width
        dtype=np.float32,
    )
    rows, cols = project(xyz)
    assert list(cols) == [0, P.width - 1, 0, P.width - 1, P.width // 2, P.width // 4]
    # z = 0: pitch 0 -> v = (1 - |fov_down| / fov) * H = 8, exactly on the border of rows 7 and 8;
    # float32 rounding of the angles decides (as in the official code), but all points agree
    assert len(set(rows.tolist())) == 1 and rows[0] in (7, 8)
    above = project(np.array([[10.0, 0.0, 0.05]], dtype=np.float32))[0]
    below = project(np.array([[10.0, 0.0, -0.05]], dtype=np.float32))[0]
    assert above[0] == 7 and below[0] == 8


def test_points_outside_fov_are_clamped():
    xyz = np.array([[10, 0, 20.0], [10, 0, -40.0], [0.1, 0, 100.0], [0.1, 0, -100.0]], dtype=np.float32)
    rows, _ = project(xyz)
    assert list(rows) == [0, P.height - 1, 0, P.height - 1]


def test_preprocess_features_and_pixel_index():
    # the first two points share one pixel of the first image; the third is alone in the second
    pts = np.array([[10, -0.01, -0.3, 5], [10, -0.02, -0.31, 7], [0, 10, 1, 9]], dtype=np.float32)
    batch = preprocess(torch.from_numpy(pts), [2, 1], P)
    assert batch.batch.tolist() == [0, 0, 1]
    assert batch.pixel.tolist()[2] >= P.height * P.width  # second scan lives in the second image
    assert batch.pixel[0] == batch.pixel[1]
    f = batch.features.numpy()
    np.testing.assert_allclose(f[:, 4], np.linalg.norm(pts[:, :3], axis=1), rtol=1e-6)
    # offsets from the pixel's mean point: equal and opposite for the pair, and not zero
    mean = pts[:2, :3].mean(axis=0)
    np.testing.assert_allclose(f[:2, 5:8], pts[:2, :3] - mean, atol=1e-6)
    assert np.abs(f[0, 5:8]).max() > 1e-3
    np.testing.assert_allclose(f[2, 5:], 0, atol=1e-6)  # alone in its pixel
    assert int(batch.pixel_count.sum()) == 3


def test_nearest_point_wins_deterministically():
    rng = np.random.default_rng(1)
    n, pixels = 5000, 300
    pixel = torch.from_numpy(rng.integers(0, pixels, n))
    depth = torch.from_numpy(rng.integers(1, 20, n).astype(np.float32))  # many exact ties
    winner = nearest_winner(pixel, depth, pixels + 5)
    assert (winner[pixels:] == -1).all()
    for p in range(0, pixels, 37):
        members = torch.nonzero(pixel == p).flatten()
        if members.numel() == 0:
            assert winner[p] == -1
            continue
        best = members[depth[members] == depth[members].min()].min()
        assert winner[p] == best
    # same answer on a permuted input, mapped back through the permutation
    perm = torch.from_numpy(rng.permutation(n))
    winner_p = nearest_winner(pixel[perm], depth[perm], pixels + 5)
    occupied = winner >= 0
    assert torch.equal(depth[winner[occupied]], depth[perm][winner_p[occupied]])
    assert torch.equal(nearest_winner(pixel, depth, pixels + 5), winner)


@pytest.mark.parametrize("dtype", [torch.float64, torch.float16])
def test_nearest_winner_accepts_any_float_depth(dtype):
    # depths of another float type than the default work as float32 does: the per-pixel minimum is
    # built in the depth's own dtype
    pixel = torch.tensor([2, 0, 2, 2, 0])
    depth = torch.tensor([3.0, 1.5, 2.0, 2.0, 4.0], dtype=dtype)
    assert nearest_winner(pixel, depth, 4).tolist() == [1, -1, 2, -1]


def test_nearest_winner_stays_on_the_inputs_device():
    # every intermediate tensor is made on the inputs' device (a CPU one next to a CUDA input
    # fails); the meta device checks that without a GPU, as it refuses to mix devices too
    pixel = torch.tensor([2, 0, 2], device="meta")
    depth = torch.tensor([3.0, 1.5, 2.0], device="meta")
    winner = nearest_winner(pixel, depth, 4)
    assert winner.device.type == "meta" and winner.dtype == torch.int64 and winner.shape == (4,)
