"""Confusion matrix and IoU figures against cases computed by hand."""

import math

import numpy as np
import pytest
import torch

from harpnext.evaluation.metrics import (
    ConfusionMeter,
    confusion_matrix,
    format_iou_table,
    scores_from_confusion,
)


def test_confusion_matrix_hand_case():
    truth = torch.tensor([0, 0, 1, 1, 1, 2, 255, 2])
    pred = torch.tensor([0, 1, 1, 1, 0, 2, 0, 1])
    m = confusion_matrix(truth, pred, 4)
    expected = torch.tensor([[1, 1, 0, 0], [1, 2, 0, 0], [0, 1, 1, 0], [0, 0, 0, 0]])
    assert torch.equal(m, expected)
    s = scores_from_confusion(m, ["a", "b", "c", "d"])
    # IoU a = 1/(1+1+1) ; b = 2/(2+2+1) ; c = 1/(1+0+1) ; d absent everywhere -> None
    assert s.iou[0] == pytest.approx(1 / 3)
    assert s.iou[1] == pytest.approx(2 / 5)
    assert s.iou[2] == pytest.approx(1 / 2)
    assert s.iou[3] is None
    assert s.miou == pytest.approx((1 / 3 + 2 / 5 + 1 / 2) / 3)
    assert s.oacc == pytest.approx(4 / 7)
    assert s.points == 7
    d = s.to_dict()
    assert d["iou"]["d"] is None and set(d) >= {"miou", "oacc", "iou"}


def test_class_only_predicted_has_iou_zero():
    m = confusion_matrix(np.array([0, 0]), np.array([0, 1]), 3)
    s = scores_from_confusion(m)
    assert s.iou == [pytest.approx(0.5), 0.0, None]
    assert s.miou == pytest.approx(0.25)


def test_mask_drops_points_and_meter_accumulates():
    meter = ConfusionMeter(2)
    meter.update(torch.tensor([0, 1, 1]), torch.tensor([0, 0, 1]), mask=torch.tensor([True, False, True]))
    meter.update(np.array([1]), np.array([0]))
    assert meter.matrix.tolist() == [[1, 0], [1, 1]]
    assert meter.scores().oacc == pytest.approx(2 / 3)


def test_matches_loop_reference_on_random_labels():
    g = np.random.default_rng(0)
    truth = g.integers(0, 5, 1000)
    truth[g.random(1000) < 0.1] = 255
    pred = g.integers(0, 5, 1000)
    ref = np.zeros((5, 5), np.int64)
    for t, p in zip(truth, pred, strict=False):
        if t != 255:
            ref[t, p] += 1
    assert np.array_equal(confusion_matrix(truth, pred, 5).numpy(), ref)


def test_bad_labels_raise_and_empty_is_none():
    with pytest.raises(ValueError):
        confusion_matrix(torch.tensor([0, 7]), torch.tensor([0, 0]), 3)
    with pytest.raises(ValueError):
        confusion_matrix(torch.tensor([0]), torch.tensor([0, 1]), 3)
    s = scores_from_confusion(torch.zeros(3, 3, dtype=torch.int64))
    assert s.miou is None and s.oacc is None


def test_table_has_paper_layout():
    s = scores_from_confusion(torch.tensor([[3, 1], [0, 0]]), ["car", "bus"])
    text = format_iou_table(s)
    head, _, row = text.splitlines()
    assert head.split("|")[1].strip() == "mIoU" and "car" in head and "bus" in head
    cells = [c.strip() for c in row.split("|")]
    assert cells[1:] == ["37.5", "75.0", "0.0"]
    assert not math.isnan(s.miou)
