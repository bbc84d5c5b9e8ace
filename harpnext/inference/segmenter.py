"""Inference API: lists of raw scans in, per-point class ids and scores out.

The whole batch goes to the device once as one concatenated tensor; filtering, projection,
network and softmax run there; one copy brings labels and scores back.

Memory does not grow with the number of distinct point counts seen: the network runs on the shape
ladder of ``harpnext.model.preprocess.ladder_size`` (padding masked out: a padded batch gives the
same labels and, within float rounding, the same logits as an unpadded one), so the per-shape
kernel state the CPU's bf16/fp16 matmuls keep, and the blocks the CUDA caching allocator holds,
stay a small fixed set however long the log. ``shape_ladder=False`` turns it off (for comparison
and debugging).

On the CPU the network runs one scan at a time within a batch (``scans_per_forward=None``: one on
the CPU, the whole batch on CUDA): its full-resolution pixel maps dominate the peak (several
hundred MB per nuScenes scan in fp32), the CPU gains nothing from a larger convolution batch, and
a scan's result does not depend on its batch mates, so the peak stops growing with the batch size.
"""

from __future__ import annotations

import contextlib
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch

from harpnext.data.labelsets import IGNORE_INDEX, get_labelset
from harpnext.errors import InputError
from harpnext.inference.compiled import CompiledNetwork
from harpnext.inference.precision import resolve_precision
from harpnext.inference.weights_file import file_sha256, network_from_weights
from harpnext.model.bn_folding import fold_batchnorm
from harpnext.model.network import HARPNeXt
from harpnext.model.preprocess import ladder_size, preprocess
from harpnext.model.projection import point_depth
from harpnext.model.row_fill import check_row_fill, fill_rows
from harpnext.presets import Preset, get_preset

PRECISIONS = {"fp32": torch.float32, "bf16": torch.bfloat16, "fp16": torch.float16}


@dataclass
class Prediction:
    """Per-point result for one scan, in the scan's input order."""

    labels: np.ndarray  # (N,) uint8 class id, 255 for points left out (non-finite, zero depth)
    scores: np.ndarray  # (N,) float32 softmax score of the chosen class, 0 for points left out
    # (N,) float32 softmax entropy / log(C) in 0..1 (1 = uniform, most unsure); only with
    # ``predict(..., uncertainty=True)``; 1 for points left out
    entropy: np.ndarray | None = None


def prediction_from_probabilities(
    probs: torch.Tensor, valid: torch.Tensor, *, uncertainty: bool = False
) -> Prediction:
    """A ``Prediction`` from (N, C) class probabilities and the (N,) mask of points that have them.

    Labels and scores are the arg-max and its probability, the entropy (with ``uncertainty``) the
    normalised softmax entropy, exactly as ``Segmenter.predict`` computes them from logits; points
    left out get 255, score 0 and entropy 1.
    """
    n = probs.shape[0]
    labels = torch.full((n,), IGNORE_INDEX, dtype=torch.uint8, device=probs.device)
    scores = torch.zeros(n, dtype=torch.float32, device=probs.device)
    kept = probs[valid]
    best, idx = kept.max(dim=1) if kept.shape[0] else (kept.new_zeros(0), kept.new_zeros(0, dtype=torch.long))
    labels[valid] = idx.to(torch.uint8)
    scores[valid] = best.float()
    entropy = None
    if uncertainty:
        ent = torch.ones(n, dtype=torch.float32, device=probs.device)
        ent[valid] = -(kept * torch.log(kept.clamp_min(1e-12))).sum(dim=1) / float(
            np.log(max(probs.shape[1], 2))
        )
        entropy = ent.cpu().numpy()
    return Prediction(labels.cpu().numpy(), scores.cpu().numpy(), entropy)


def resolve_device(device: str | torch.device = "auto") -> torch.device:
    """``auto`` picks CUDA when present, else the CPU."""
    if isinstance(device, torch.device):
        return device
    if device == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    if device.startswith("cuda") and not torch.cuda.is_available():
        raise InputError("device cuda asked for, but no CUDA device is available")
    return torch.device(device)


def _as_points(scan: np.ndarray | torch.Tensor | Sequence[Sequence[float]], index: int) -> torch.Tensor:
    t = torch.as_tensor(scan)
    if t.ndim != 2 or t.shape[1] < 4:
        raise InputError(
            f"scan {index}: expected an (N, 4) array of x, y, z, intensity; got shape {tuple(t.shape)}"
        )
    return t[:, :4].float()


class Segmenter:
    """HARP-NeXt in eval mode on one device, with a selectable inference precision."""

    def __init__(
        self,
        preset: Preset | str = "nuscenes",
        device: str | torch.device = "auto",
        precision: str = "fp32",
        model: HARPNeXt | None = None,
        weights_sha256: str | None = None,
        *,
        shape_ladder: bool = True,
        scans_per_forward: int | None = None,
        compile_network: bool = False,
        row_fill: str = "auto",
    ):
        if precision not in PRECISIONS and precision != "auto":
            raise InputError(f"unknown precision {precision!r}; choose auto, fp32, bf16 or fp16")
        self.preset = get_preset(preset)
        self.device = resolve_device(device)
        #: the precision in use ("auto" resolved: fp16 on CUDA, bf16 on CPUs with bf16 units, else fp32)
        self.precision = resolve_precision(precision, self.device)
        self.model = (model or HARPNeXt(self.preset)).to(self.device).eval()
        self._folded: HARPNeXt | None = None
        self.weights_sha256 = weights_sha256
        self.shape_ladder = shape_ladder
        self.scans_per_forward = scans_per_forward
        #: run the folded network through ``torch.compile`` (``harpnext.inference.compiled``)
        self.compile_network = compile_network
        self._compiled: CompiledNetwork | None = None
        self.class_names = get_labelset(self.preset.labelset).class_names
        #: virtual points in the rows a sparse sensor leaves empty (``harpnext.model.row_fill``):
        #: auto (scans that need it), on or off; they fill pixels and their outputs are dropped
        self.row_fill = check_row_fill(row_fill)

    @classmethod
    def from_weights(
        cls,
        path: str | Path,
        device: str | torch.device = "auto",
        precision: str = "fp32",
        preset: Preset | str | None = None,
        *,
        shape_ladder: bool = True,
        compile_network: bool = False,
        row_fill: str = "auto",
    ) -> Segmenter:
        """Load our safetensors weights file (see ``harpnext.inference.weights_file``), on the preset
        the file records (its ``preset_config``: image size, channels); ``preset``, when given, must
        be the one the file names.

        ``path="demo"`` loads the bundled demo weights (``harpnext.inference.weights_file.DEMO_WEIGHTS``).
        """
        if str(path) == "demo":
            from harpnext.inference.weights_file import demo_weights

            path = demo_weights()
        model, _ = network_from_weights(path, preset)
        return cls(
            model.preset,
            device,
            precision,
            model=model,
            weights_sha256=file_sha256(path),
            shape_ladder=shape_ladder,
            compile_network=compile_network,
            row_fill=row_fill,
        )

    @property
    def inference_model(self) -> HARPNeXt:
        """``model`` with every BatchNorm folded in (built on first use; see ``refresh``)."""
        if self._folded is None:
            self.model.eval()
            self._folded = fold_batchnorm(self.model, PRECISIONS[self.precision])
        return self._folded

    def refresh(self) -> None:
        """Rebuild the folded inference copy after changing ``model``'s weights in place."""
        self._folded = None
        self._compiled = None

    def _autocast(self) -> contextlib.AbstractContextManager[Any]:
        """No autocast: ``inference_model`` already holds its weights in the chosen precision."""
        return contextlib.nullcontext()

    def _forward_valid(self, points: torch.Tensor, sizes: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Network on one concatenated batch; returns (logits of valid points, valid mask)."""
        xyz = points[:, :3]
        # Depth as the projection computes it (float32): a tiny non-zero point such as (1e-30, 0, 0)
        # underflows to depth 0 there and has no angle, and a depth that overflows has no pixel.
        depth = point_depth(xyz)
        valid = torch.isfinite(xyz).all(dim=1) & (depth > 0) & torch.isfinite(depth)
        points = torch.nan_to_num(points, nan=0.0, posinf=0.0, neginf=0.0)
        scan_of_point = torch.repeat_interleave(torch.arange(sizes.numel(), device=points.device), sizes)
        valid_sizes = torch.bincount(scan_of_point[valid], minlength=sizes.numel())
        kept = points[valid]
        if kept.shape[0] == 0:
            return points.new_zeros(0, self.preset.num_classes), valid
        kept, valid_sizes, original = fill_rows(kept, valid_sizes, self.preset, self.row_fill)
        padded = ladder_size(kept.shape[0]) if self.shape_ladder else None
        batch = preprocess(kept, valid_sizes, self.preset, padded_size=padded)
        with self._autocast():
            if self.compile_network:
                if self._compiled is None:
                    self._compiled = CompiledNetwork(self.inference_model)
                logits = self._compiled.logits(batch)
            else:
                logits = self.inference_model(batch, with_aux=False)["logits"]
        return logits[: batch.num_real][original].float(), valid

    @torch.inference_mode()
    def predict(
        self, scans: Sequence[np.ndarray | torch.Tensor], *, uncertainty: bool = False
    ) -> list[Prediction]:
        """Segment a batch of scans; a scan's result does not depend on its batch mates.

        ``uncertainty`` also returns each point's normalised softmax entropy (computed on the device).
        """
        if len(scans) == 0:
            return []
        tensors = [_as_points(s, i) for i, s in enumerate(scans)]
        sizes = torch.tensor([t.shape[0] for t in tensors], dtype=torch.long)
        host = torch.cat(tensors) if len(tensors) > 1 else tensors[0]
        if self.device.type == "cuda":
            host = host.pin_memory()
        points = host.to(self.device, non_blocking=True)
        labels = torch.full((points.shape[0],), IGNORE_INDEX, dtype=torch.uint8, device=self.device)
        scores = torch.zeros(points.shape[0], dtype=torch.float32, device=self.device)
        entropy = (
            torch.ones(points.shape[0], dtype=torch.float32, device=self.device) if uncertainty else None
        )
        step = self.scans_per_forward or (len(tensors) if self.device.type == "cuda" else 1)
        offsets = [0, *np.cumsum(sizes.numpy()).tolist()]
        for first in range(0, len(tensors), step):
            last = min(first + step, len(tensors))
            a, b = offsets[first], offsets[last]
            logits, valid = self._forward_valid(points[a:b], sizes[first:last].to(self.device))
            if logits.shape[0]:
                probs = torch.softmax(logits, dim=1)
                best, idx = probs.max(dim=1)
                labels[a:b][valid] = idx.to(torch.uint8)
                scores[a:b][valid] = best
                if entropy is not None:
                    ent = -(probs * torch.log(probs.clamp_min(1e-12))).sum(dim=1)
                    entropy[a:b][valid] = ent / float(np.log(max(probs.shape[1], 2)))
        labels_np, scores_np = labels.cpu().numpy(), scores.cpu().numpy()
        cuts = np.cumsum(sizes.numpy())[:-1]
        ents = np.split(entropy.cpu().numpy(), cuts) if entropy is not None else [None] * len(tensors)
        return [
            Prediction(lab, sc, ent)
            for lab, sc, ent in zip(np.split(labels_np, cuts), np.split(scores_np, cuts), ents, strict=False)
        ]

    @torch.inference_mode()
    def probabilities(self, points: torch.Tensor, sizes: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Softmax class probabilities of a concatenated batch in ONE network call, on the device.

        ``points`` (M, 4) on ``self.device``, ``sizes`` the per-scan point counts (summing to M).
        Returns ((M, C) float32 probabilities, 0 in rows of points left out; (M,) bool valid mask).
        Unlike ``predict``, the whole batch runs as one forward (the views of one scan in
        ``harpnext.inference.tta``).
        """
        logits, valid = self._forward_valid(points, sizes.to(points.device))
        probs = torch.zeros(
            points.shape[0], self.preset.num_classes, dtype=torch.float32, device=points.device
        )
        if logits.shape[0]:
            probs[valid] = torch.softmax(logits, dim=1)
        return probs, valid

    @torch.inference_mode()
    def logits(self, points: np.ndarray | torch.Tensor) -> np.ndarray:
        """(N, C) float32 logits of one scan in eval mode; rows of points left out are 0."""
        pts = _as_points(points, 0).to(self.device)
        logits, valid = self._forward_valid(pts, torch.tensor([pts.shape[0]], device=self.device))
        out = torch.zeros(pts.shape[0], self.preset.num_classes, dtype=torch.float32, device=self.device)
        out[valid] = logits
        return out.cpu().numpy()
