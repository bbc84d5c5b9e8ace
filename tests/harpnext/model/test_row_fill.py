"""Row fill: virtual points in the rows a sparse sensor leaves empty, never in a dense sensor's scan,
its own points kept in order, and in the Segmenter and the trainer only as pixel fillers."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from harpnext import Segmenter
from harpnext.bench.scangen import generate_scan
from harpnext.errors import InputError
from harpnext.model.projection import spherical_projection
from harpnext.model.row_fill import MIN_GAP_ROWS, fill_rows, gap_rows, pixel_grid
from harpnext.presets import NUSCENES
from harpnext.train.loop import row_filled
from tests.helpers.training import ring_scan


def _scan(beams: int, seed: int = 0) -> torch.Tensor:
    pts, _ = ring_scan(np.random.default_rng(seed), beams=beams, columns=960)
    return torch.from_numpy(pts.astype(np.float32))


def _rows(points: torch.Tensor) -> torch.Tensor:
    rows, _ = spherical_projection(
        points[:, :3], NUSCENES.height, NUSCENES.width, NUSCENES.fov_up, NUSCENES.fov_down
    )
    return rows


def test_a_sparse_scan_gets_points_in_its_empty_rows_between_its_beams() -> None:
    scan = _scan(16)  # 16 beams over the preset's 32 rows: about every other row empty
    filled, sizes, original = fill_rows(scan, torch.tensor([len(scan)]), NUSCENES, "on")
    made = filled[~original]
    assert int(sizes) == len(filled) and len(made) > 0.1 * len(scan)
    assert torch.equal(filled[original], scan)  # the scan's own points, in order
    real_rows, new_rows = set(_rows(scan).tolist()), set(_rows(made).tolist())
    assert new_rows - real_rows, "virtual points must land in rows the beams left empty"
    lo, hi = _rows(scan).min(), _rows(scan).max()
    assert bool(((_rows(made) > lo) & (_rows(made) < hi)).all())  # between beams, never beyond them
    depth = torch.linalg.norm(made[:, :3], dim=1)
    assert bool((depth > 9.0).all() and (depth < 11.5).all())  # on the cylinder the beams see


def test_gap_rows_are_the_rows_a_sparse_sensors_beams_skip() -> None:
    def gaps(points: torch.Tensor) -> int:
        return int(gap_rows(pixel_grid(points, torch.tensor([len(points)]), NUSCENES))[0])

    assert gaps(_scan(16)) >= MIN_GAP_ROWS and gaps(_scan(32)) == 0
    for n in (300, 2500, 30000):  # a thin scan has empty pixels everywhere, but no rows its beams skip
        assert gaps(torch.from_numpy(generate_scan(NUSCENES, num_points=n, seed=n))) == 0


def test_auto_fills_the_sparse_scan_of_a_batch_and_leaves_the_dense_one() -> None:
    sparse, dense = _scan(16), _scan(32, seed=1)
    points = torch.cat([sparse, dense])
    sizes = torch.tensor([len(sparse), len(dense)])
    filled, new_sizes, original = fill_rows(points, sizes, NUSCENES, "auto")
    assert int(new_sizes[1]) == len(dense) and int(new_sizes[0]) > len(sparse)
    first = int(new_sizes[0])
    assert torch.equal(filled[:first][original[:first]], sparse)
    assert bool(original[first:].all()) and torch.equal(filled[first:], dense)
    same, same_sizes, kept = fill_rows(points, sizes, NUSCENES, "off")
    assert same is points and torch.equal(same_sizes, sizes) and bool(kept.all())
    with pytest.raises(InputError, match="row fill"):
        fill_rows(points, sizes, NUSCENES, "always")


def test_the_segmenter_labels_every_point_once_and_row_fill_changes_a_sparse_scans_labels() -> None:
    seg = Segmenter.from_weights("demo", device="cpu", precision="fp32")
    scan = _scan(16).numpy()
    labels = {}
    for mode in ("off", "auto"):
        seg.row_fill = mode
        assert seg.logits(scan).shape == (len(scan), NUSCENES.num_classes)
        labels[mode] = seg.predict([scan])[0].labels
        assert labels[mode].shape == (len(scan),) and bool((labels[mode] < NUSCENES.num_classes).all())
    assert (labels["auto"] != labels["off"]).mean() > 0.01  # the filled pixels count
    with pytest.raises(InputError, match="row fill"):
        Segmenter(device="cpu", row_fill="yes")


def test_the_trainer_labels_virtual_points_ignore_and_keeps_its_own() -> None:
    scan = _scan(16)
    labels = torch.arange(len(scan)) % 16
    batch = {"points": scan, "labels": labels, "sizes": torch.tensor([len(scan)])}
    pts, lab, sizes, original = row_filled(batch, NUSCENES, "auto", torch.device("cpu"))
    assert len(pts) == int(sizes) > len(scan)
    assert torch.equal(lab[original], labels) and bool((lab[~original] == NUSCENES.ignore_index).all())
    off = row_filled(batch, NUSCENES, "off", torch.device("cpu"))
    assert off[0] is scan and bool(off[3].all())
