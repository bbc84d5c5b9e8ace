"""The HARP-NeXt training loss.

    L = CE_point + lambda * sum over the auxiliary heads of (CE_pixel + beta * Lovasz_pixel + Boundary_pixel)

with lambda = 1.0 and beta = 1.5 (paper, Sec. III-D). The Lovasz-softmax loss (Berman et al., CVPR 2018)
and the boundary loss (Bokhovkin et al., 2019) are written here from their papers' definitions, and
both take softmax probabilities (the official code passes raw logits). Pixel targets are the most
frequent class among each pixel's labelled points.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
import torch.nn.functional as F

IGNORE_INDEX = 255


def pixel_pseudo_labels(
    pixel: torch.Tensor,
    labels: torch.Tensor,
    num_pixels: int,
    num_classes: int,
    ignore_index: int = IGNORE_INDEX,
) -> torch.Tensor:
    """(num_pixels,) int64: the most frequent class among each pixel's labelled points.

    ``pixel`` is the flat pixel index of every point, ``labels`` its class (``ignore_index`` skipped).
    Pixels without a labelled point get ``ignore_index``; ties go to the lowest class id.
    """
    labels = labels.long()
    keep = labels != ignore_index
    keys = pixel[keep].long() * num_classes + labels[keep]
    counts = torch.bincount(keys, minlength=num_pixels * num_classes).reshape(num_pixels, num_classes)
    best = counts.argmax(dim=1)
    return torch.where(counts.sum(dim=1) > 0, best, torch.full_like(best, ignore_index))


def lovasz_softmax(
    probs: torch.Tensor, target: torch.Tensor, ignore_index: int = IGNORE_INDEX
) -> torch.Tensor:
    """Lovasz-softmax loss, averaged over the classes present in ``target``.

    probs (P, C) softmax probabilities, or (B, C, H, W); target (P,) or (B, H, W) with ``ignore_index``.
    For each class c the errors |1[y=c] - p_c| are sorted in decreasing order and dotted with the
    gradient of the Lovasz extension of the Jaccard loss at that order (Berman et al., Alg. 1).
    """
    if probs.dim() == 4:
        probs = probs.permute(0, 2, 3, 1).reshape(-1, probs.shape[1])
        target = target.reshape(-1)
    valid = target != ignore_index
    probs, target = probs[valid].float(), target[valid].long()
    if target.numel() == 0:
        return probs.sum() * 0.0
    num_classes = probs.shape[1]
    fg = F.one_hot(target, num_classes).to(probs.dtype)  # (P, C)
    errors = (fg - probs).abs()
    errors_sorted, order = torch.sort(errors, dim=0, descending=True)
    fg_sorted = torch.gather(fg, 0, order)
    gts = fg_sorted.sum(dim=0, keepdim=True)
    intersection = gts - fg_sorted.cumsum(dim=0)
    union = gts + (1.0 - fg_sorted).cumsum(dim=0)
    jaccard = 1.0 - intersection / union
    grad = torch.cat([jaccard[:1], jaccard[1:] - jaccard[:-1]], dim=0)
    per_class = (errors_sorted * grad).sum(dim=0)  # (C,)
    present = fg.sum(dim=0) > 0
    return per_class[present].mean()


def _boundary(mask: torch.Tensor, size: int) -> torch.Tensor:
    """Inner boundary of a soft mask: max-pool of the complement minus the complement."""
    inverse = 1.0 - mask
    return F.max_pool2d(inverse, size, stride=1, padding=size // 2) - inverse


def boundary_loss(
    probs: torch.Tensor,
    target: torch.Tensor,
    ignore_index: int = IGNORE_INDEX,
    theta0: int = 3,
    theta: int = 5,
    eps: float = 1e-7,
) -> torch.Tensor:
    """Boundary loss 1 - BF1 (Bokhovkin et al. 2019), averaged over images and classes.

    probs (B, C, H, W) softmax probabilities, target (B, H, W). Boundaries come from a theta0 max-pool
    of the complement; precision and recall compare each boundary against the other extended by a
    theta max-pool. Ignored pixels (empty range-image pixels) belong to no class, in the truth and in
    the prediction alike.
    """
    probs = probs.float()
    num_classes = probs.shape[1]
    valid = (target != ignore_index).unsqueeze(1).to(probs.dtype)
    safe = torch.where(target == ignore_index, torch.zeros_like(target), target).long()
    gt = F.one_hot(safe, num_classes).permute(0, 3, 1, 2).to(probs.dtype) * valid
    pred = probs * valid
    gt_b = _boundary(gt, theta0)
    pred_b = _boundary(pred, theta0)
    gt_b_ext = F.max_pool2d(gt_b, theta, stride=1, padding=theta // 2)
    pred_b_ext = F.max_pool2d(pred_b, theta, stride=1, padding=theta // 2)
    precision = (pred_b * gt_b_ext).sum(dim=(2, 3)) / (pred_b.sum(dim=(2, 3)) + eps)
    recall = (pred_b_ext * gt_b).sum(dim=(2, 3)) / (gt_b.sum(dim=(2, 3)) + eps)
    bf1 = 2 * precision * recall / (precision + recall + eps)
    return (1.0 - bf1).mean()


@dataclass
class LossWeights:
    """lambda (aux heads) and beta (Lovasz) of the paper; the boundary term has weight 1."""

    aux: float = 1.0
    lovasz: float = 1.5
    boundary: float = 1.0
    #: fine-tuning only: weight of :func:`distillation_loss` to the start weights' point predictions
    distill: float = 0.0


#: softening of both distributions in :func:`distillation_loss` (Hinton et al. 2015; LwF uses 2)
DISTILL_TEMPERATURE = 2.0


def distillation_loss(logits: torch.Tensor, teacher: torch.Tensor) -> torch.Tensor:
    """Mean per-point KL divergence of the (N, C) ``logits`` from the ``teacher``'s, both softened by
    ``DISTILL_TEMPERATURE`` and scaled by its square (so its gradient keeps the size of a CE's).

    Fine-tuning on a few corrected scans keeps what the start weights know of the classes those
    scans lack or hold little of (Li and Hoiem, "Learning without Forgetting", 2016): the teacher is
    the start network itself, frozen, run on the same batch.
    """
    t = DISTILL_TEMPERATURE
    if logits.shape[0] == 0:
        return logits.sum() * 0.0
    log_p = F.log_softmax(logits.float() / t, dim=1)
    log_q = F.log_softmax(teacher.float() / t, dim=1)
    return F.kl_div(log_p, log_q, log_target=True, reduction="batchmean") * t * t


def harpnext_loss(
    logits: torch.Tensor,
    aux: list[torch.Tensor],
    labels: torch.Tensor,
    pixel: torch.Tensor,
    weights: LossWeights | None = None,
    ignore_index: int = IGNORE_INDEX,
) -> tuple[torch.Tensor, dict[str, float]]:
    """Total loss and its parts (as floats, for logging).

    logits (N, C) per point, aux list of (B, C, H, W) auxiliary head logits at full resolution,
    labels (N,) point classes, pixel (N,) flat pixel index ``(b*H + row)*W + col``.
    """
    weights = weights or LossWeights()
    labels = labels.long()
    point_ce = (
        F.cross_entropy(logits.float(), labels, ignore_index=ignore_index)
        if bool((labels != ignore_index).any())
        else logits.sum() * 0.0
    )
    parts = {"point_ce": point_ce.detach()}
    total = point_ce
    if aux:
        b, c, h, w = aux[0].shape
        target = pixel_pseudo_labels(pixel, labels, b * h * w, c, ignore_index).reshape(b, h, w)
        has_target = bool((target != ignore_index).any())
        pix_ce = lov = bnd = total.new_zeros(())
        for head in aux:
            head = head.float()
            probs = head.softmax(dim=1)
            if not has_target:
                # nothing supervises the images: every term is zero (not 1 - BF1 = 1), still tied to
                # the heads' graph so that every parameter receives a (zero) gradient, as DDP expects
                pix_ce = pix_ce + head.sum() * 0.0
                continue
            pix_ce = pix_ce + F.cross_entropy(head, target, ignore_index=ignore_index)
            lov = lov + lovasz_softmax(probs, target, ignore_index)
            bnd = bnd + boundary_loss(probs, target, ignore_index)
        total = total + weights.aux * (pix_ce + weights.lovasz * lov + weights.boundary * bnd)
        parts.update(pixel_ce=pix_ce.detach(), lovasz=lov.detach(), boundary=bnd.detach())
    parts["total"] = total.detach()
    return total, {k: float(v) for k, v in parts.items()}
