"""Temporal fusion on constructed scans: corrections, moving things, the window, the voxel search."""

import numpy as np
import pytest
import torch

from harpnext.errors import InputError
from harpnext.fusion import (
    Neighbour,
    ScanVotes,
    TemporalFusion,
    VoxelVotes,
    flat_mask,
    fuse_votes,
    movable_mask,
    neighbour_offsets,
)

# small tensors throughout: a second intra-op thread only adds waiting (20-40x on a busy 2-core machine)
pytestmark = pytest.mark.usefixtures("one_torch_thread")

C = 16
CAR, TRAILER, TRUCK, ROAD, SIDEWALK, MANMADE, VEG = 3, 8, 9, 10, 12, 14, 15
MOVABLE = movable_mask("nuscenes16")
FLAT = flat_mask("nuscenes16")


def pose_at(x: float) -> np.ndarray:
    """Sensor at (x, 0, 0), turned a little so that frames differ by more than a shift."""
    yaw = 0.02 * x
    m = np.eye(4)
    m[:2, :2] = [[np.cos(yaw), -np.sin(yaw)], [np.sin(yaw), np.cos(yaw)]]
    m[0, 3] = x
    return m


def in_frame(world: np.ndarray, pose: np.ndarray) -> torch.Tensor:
    """World points (N, 3) in the sensor frame of ``pose``."""
    inv = np.linalg.inv(pose)
    return torch.as_tensor(world @ inv[:3, :3].T + inv[:3, 3], dtype=torch.float32)


def one_hot(labels: np.ndarray, p: float) -> torch.Tensor:
    """Probabilities ``p`` on ``labels``, the rest spread evenly."""
    out = torch.full((len(labels), C), (1 - p) / (C - 1))
    out[torch.arange(len(labels)), torch.as_tensor(labels)] = p
    return out


def wall(n: int = 400) -> np.ndarray:
    """A wall 10 m to the left along x in 0..20 m, 0.1 m grid."""
    g = np.stack(np.meshgrid(np.arange(0, 20, 0.1), np.arange(0, 2, 0.1)), -1).reshape(-1, 2)
    return np.column_stack([g[: n * 10, 0], np.full(min(len(g), n * 10), 10.0), g[: n * 10, 1]])


def fuse_centre(scans: list[tuple[np.ndarray, torch.Tensor]], offsets=(1, 2), **kw) -> torch.Tensor:
    """Fused probabilities of the middle one of ``scans`` ((world points, probs) at x = 0, 1, ...)."""
    window = TemporalFusion(offsets, MOVABLE, **kw)
    out = []
    for i, (world, probs) in enumerate(scans):
        pose = pose_at(float(i))
        out += window.push(
            ScanVotes(i, in_frame(world, pose), probs, torch.ones(len(world), dtype=torch.bool), pose)
        )
    out += window.finish()
    return {o.key: o for o in out}[len(scans) // 2].probs


def test_a_wrong_label_takes_the_neighbours_right_one():
    pts = wall()
    patch = (pts[:, 0] > 8) & (pts[:, 0] < 10)
    wrong = np.where(patch, VEG, MANMADE)
    scans = [(pts, one_hot(np.full(len(pts), MANMADE), 0.9)) for _ in range(5)]
    scans[2] = (pts, one_hot(wrong, 0.6))
    fused = fuse_centre(scans).argmax(1).numpy()
    assert (fused[patch] == MANMADE).all() and (fused == MANMADE).all()
    assert (scans[2][1].argmax(1).numpy()[patch] == VEG).all()  # what it was without fusion


def test_a_moving_car_keeps_its_label():
    road = wall()
    car = road.copy()  # where the car is in the middle scan, the scans before and after see road
    scans = [(road, one_hot(np.full(len(road), ROAD), 0.95)) for _ in range(5)]
    scans[2] = (car, one_hot(np.full(len(car), CAR), 0.55))
    fused = fuse_centre(scans)
    assert (fused.argmax(1).numpy() == CAR).all()
    # without the gate (every vote counts) the car would take the road's label
    ungated = (scans[2][1] + sum(s[1] * 1.0 for i, s in enumerate(scans) if i != 2)) / 5
    assert (ungated.argmax(1).numpy() == ROAD).all()


def test_a_parked_car_seen_by_the_neighbours_wins():
    pts = wall()
    centre = (pts, one_hot(np.full(len(pts), ROAD), 0.5))
    parked = [(pts, one_hot(np.full(len(pts), CAR), 0.9)) for _ in range(5)]
    parked[2] = centre
    assert (fuse_centre(parked).argmax(1).numpy() == CAR).all()


def votes_of(
    label: int, p: float, ratio: float, side: int, n: int = 50, offset: int = 0, found: bool = True
) -> Neighbour:
    """A neighbour voting ``label`` at every point, having seen it ``1 / ratio`` times as far away."""
    seen = torch.full((n,), found, dtype=torch.bool)
    return Neighbour(one_hot(np.full(n, label), p), seen, torch.full((n,), ratio), side, offset)


def test_a_moving_trucks_cab_does_not_relabel_its_trailer():
    # the trailer's front, where the earlier scans saw the cab (it drove on) and the later ones nothing
    own = one_hot(np.full(50, TRAILER), 0.45)
    past = [votes_of(TRUCK, 0.9, 1.0, -1, offset=d) for d in (1, 2)]
    future = [votes_of(ROAD, 0.9, 1.0, 1, offset=d, found=False) for d in (1, 2)]
    ranges = torch.full((50,), 10.0)
    agreed = fuse_votes(own, past + future, MOVABLE, ranges, movable_agreed=True)
    assert (agreed.argmax(1) == TRAILER).all()
    assert (fuse_votes(own, past + future, MOVABLE, ranges).argmax(1) == TRUCK).all()  # one-sided


def test_a_parked_truck_seen_alike_before_and_after_corrects_the_scan():
    own = one_hot(np.full(50, CAR), 0.4)
    both = [votes_of(TRUCK, 0.9, 1.0, side, offset=d) for d in (1, 2) for side in (-1, 1)]
    fused = fuse_votes(own, both, MOVABLE, torch.full((50,), 10.0), movable_agreed=True)
    assert (fused.argmax(1) == TRUCK).all()


def test_the_neighbour_that_saw_the_place_from_farther_counts_more():
    own = one_hot(np.full(50, VEG), 0.5)
    farther, closer = votes_of(MANMADE, 0.8, 0.5, -1), votes_of(ROAD, 0.9, 2.0, 1)
    fused = fuse_votes(own, [farther, closer], MOVABLE, torch.full((50,), 10.0))
    assert (fused.argmax(1) == MANMADE).all()
    # with equal weights the closer, surer view would win
    even = fuse_votes(own, [farther, closer], MOVABLE, torch.full((50,), 10.0), range_power=0.0)
    assert (even.argmax(1) == ROAD).all()


def test_flat_ground_keeps_what_the_scan_saw_close_by():
    # a kerb's sidewalk, seen close by; the neighbours saw the place from twice as far and call it road
    own = one_hot(np.full(50, SIDEWALK), 0.5)
    farther = [votes_of(ROAD, 0.6, 0.5, side, offset=1) for side in (-1, 1)]
    ranges = torch.full((50,), 10.0)
    assert (fuse_votes(own, farther, MOVABLE, ranges, flat=FLAT).argmax(1) == SIDEWALK).all()
    assert (fuse_votes(own, farther, MOVABLE, ranges).argmax(1) == ROAD).all()  # uncapped: 4x each
    # a wall's votes are not flat: the farther view still wins there
    walls = [votes_of(MANMADE, 0.6, 0.5, side, offset=1) for side in (-1, 1)]
    assert (fuse_votes(own, walls, MOVABLE, ranges, flat=FLAT).argmax(1) == MANMADE).all()
    assert FLAT.sum() == 4 and not (FLAT & MOVABLE).any()


def test_a_far_point_takes_no_movable_votes():
    own = one_hot(np.full(50, MANMADE), 0.5)
    cars = [votes_of(CAR, 0.9, 1.0, -1), votes_of(CAR, 0.9, 1.0, 1)]
    ranges = torch.where(torch.arange(50) < 25, 10.0, 40.0)
    fused = fuse_votes(own, cars, MOVABLE, ranges).argmax(1)
    assert (fused[:25] == CAR).all() and (fused[25:] == MANMADE).all()
    assert (fuse_votes(own, cars, MOVABLE, ranges, far_m=100.0).argmax(1) == CAR).all()


def test_the_window_holds_only_what_it_needs_and_keeps_order():
    pts = wall(20)
    window = TemporalFusion((1, 3), MOVABLE)
    keys, neighbours = [], []
    for i in range(30):
        pose = pose_at(0.5 * i)
        probs = one_hot(np.full(len(pts), MANMADE), 0.8)
        for out in window.push(
            ScanVotes(i, in_frame(pts, pose), probs, torch.ones(len(pts), dtype=torch.bool), pose)
        ):
            keys.append(out.key)
            neighbours.append(out.neighbours)
        assert window.held <= 2 * 3 + 1 and window.waiting <= 3 + 1
        assert len(keys) == max(0, i - 3 + 1)  # output runs `reach` scans behind the input
    for out in window.finish():
        keys.append(out.key)
        neighbours.append(out.neighbours)
    assert keys == list(range(30))
    assert neighbours[0] == 2 and neighbours[15] == 4 and neighbours[-1] == 2  # ends: what exists


def test_a_scan_without_a_pose_passes_through():
    pts = wall(20)
    window = TemporalFusion((1,), MOVABLE)
    probs = [one_hot(np.full(len(pts), k), 0.9) for k in (MANMADE, VEG, MANMADE)]
    poses = [pose_at(0), None, pose_at(2)]
    valid = torch.ones(len(pts), dtype=torch.bool)
    out = []
    for i in range(3):
        frame = in_frame(pts, poses[i] if poses[i] is not None else np.eye(4))
        out += window.push(ScanVotes(i, frame, probs[i], valid, poses[i]))
    out += window.finish()
    assert out[1].neighbours == 0 and torch.equal(out[1].probs, probs[1]) and window.unposed == 1
    assert out[0].neighbours == 0  # its only neighbour had no pose to vote with


def test_voxel_search_matches_brute_force():
    g = torch.Generator().manual_seed(0)
    ref = torch.rand(3000, 3, generator=g) * 10
    q = torch.rand(2000, 3, generator=g) * 10
    votes = VoxelVotes.build(ref, torch.rand(3000, C, generator=g), 0.3)
    index, dist = votes.nearest(q, 0.3)
    brute = (q.unsqueeze(1) - votes.centroid.unsqueeze(0)).norm(dim=2)
    best, which = brute.min(dim=1)
    hit = best <= 0.3
    clear = (best - 0.3).abs() > 1e-5  # rounding decides at the radius itself
    assert int(hit.sum()) > 500 and torch.equal((index >= 0)[clear], hit[clear])
    both = hit & (index >= 0)
    torch.testing.assert_close(dist[both], best[both])
    assert torch.equal(index[both], which[both])


def test_offsets_spread_over_seconds_and_ranges_are_checked():
    assert neighbour_offsets(4, 0.1) == (5, 10, 20, 30)
    assert neighbour_offsets(1, 0.05) == (10,)
    with pytest.raises(InputError, match="--temporal takes 1 to 8"):
        neighbour_offsets(9, 0.1)
    with pytest.raises(InputError, match="--temporal takes 1 to 8"):
        neighbour_offsets(0, 0.1)
