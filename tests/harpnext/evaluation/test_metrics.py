"""Confusion matrix and IoU figures against cases computed by hand."""

import math
import re

import numpy as np
import pytest
import torch

from harpnext.evaluation.metrics import (
    ConfusionMeter,
    SegmentationScores,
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


def test_mask_applies_on_top_of_ignore_index_and_may_be_integers():
    """A mask narrows the ignore rule, never widens it; 0/1 integers mean False/True."""
    truth = torch.tensor([255, 0, 1, 1])
    pred = torch.tensor([0, 0, 1, 0])
    expected = [[1, 0], [0, 1]]
    bool_mask = np.array([True, True, True, False])
    assert confusion_matrix(truth, pred, 2, mask=bool_mask).tolist() == expected
    int_mask = np.array([1, 1, 1, 0], dtype=np.uint8)
    assert confusion_matrix(truth, pred, 2, mask=int_mask).tolist() == expected


def test_every_point_ignored_gives_an_empty_matrix():
    m = confusion_matrix(torch.tensor([255, 255]), torch.tensor([0, 9]), 3)
    assert m.dtype == torch.int64 and m.tolist() == [[0] * 3] * 3
    m = confusion_matrix(torch.tensor([0, 1]), torch.tensor([0, 1]), 2, mask=torch.tensor([False, False]))
    assert m.tolist() == [[0, 0], [0, 0]]


@pytest.mark.parametrize(
    ("truth", "pred", "message"),
    [
        ([0, 3], [0, 0], "truth labels must be in 0..2 or 255"),
        ([0, -1], [0, 0], "truth labels must be in 0..2 or 255"),
        ([0, 1], [3, 0], "predicted labels must be in 0..2"),
        ([0, 1], [-1, 2], "predicted labels must be in 0..2"),
        ([0], [0, 1], "truth has 1 values, prediction 2"),
    ],
)
def test_labels_out_of_range_raise_with_the_valid_range(truth, pred, message):
    """The first label past either end (C, or -1) is refused, and the message names the range."""
    with pytest.raises(ValueError, match=f"^{re.escape(message)}$"):
        confusion_matrix(torch.tensor(truth), torch.tensor(pred), 3)


def test_custom_ignore_index_is_skipped_and_named_in_errors():
    m = confusion_matrix(torch.tensor([-1, 1, 2]), torch.tensor([0, 1, 1]), 3, ignore_index=-1)
    assert m.tolist() == [[0, 0, 0], [0, 1, 0], [0, 1, 0]]
    with pytest.raises(ValueError, match=r"^truth labels must be in 0\.\.2 or -1$"):
        confusion_matrix(torch.tensor([255]), torch.tensor([0]), 3, ignore_index=-1)


def test_scores_of_a_single_point_and_default_class_names():
    s = scores_from_confusion(torch.tensor([[0, 0], [0, 1]]))
    assert s.to_dict() == {"miou": 1.0, "oacc": 1.0, "iou": {"0": None, "1": 1.0}, "points": 1}


def test_meter_keeps_int64_counts_and_merges_gathered_matrices():
    meter = ConfusionMeter(2)
    meter.update(np.array([0, 1]), np.array([0, 1]))
    assert meter.matrix.dtype == torch.int64
    # a matrix all-reduced as floats on another rank still adds as whole counts
    meter.merge(np.array([[1.0, 2.0], [0.0, 3.0]]))
    meter.merge(torch.tensor([[0, 0], [4, 0]], dtype=torch.int32))
    assert meter.matrix.dtype == torch.int64
    assert meter.matrix.tolist() == [[2, 2], [4, 4]]
    s = meter.scores(["road", "car"])
    assert s.class_names == ("road", "car") and s.points == 12
    assert s.iou == [pytest.approx(2 / 8), pytest.approx(4 / 10)]


def test_table_exact_text_with_abbreviations_and_absent_class():
    """Default title, the paper's abbreviations, underscores as spaces, "-" for a class with no IoU."""
    matrix = torch.tensor([[3, 1, 0, 0], [0, 1, 0, 0], [0, 0, 2, 0], [0, 0, 0, 0]])
    s = scores_from_confusion(matrix, ["car", "construction_vehicle", "traffic_cone", "bus"])
    assert format_iou_table(s) == (
        "Method    | mIoU |  car | const. veh. | traffic cone | bus\n"
        "----------+------+------+-------------+--------------+----\n"
        "HARP-NeXt | 75.0 | 75.0 |        50.0 |        100.0 |   -"
    )


def test_table_short_title_is_padded_to_the_method_heading():
    s = scores_from_confusion(torch.tensor([[1, 0], [1, 2]]), ["a", "driveable_surface"])
    assert format_iou_table(s, title="ours") == (
        "Method | mIoU |    a | driv. surf.\n"
        "-------+------+------+------------\n"
        "ours   | 58.3 | 50.0 |        66.7"
    )


def test_scores_refuse_class_names_that_do_not_match_the_matrix():
    with pytest.raises(ValueError, match="3 IoU values for 2 class names"):
        scores_from_confusion(np.eye(3), ["a", "b"])
    with pytest.raises(ValueError, match="2 IoU values for 3 class names"):
        SegmentationScores(miou=None, oacc=None, iou=[None, None], class_names=("a", "b", "c"), points=0)
