"""Loss terms against their definitions."""

import pytest
import torch
import torch.nn.functional as F

from harpnext.train.losses import boundary_loss, harpnext_loss, lovasz_softmax, pixel_pseudo_labels


def test_pseudo_labels_most_frequent_class():
    pixel = torch.tensor([0, 0, 0, 1, 1, 2, 2, 2, 3])
    labels = torch.tensor([2, 1, 2, 0, 255, 255, 255, 255, 1])
    out = pixel_pseudo_labels(pixel, labels, num_pixels=5, num_classes=3)
    # pixel 0: {2,2,1} -> 2; pixel 1: {0} (ignored point skipped); pixel 2 only ignored -> 255;
    # pixel 3 -> 1; pixel 4 has no point -> 255
    assert out.tolist() == [2, 0, 255, 1, 255]


def test_pseudo_label_tie_goes_to_lowest_class():
    out = pixel_pseudo_labels(torch.tensor([0, 0]), torch.tensor([3, 1]), 1, 4)
    assert out.tolist() == [1]


def test_lovasz_equals_jaccard_loss_on_hard_predictions():
    g = torch.Generator().manual_seed(0)
    target = torch.randint(0, 4, (200,), generator=g)
    target[:10] = 255
    pred = torch.where(
        torch.rand(200, generator=g) < 0.7,
        target.clamp(max=3),
        torch.randint(0, 4, (200,), generator=g),
    )
    probs = F.one_hot(pred, 4).float()
    valid = target != 255
    t, p = target[valid], pred[valid]
    losses = []
    for c in range(4):
        if (t == c).any():
            inter = ((t == c) & (p == c)).sum().item()
            union = ((t == c) | (p == c)).sum().item()
            losses.append(1 - inter / union)
    assert lovasz_softmax(probs, target).item() == pytest.approx(sum(losses) / len(losses), abs=1e-6)


def test_lovasz_zero_when_perfect_and_positive_gradient_on_wrong_class():
    target = torch.tensor([0, 1, 1, 2])
    assert lovasz_softmax(F.one_hot(target, 3).float(), target).item() == pytest.approx(0.0)
    logits = torch.zeros(4, 3, requires_grad=True)
    lovasz_softmax(logits.softmax(1), target).backward()
    # raising the true class's logit lowers the loss
    assert logits.grad[0, 0] < 0 and logits.grad[1, 1] < 0


def test_boundary_loss_prefers_correct_boundaries():
    target = torch.zeros(1, 8, 8, dtype=torch.long)
    target[:, :, 4:] = 1
    target[:, 0, 0] = 255
    perfect = F.one_hot(target.clamp(max=1), 2).permute(0, 3, 1, 2).float()
    shifted = torch.roll(perfect, shifts=2, dims=3)
    good = boundary_loss(perfect, target).item()
    bad = boundary_loss(shifted, target).item()
    assert good == pytest.approx(0.0, abs=1e-5)
    assert bad > good + 0.1


def test_total_loss_parts_and_gradient():
    torch.manual_seed(0)
    b, c, h, w, n = 2, 3, 4, 6, 40
    pixel = torch.randint(0, b * h * w, (n,))
    labels = torch.randint(0, c, (n,))
    labels[:5] = 255
    logits = torch.randn(n, c, requires_grad=True)
    aux = [torch.randn(b, c, h, w, requires_grad=True) for _ in range(4)]
    total, parts = harpnext_loss(logits, aux, labels, pixel)
    expected = parts["point_ce"] + 1.0 * (parts["pixel_ce"] + 1.5 * parts["lovasz"] + parts["boundary"])
    assert total.item() == pytest.approx(expected, rel=1e-5)
    assert parts["point_ce"] == pytest.approx(F.cross_entropy(logits, labels, ignore_index=255).item())
    total.backward()
    assert all(a.grad is not None and a.grad.abs().sum() > 0 for a in aux)


def test_all_ignored_gives_zero_finite_loss():
    logits = torch.randn(3, 2, requires_grad=True)
    aux = [torch.randn(1, 2, 2, 2, requires_grad=True)]
    total, parts = harpnext_loss(logits, aux, torch.full((3,), 255), torch.tensor([0, 1, 2]))
    assert torch.isfinite(total) and total.item() == 0.0
    assert all(float(v) == 0.0 for v in parts.values())
    total.backward()  # a zero loss still back-propagates: zero, finite gradients
    for x in (logits, *aux):
        assert x.grad is not None and torch.equal(x.grad, torch.zeros_like(x))
