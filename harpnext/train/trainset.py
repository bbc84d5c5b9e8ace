"""Torch data loading for training and evaluation over a ``harpnext.data.ScanDataset`` split.

Randomness is a pure function of (seed, epoch, scan index): the sampler yields ``(epoch, index)``
pairs and each sample draws its augmentation from ``np.random.default_rng([seed, epoch, index])``.
Results therefore depend neither on the number of workers nor on a resume point.
Pre-processing (projection, features) is NOT done here: it runs on the device, in the model
library's ``preprocess``, exactly as at inference.
"""

from __future__ import annotations

import math
from collections.abc import Iterator
from typing import TYPE_CHECKING, Any

import numpy as np
import torch
from torch.utils.data import Dataset, Sampler

from harpnext.presets import Preset, get_preset
from harpnext.train.augment import AugmentConfig, augment_scan
from harpnext.train.crop import check_columns, crop_scan

if TYPE_CHECKING:
    from harpnext.data import ScanDataset


def clean_scan(points: np.ndarray, labels: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Drop points the network cannot take (non-finite, zero depth)."""
    good = np.isfinite(points).all(axis=1) & (np.linalg.norm(points[:, :3], axis=1) > 1e-6)
    if good.all():
        return points, labels
    return points[good], labels[good]


class TrainScans(Dataset):
    """Scans of one split as training samples: ``ds[(epoch, i)]`` -> dict of tensors.

    Keys: ``points`` (N, 4) float32, ``labels`` (N,) int64, ``original`` (N,) bool (False for points
    added by range interpolation), ``index``. With an ``augment`` config, the second scan of the
    mixes is drawn from the same split with the sample's own generator. With ``crop``, a sample is a
    random window of that many range-image columns (``harpnext.train.crop``), cut last.
    """

    def __init__(
        self,
        scans: ScanDataset,
        preset: str | Preset,
        augment: AugmentConfig | None = None,
        seed: int = 0,
        indices: np.ndarray | None = None,
        max_points: int | None = None,
        crop: int | None = None,
    ):
        self.scans = scans
        self.preset = get_preset(preset)
        self.augment = augment
        self.seed = int(seed)
        self.indices = np.arange(len(scans)) if indices is None else np.asarray(indices, dtype=np.int64)
        self.max_points = max_points
        if crop is not None:
            check_columns(crop, self.preset)
        self.crop = crop

    def __len__(self) -> int:
        return len(self.indices)

    def _load(self, k: int) -> tuple[np.ndarray, np.ndarray]:
        points, labels = self.scans[int(self.indices[k])]
        return clean_scan(points, labels)

    def __getitem__(self, key: int | tuple[int, int]) -> dict[str, Any]:
        epoch, k = key if isinstance(key, tuple) else (0, key)
        rng = np.random.default_rng([self.seed, int(epoch), int(k)])
        points, labels = self._load(k)
        original = np.ones(len(points), dtype=bool)
        if self.augment is not None:
            other = self._load(int(rng.integers(len(self)))) if len(self) > 1 else None
            points, labels, original = augment_scan(points, labels, rng, self.augment, self.preset, other)
        if self.max_points is not None and len(points) > self.max_points:
            keep = np.sort(rng.choice(len(points), self.max_points, replace=False))
            points, labels, original = points[keep], labels[keep], original[keep]
        if self.crop is not None:
            points, labels, original = crop_scan(points, labels, original, rng, self.crop, self.preset)
        return {
            "points": torch.from_numpy(np.ascontiguousarray(points, dtype=np.float32)),
            "labels": torch.from_numpy(labels.astype(np.int64)),
            "original": torch.from_numpy(original),
            "index": int(self.indices[k]),
        }


def collate(samples: list[dict]) -> dict:
    """Offset batching: concatenate the points of the batch's scans and keep their sizes."""
    return {
        "points": torch.cat([s["points"] for s in samples]),
        "labels": torch.cat([s["labels"] for s in samples]),
        "original": torch.cat([s["original"] for s in samples]),
        "sizes": torch.tensor([len(s["points"]) for s in samples], dtype=torch.long),
        "index": torch.tensor([s["index"] for s in samples], dtype=torch.long),
    }


class EpochSampler(Sampler):
    """Yields ``(epoch, k)``: a seeded permutation per epoch (or the identity), sharded over ranks.

    ``per_epoch`` draws that many samples per epoch, a different seeded subset each epoch.
    ``pad=True`` (training) repeats a few samples so every rank runs the same number of batches;
    ``pad=False`` (evaluation) gives each sample to exactly one rank, so the whole split is scored once.
    """

    def __init__(
        self,
        size: int,
        seed: int = 0,
        shuffle: bool = True,
        rank: int = 0,
        world: int = 1,
        pad: bool = True,
        per_epoch: int | None = None,
    ):
        self.size, self.seed, self.shuffle = size, int(seed), shuffle
        self.rank, self.world, self.pad = rank, world, pad
        self.per_epoch = size if per_epoch is None else max(1, min(int(per_epoch), size))
        self.epoch = 0

    def set_epoch(self, epoch: int) -> None:
        self.epoch = int(epoch)

    def _order(self) -> np.ndarray:
        """This epoch's samples: a permutation (cut to ``per_epoch``: a new subset every epoch)."""
        if self.shuffle:
            return np.random.default_rng([self.seed, self.epoch, 7]).permutation(self.size)[: self.per_epoch]
        return np.arange(self.per_epoch)

    def __len__(self) -> int:
        if self.pad:
            return math.ceil(self.per_epoch / self.world)
        return len(range(self.rank, self.per_epoch, self.world))

    def __iter__(self) -> Iterator[tuple[int, int]]:
        order = self._order()
        n = len(order)
        if self.pad and n and n % self.world:
            order = np.concatenate([order, order[: self.world - n % self.world]])
        for k in order[self.rank :: self.world]:
            yield self.epoch, int(k)
