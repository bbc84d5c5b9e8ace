"""Training of HARP-NeXt on a dataset in the scan schema (``harpnext.data``), as the paper has it.

One process per device; ``torchrun`` starts several (env RANK / WORLD_SIZE / LOCAL_RANK) and the
same code then runs DistributedDataParallel with SyncBatchNorm (``harpnext.train.distributed``).
Nothing needs a GPU; a GPU is used when present (``device="auto"``), with mixed precision.

The run folder holds:
    config.json        the TrainConfig of the run
    checkpoint.pt      model, optimiser, grad scaler, step, epoch, best score, RNG states (every epoch;
                       ``harpnext.train.checkpoint``)
    metrics.jsonl      one JSON object per epoch (losses, lr, train and val mIoU, per-class IoU, time)
    best.safetensors   weights with the best validation mIoU (our format, ``harpnext.inference.weights_file``)
    last.safetensors   weights after the last epoch
Resuming loads checkpoint.pt and continues at the next epoch; since every random draw is a function
of (seed, epoch, sample) and the learning rate a function of the step, the resumed run is the one
that would have run uninterrupted.

:func:`train` is a sequence of named steps: :func:`check_resume`, :func:`build_run`
(:func:`open_splits`, :func:`build_loaders`, :func:`build_model`, the optimiser and schedule),
:func:`start_run` (checkpoint load, DDP, run folder), then per epoch :func:`train_epoch` (one
:func:`train_step` per batch) and :func:`end_epoch` (validation, best weights, metrics line,
checkpoint). Progress goes to a :class:`TrainReporter` (default: ``logging``);
the library never prints.
"""

from __future__ import annotations

import json
import logging
import math
import os
import time
from collections.abc import Callable, Iterator
from contextlib import AbstractContextManager, contextmanager, nullcontext
from dataclasses import asdict, dataclass, field, fields
from pathlib import Path
from typing import TYPE_CHECKING, Any, Protocol, cast

import numpy as np
import torch
from torch.utils.data import DataLoader

from harpnext.errors import InputError, RunExistsError
from harpnext.evaluation.metrics import ConfusionMeter
from harpnext.model.row_fill import check_row_fill, fill_rows
from harpnext.presets import Preset, get_preset
from harpnext.train.augment import AugmentConfig
from harpnext.train.checkpoint import CHECKPOINT, load_checkpoint, rng_state, save_checkpoint, set_rng_state
from harpnext.train.crop import crop_batch
from harpnext.train.distributed import (
    Dist,
    init_distributed,
    pick_device,
    shutdown_distributed,
    sum_confusion,
    wrap_model,
)
from harpnext.train.export import BEST, LAST, METRICS, export_run_weights, export_weights
from harpnext.train.losses import LossWeights, distillation_loss, harpnext_loss
from harpnext.train.schedule import WarmupCosine
from harpnext.train.trainset import EpochSampler, TrainScans, collate

if TYPE_CHECKING:
    from harpnext.data import ScanDataset

log = logging.getLogger(__name__)

__all__ = [
    "BEST",
    "CHECKPOINT",
    "LAST",
    "METRICS",
    "Dist",
    "LogReporter",
    "TrainConfig",
    "TrainReporter",
    "TrainResult",
    "autocast_dtype",
    "epoch_summary",
    "evaluate_model",
    "export_run_weights",
    "export_weights",
    "init_distributed",
    "pick_device",
    "train",
]


@dataclass
class TrainConfig:
    """Everything a run depends on. Defaults are the paper's (nuScenes: batch 4, 80 epochs)."""

    dataset: str
    output: str
    preset: str | Preset = "nuscenes"  # a name, or a Preset (e.g. a smaller range image in tests)
    epochs: int = 80
    batch_size: int = 4
    workers: int = 2
    lr: float = 1e-3
    min_lr: float = 1e-5
    weight_decay: float = 0.003
    warmup_epochs: float = 4.0
    accum: int = 1
    device: str = "auto"
    precision: str = "auto"  # auto (fp16 autocast on CUDA, fp32 on CPU), fp32, fp16, bf16
    seed: int = 0
    train_split: str = "train"
    val_split: str | None = "val"  # None or a missing split: no validation, best = last
    max_scans: int | None = None  # train on a seeded random subset of this many scans
    max_val_scans: int | None = None
    scans_per_epoch: int | None = None  # an epoch = this many scans, a new seeded draw each epoch
    max_points: int | None = None  # random subset of points per training scan (speed on CPU)
    crop: int | None = None  # train on a random window of this many range-image columns (speed on CPU)
    freeze: list[str] = field(default_factory=list)  # modules (dotted names) kept as they are: no backward
    augment: dict[str, Any] = field(default_factory=dict)  # AugmentConfig fields overriding the preset's
    no_augment: bool = False
    loss: dict[str, float] = field(default_factory=dict)  # LossWeights fields
    grad_clip: float | None = None
    init_weights: str | None = None  # start from these weights (fine-tuning) instead of a fresh network
    bn_momentum: float | None = None  # override the network's BatchNorm momentum (0.01) for short runs
    bn_frozen: bool = False  # BatchNorm normalises with the start weights' statistics and keeps them
    row_fill: str = "auto"  # virtual points in a sparse sensor's empty rows, as the Segmenter adds them
    deterministic: bool = True  # deterministic kernels (CPU index_put backward is not, by default)
    log_every: int = 0  # a progress line every N iterations (0: none); read by the default reporter
    quiet: bool = False  # no progress reports from the default reporter (errors are still raised)

    def augment_config(self) -> AugmentConfig | None:
        """The augmentations of the run: the preset's, with ``augment`` overriding; None without."""
        if self.no_augment:
            return None
        base = AugmentConfig.for_preset(self.preset).to_dict()
        unknown = set(self.augment) - set(base)
        if unknown:
            raise InputError(f"unknown augmentation setting(s): {', '.join(sorted(unknown))}")
        merged = {**base, **self.augment}
        values: dict[str, Any] = {k: tuple(v) if isinstance(v, list) else v for k, v in merged.items()}
        return AugmentConfig(**values)

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready settings (a preset equal to a named one is stored by name)."""
        out = asdict(self)
        if isinstance(self.preset, Preset):
            out["preset"] = (
                self.preset.name if self.preset == get_preset(self.preset.name) else self.preset.to_dict()
            )
        return out

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> TrainConfig:
        """The config of :meth:`to_dict` (unknown keys, e.g. from another version, are dropped)."""
        names = {f.name for f in fields(cls)}
        kw = {k: v for k, v in data.items() if k in names}
        if isinstance(kw.get("preset"), dict):
            p = dict(kw["preset"])
            values: dict[str, Any] = {k: tuple(v) if isinstance(v, list) else v for k, v in p.items()}
            kw["preset"] = Preset(**values)
        return cls(**kw)


@dataclass
class TrainResult:
    """Where a run's weights are, and what it did."""

    run: Path
    epochs_done: int
    steps: int
    best_miou: float | None
    best_weights: Path | None
    last_weights: Path | None
    history: list[dict[str, Any]]


# ----------------------------------------------------------------------------- progress reports
class TrainReporter(Protocol):
    """What a training run tells its caller while it runs (on the main process only)."""

    def note(self, message: str) -> None:
        """Something worth knowing that is not an error (e.g. a changed setting on resume)."""

    def epoch_started(self, epoch: int, epochs: int, batches: int) -> None:
        """Epoch ``epoch`` (1-based) of ``epochs`` begins; it has ``batches`` iterations."""

    def iteration(self, epoch: int, index: int, batches: int, loss: float, lr: float) -> None:
        """Iteration ``index`` (0-based) of the epoch is done."""

    def epoch_finished(self, record: dict[str, Any], epochs: int) -> None:
        """The epoch's metrics record (as written to metrics.jsonl) after its checkpoint is written."""


def epoch_summary(record: dict[str, Any], epochs: int) -> str:
    """One line for an epoch record: losses, train (and validation) mIoU, time."""
    val = record.get("val_miou")
    val_text = f" val mIoU {100 * val:.1f}" if val is not None else ""
    train_miou = record.get("train_miou")
    train_text = f"{100 * train_miou:.1f}" if train_miou is not None else "-"
    return (
        f"epoch {record['epoch']}/{epochs}: loss {record['loss'].get('total', 0):.3f} "
        f"train mIoU {train_text}{val_text} ({record['time_s']:.0f} s)"
    )


class LogReporter:
    """The default reporter: ``logging`` records on ``harpnext.train.loop`` (notes as warnings, one
    INFO line per epoch, and one every ``log_every`` iterations when it is positive)."""

    def __init__(self, log_every: int = 0) -> None:
        self.log_every = log_every

    def note(self, message: str) -> None:
        log.warning("%s", message)

    def epoch_started(self, epoch: int, epochs: int, batches: int) -> None:
        pass

    def iteration(self, epoch: int, index: int, batches: int, loss: float, lr: float) -> None:
        if self.log_every and (index + 1) % self.log_every == 0:
            log.info("epoch %d iter %d/%d loss %.3f lr %.2e", epoch, index + 1, batches, loss, lr)

    def epoch_finished(self, record: dict[str, Any], epochs: int) -> None:
        log.info("%s", epoch_summary(record, epochs))


class _Silent:
    """The reporter of a quiet run."""

    def note(self, message: str) -> None:
        pass

    def epoch_started(self, epoch: int, epochs: int, batches: int) -> None:
        pass

    def iteration(self, epoch: int, index: int, batches: int, loss: float, lr: float) -> None:
        pass

    def epoch_finished(self, record: dict[str, Any], epochs: int) -> None:
        pass


# ----------------------------------------------------------------------------- set-up helpers
def autocast_dtype(precision: str, device: torch.device) -> torch.dtype | None:
    """The autocast dtype of a precision setting, or None for plain fp32."""
    if precision == "auto":
        return torch.float16 if device.type == "cuda" else None
    table = {"fp32": None, "fp16": torch.float16, "bf16": torch.bfloat16}
    if precision not in table:
        raise InputError(f"unknown precision {precision!r}; choose auto, fp32, fp16 or bf16")
    if precision == "fp16" and device.type != "cuda":
        raise InputError("fp16 mixed precision needs CUDA; use bf16 (or fp32) on CPU")
    return table[precision]


def seed_everything(seed: int) -> None:
    """Seed Python's, numpy's and torch's global generators."""
    import random

    random.seed(seed)
    np.random.seed(seed % (2**32))
    torch.manual_seed(seed)


def _subset(n: int, limit: int | None, seed: int) -> np.ndarray | None:
    if limit is None or limit >= n:
        return None
    return np.sort(np.random.default_rng([seed, 99]).choice(n, limit, replace=False))


def open_split(root: str, split: str, preset: Preset) -> ScanDataset:
    """A ``ScanDataset`` split checked against the preset's label set."""
    from harpnext.data import ScanDataset

    ds = ScanDataset(root, split)
    if ds.labelset.name != preset.labelset:
        raise InputError(
            f"{root}: dataset label set {ds.labelset.name} does not match preset {preset.name} "
            f"({preset.labelset})"
        )
    return ds


# settings a resumed run must share with the run it continues
_RESUME_KEYS = (
    "preset",
    "batch_size",
    "accum",
    "seed",
    "max_scans",
    "scans_per_epoch",
    "train_split",
    "dataset",
    "freeze",
)


def check_resume(config: TrainConfig, run: Path, resume: bool, reporter: TrainReporter) -> None:
    """Step 1: a resume needs a checkpoint and the same settings; a fresh run needs a fresh folder."""
    if not resume:
        if (run / CHECKPOINT).exists() or (run / METRICS).exists():
            raise RunExistsError(f"{run}: already holds a run", hint="resume it or choose another folder")
        return
    if not (run / CHECKPOINT).is_file():
        raise InputError(f"{run}: nothing to resume (no {CHECKPOINT})")
    try:
        saved = TrainConfig.from_dict(json.loads((run / "config.json").read_text()))
    except (OSError, ValueError, TypeError) as exc:
        raise InputError(f"{run}: unreadable config.json ({exc})") from None
    if saved.epochs != config.epochs:
        reporter.note(
            f"epochs {config.epochs} differs from the run's {saved.epochs}: the learning-rate schedule is "
            "recomputed, so the run is no longer the uninterrupted one"
        )
    for key in _RESUME_KEYS:
        mine, theirs = getattr(config, key), getattr(saved, key)
        if key == "preset":
            mine, theirs = get_preset(mine), get_preset(theirs)
        if mine != theirs:
            raise InputError(
                f"cannot resume: {key} differs from the run's ({getattr(saved, key)!r})",
                hint="resume with the same settings",
            )


def open_splits(
    config: TrainConfig, preset: Preset, reporter: TrainReporter
) -> tuple[ScanDataset, ScanDataset | None]:
    """Step 2: the training split (not empty) and the validation split (None when absent or empty)."""
    check_row_fill(config.row_fill)
    train_scans = open_split(config.dataset, config.train_split, preset)
    if len(train_scans) == 0:
        raise InputError(f"{config.dataset}: split {config.train_split!r} has no scans")
    val_scans = None
    if (
        config.val_split
        and config.val_split in train_scans.manifest["splits"]
        and config.val_split != config.train_split
    ):
        val_scans = open_split(config.dataset, config.val_split, preset)
        if len(val_scans) == 0:
            val_scans = None
    elif config.val_split and config.val_split != "val":
        reporter.note(f"no split {config.val_split!r} in {config.dataset}; best weights = last epoch's")
    return train_scans, val_scans


@dataclass
class Loaders:
    """The training loader (and its per-epoch sampler) and the validation loader."""

    train: DataLoader[Any]
    sampler: EpochSampler
    val: DataLoader[Any] | None


def build_loaders(
    config: TrainConfig,
    preset: Preset,
    train_scans: ScanDataset,
    val_scans: ScanDataset | None,
    d: Dist,
    device: torch.device,
) -> Loaders:
    """Step 3: seeded training set and sampler (this rank's shard), loaders for training and validation."""
    seed_everything(config.seed)
    train_set = TrainScans(
        train_scans,
        preset,
        config.augment_config(),
        config.seed,
        _subset(len(train_scans), config.max_scans, config.seed),
        config.max_points,
        config.crop,
    )
    sampler = EpochSampler(
        len(train_set),
        config.seed,
        shuffle=True,
        rank=d.rank,
        world=d.world,
        pad=True,
        per_epoch=config.scans_per_epoch,
    )
    loader_kw: dict[str, Any] = {
        "num_workers": config.workers,
        "collate_fn": collate,
        "pin_memory": device.type == "cuda",
        "persistent_workers": config.workers > 0,
    }
    if config.workers > 0:
        loader_kw["prefetch_factor"] = 2
    loader = DataLoader(train_set, batch_size=config.batch_size, sampler=sampler, **loader_kw)
    val_loader = None
    if val_scans is not None:
        val_set = TrainScans(
            val_scans,
            preset,
            None,
            config.seed,
            _subset(len(val_scans), config.max_val_scans, config.seed + 1),
        )
        val_sampler = EpochSampler(len(val_set), shuffle=False, rank=d.rank, world=d.world, pad=False)
        val_loader = DataLoader(val_set, batch_size=config.batch_size, sampler=val_sampler, **loader_kw)
    return Loaders(loader, sampler, val_loader)


def freeze_modules(model: torch.nn.Module, names: list[str]) -> None:
    """Parameters of the modules ``names`` (dotted, e.g. ``encoder`` or ``backbone.pixel_stem``)
    no longer train: autograd stops there, so their backward is never computed. Their BatchNorm
    statistics still follow the training scans (the modules stay in training mode)."""
    found = dict(model.named_modules())
    missing = [n for n in names if n not in found]
    if missing:
        raise InputError(f"cannot freeze {', '.join(missing)}: no such module in the network")
    for name in names:
        found[name].requires_grad_(False)


def build_model(config: TrainConfig, preset: Preset, device: torch.device, resume: bool) -> torch.nn.Module:
    """Step 4: a fresh network (or the fine-tuning start weights) on ``device``, BN momentum set."""
    from harpnext.model.network import HARPNeXt

    model: torch.nn.Module = HARPNeXt(preset)
    if config.init_weights and not resume:
        from harpnext.inference.weights_file import load_into

        load_into(model, config.init_weights)
    model = model.to(device)
    freeze_modules(model, config.freeze)
    if config.bn_momentum is not None:
        for module in model.modules():
            if isinstance(module, torch.nn.modules.batchnorm._BatchNorm):
                module.momentum = config.bn_momentum
    return model


# ----------------------------------------------------------------------------- the run's state
@dataclass
class _Run:
    """Everything the epoch steps share."""

    config: TrainConfig
    preset: Preset
    d: Dist
    device: torch.device
    amp: torch.dtype | None
    folder: Path
    reporter: TrainReporter
    loaders: Loaders
    class_names: tuple[str, ...]
    model: torch.nn.Module  # under DDP when distributed
    core: torch.nn.Module  # the network itself
    optimizer: torch.optim.Optimizer
    scaler: torch.amp.GradScaler
    schedule: WarmupCosine
    weights: LossWeights
    meta: dict[str, Any]
    teacher: torch.nn.Module | None = None  # the start weights, frozen, when the loss distills
    start_epoch: int = 0
    step: int = 0
    best: float | None = None
    history: list[dict[str, Any]] = field(default_factory=list)

    @property
    def batches(self) -> int:
        return len(self.loaders.train)


def _load_checkpoint(r: _Run) -> None:
    """Step 5 (resume): model, optimiser, scaler, counters, history and RNG states from checkpoint.pt."""
    state = load_checkpoint(r.folder / CHECKPOINT, r.core, r.device)
    r.optimizer.load_state_dict(state["optimizer"])
    r.scaler.load_state_dict(state["scaler"])
    r.start_epoch, r.step, r.best = state["epoch"], state["step"], state["best_miou"]
    r.history = json.loads(state.get("history", "[]"))
    set_rng_state(state["rng"])


def _prepare_folder(r: _Run, resume: bool) -> None:
    """The run folder with the config; on resume, the metrics of the checkpointed epochs only (a
    crash may have left one more line)."""
    r.folder.mkdir(parents=True, exist_ok=True)
    (r.folder / "config.json").write_text(json.dumps(r.config.to_dict(), indent=2) + "\n")
    if resume:
        (r.folder / METRICS).write_text("".join(json.dumps(h) + "\n" for h in r.history))


# ----------------------------------------------------------------------------- one epoch
def train_step(r: _Run, i: int, batch: dict[str, Any], epoch: int) -> tuple[dict[str, float], torch.Tensor]:
    """One iteration: forward, loss, backward; an optimiser step every ``accum`` batches.

    Returns the loss parts and the logits.
    """
    from harpnext.model.preprocess import preprocess

    config, device, amp = r.config, r.device, r.amp
    pts, labels, sizes, original = row_filled(batch, r.preset, config.row_fill, device)
    last_micro = (i + 1) % config.accum == 0 or i + 1 == r.batches
    sync: AbstractContextManager[Any] = (
        r.model.no_sync() if r.d.enabled and not last_micro else nullcontext()  # type: ignore[operator]
    )
    with sync:
        pb = preprocess(pts, sizes, r.preset)
        if config.crop is not None:
            pb = crop_batch(pb, config.crop)
        with torch.autocast(device.type, dtype=amp, enabled=amp is not None):
            out = r.model(pb, with_aux=True)
        loss, parts = harpnext_loss(
            out["logits"], out["aux"], labels, pb.pixel, r.weights, r.preset.ignore_index
        )
        if r.teacher is not None:
            with torch.no_grad(), torch.autocast(device.type, dtype=amp, enabled=amp is not None):
                taught = r.teacher(pb, with_aux=False)["logits"]
            kd = distillation_loss(out["logits"], taught)
            loss = loss + r.weights.distill * kd
            parts["distill"] = float(kd.detach())
            parts["total"] = float(loss.detach())
        if not math.isfinite(parts["total"]):
            raise FloatingPointError(f"loss is {parts['total']} at epoch {epoch + 1} iteration {i + 1}")
        r.scaler.scale(loss / config.accum).backward()
    if last_micro:
        if config.grad_clip:
            r.scaler.unscale_(r.optimizer)
            torch.nn.utils.clip_grad_norm_(r.model.parameters(), config.grad_clip)
        r.scaler.step(r.optimizer)
        r.scaler.update()
        r.optimizer.zero_grad(set_to_none=True)
        r.step += 1
    return parts, out["logits"][original]


def row_filled(
    batch: dict[str, Any], preset: Preset, mode: str, device: torch.device
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
    """A batch's points, labels and sizes on ``device`` with the row fill of ``mode``
    (``harpnext.model.row_fill``: what the Segmenter adds at inference), and the mask of its own
    points. Virtual points are labelled ``ignore``: they fill pixels and are never scored."""
    pts = batch["points"].to(device, non_blocking=True)
    labels = batch["labels"].to(device, non_blocking=True)
    filled, sizes, original = fill_rows(pts, batch["sizes"], preset, mode)
    if filled.shape[0] == pts.shape[0]:
        return pts, labels, sizes, original
    full = labels.new_full((filled.shape[0],), preset.ignore_index)
    full[original] = labels
    return filled, full, sizes, original


def train_epoch(r: _Run, epoch: int) -> dict[str, Any]:
    """Step 6: one pass over this epoch's draw of the training split; returns the epoch's record
    (losses, lr, train mIoU, scans seen) without validation."""
    r.loaders.sampler.set_epoch(epoch)
    r.model.train()
    if r.config.bn_frozen:
        for module in r.model.modules():
            if isinstance(module, torch.nn.modules.batchnorm._BatchNorm):
                module.eval()
    meter = ConfusionMeter(r.preset.num_classes, r.preset.ignore_index)
    sums: dict[str, float] = {}
    if r.d.main:
        r.reporter.epoch_started(epoch + 1, r.config.epochs, r.batches)
    r.optimizer.zero_grad(set_to_none=True)
    scans = 0
    lr = r.schedule(r.step)
    for i, batch in enumerate(r.loaders.train):
        lr = r.schedule(r.step)
        for group in r.optimizer.param_groups:
            group["lr"] = lr
        parts, logits = train_step(r, i, batch, epoch)
        meter.update(batch["labels"], logits.detach().argmax(1).cpu(), batch["original"])
        for k, v in parts.items():
            sums[k] = sums.get(k, 0.0) + v
        scans += len(batch["sizes"])
        if r.d.main:
            r.reporter.iteration(epoch + 1, i, r.batches, parts["total"], lr)
    sum_confusion(meter, r.d, r.device)
    train_scores = meter.scores(r.class_names)
    return {
        "epoch": epoch + 1,
        "step": r.step,
        "lr": lr,
        "loss": {k: v / r.batches for k, v in sums.items()},
        "train_miou": train_scores.miou,
        "train_oacc": train_scores.oacc,
        "train_scans": scans * r.d.world,
        "time_s": None,
    }


@torch.no_grad()
def evaluate_model(
    model: torch.nn.Module,
    loader: DataLoader[Any],
    preset: Preset,
    device: torch.device,
    amp: torch.dtype | None,
    d: Dist | None = None,
    row_fill: str = "auto",
) -> ConfusionMeter:
    """Confusion matrix of ``model`` over every batch of ``loader`` (original points only).

    Under DDP each rank scores its own shard (no padding) and the matrices are summed.
    """
    from harpnext.model.preprocess import preprocess

    meter = ConfusionMeter(preset.num_classes, preset.ignore_index)
    was_training = model.training
    model.eval()
    for batch in loader:
        pts, _, sizes, original = row_filled(batch, preset, row_fill, device)
        pb = preprocess(pts, sizes, preset)
        with torch.autocast(device.type, dtype=amp, enabled=amp is not None):
            logits = model(pb, with_aux=False)["logits"][original]
        meter.update(batch["labels"], logits.argmax(1).cpu(), batch["original"])
    if d is not None:
        sum_confusion(meter, d, device)
    model.train(was_training)
    return meter


def _validate(r: _Run, record: dict[str, Any]) -> float | None:
    """The validation scores added to ``record``; returns the epoch's score (validation mIoU, or the
    training mIoU without a validation split)."""
    if r.loaders.val is None:
        return record["train_miou"]
    # the bare network, not through DDP: no collectives but the confusion sum
    vs = evaluate_model(r.core, r.loaders.val, r.preset, r.device, r.amp, r.d, r.config.row_fill).scores(
        r.class_names
    )
    record.update(
        val_miou=vs.miou,
        val_oacc=vs.oacc,
        val_iou=dict(zip(vs.class_names, vs.iou, strict=False)),
        val_points=vs.points,
    )
    return vs.miou


def _keep_if_best(r: _Run, epoch: int, score: float | None) -> bool:
    """best.safetensors from the current weights when ``score`` beats the best so far; True if so."""
    improved = score is not None and (r.best is None or score > r.best)
    if improved:
        r.best = score
        export_weights(
            r.core,
            r.folder / BEST,
            r.preset,
            {
                **r.meta,
                "epoch": epoch,
                "selected_by": "val_miou" if r.loaders.val is not None else "train_miou",
                "miou": score,
            },
        )
    return improved


def _save_run_state(r: _Run, epoch: int) -> None:
    """checkpoint.pt: everything a resume needs after ``epoch`` (1-based)."""
    save_checkpoint(
        {
            "model": r.core.state_dict(),
            "optimizer": r.optimizer.state_dict(),
            "scaler": r.scaler.state_dict(),
            "epoch": epoch,
            "step": r.step,
            "best_miou": r.best,
            "rng": rng_state(),
            "history": json.dumps(r.history),  # JSON text: the checkpoint stays weights_only-loadable
            "config": json.dumps(r.config.to_dict()),
        },
        r.folder / CHECKPOINT,
    )


def end_epoch(
    r: _Run, record: dict[str, Any], started: float, on_epoch: Callable[[dict[str, Any]], None] | None
) -> None:
    """Step 7: validation, then on the main process the best weights, the metrics line and the
    checkpoint; then the reports."""
    score = _validate(r, record)
    record["time_s"] = round(time.time() - started, 2)
    r.history.append(record)
    if not r.d.main:
        return
    epoch = record["epoch"]
    record["best"] = _keep_if_best(r, epoch, score)
    with open(r.folder / METRICS, "a") as fh:
        fh.write(json.dumps(record) + "\n")
    _save_run_state(r, epoch)
    r.reporter.epoch_finished(record, r.config.epochs)
    if on_epoch is not None:
        on_epoch(record)


def _final_weights(r: _Run) -> Path | None:
    """last.safetensors (and best.safetensors when no epoch was ever scored)."""
    if not r.d.main:
        return None
    meta = {**r.meta, "epoch": len(r.history)}
    last = export_weights(r.core, r.folder / LAST, r.preset, meta)
    if r.best is None or not (r.folder / BEST).exists():
        export_weights(r.core, r.folder / BEST, r.preset, meta)
    return last


# ----------------------------------------------------------------------------- the loop
def _reporter_of(config: TrainConfig, reporter: TrainReporter | None, d: Dist) -> TrainReporter:
    """The caller's reporter (default: :class:`LogReporter`, or silence when ``config.quiet``) on the
    main process; silence on the others."""
    if not d.main:
        return _Silent()
    if reporter is None:
        return _Silent() if config.quiet else LogReporter(config.log_every)
    return reporter


def build_run(
    config: TrainConfig,
    preset: Preset,
    d: Dist,
    device: torch.device,
    amp: torch.dtype | None,
    reporter: TrainReporter,
    resume: bool,
) -> _Run:
    """Steps 2 to 4: splits, loaders, network, then the optimiser, grad scaler, learning-rate
    schedule and loss weights of the run."""
    train_scans, val_scans = open_splits(config, preset, reporter)
    loaders = build_loaders(config, preset, train_scans, val_scans, d, device)
    model = build_model(config, preset, device, resume)
    trainable = [q for q in model.parameters() if q.requires_grad]
    optimizer = torch.optim.AdamW(trainable, lr=config.lr, weight_decay=config.weight_decay)
    steps_per_epoch = math.ceil(len(loaders.train) / config.accum)
    return _Run(
        config=config,
        preset=preset,
        d=d,
        device=device,
        amp=amp,
        folder=Path(config.output),
        reporter=reporter,
        loaders=loaders,
        class_names=tuple(train_scans.labelset.class_names),
        model=model,
        core=model,
        optimizer=optimizer,
        scaler=torch.amp.GradScaler("cuda", enabled=amp is torch.float16),
        schedule=WarmupCosine.for_epochs(
            config.lr, config.min_lr, config.warmup_epochs, config.epochs, steps_per_epoch
        ),
        weights=LossWeights(**config.loss),
        meta={"preset": preset.name, "dataset": config.dataset, "seed": config.seed},
        teacher=build_teacher(config, preset, device),
    )


def build_teacher(config: TrainConfig, preset: Preset, device: torch.device) -> torch.nn.Module | None:
    """Step 4b: the start weights as a frozen network in eval mode, when the loss distills
    (``loss["distill"]`` > 0; needs ``init_weights``); None otherwise."""
    if not config.loss.get("distill"):
        return None
    if not config.init_weights:
        raise InputError("distillation needs start weights (init_weights) to learn from")
    from harpnext.inference.weights_file import load_into
    from harpnext.model.network import HARPNeXt

    teacher = HARPNeXt(preset)
    load_into(teacher, config.init_weights)
    return teacher.to(device).eval().requires_grad_(False)


def start_run(r: _Run, resume: bool) -> None:
    """Step 5: the checkpoint's state on resume, the network under DDP when distributed, and the
    run folder (main process)."""
    if resume:
        _load_checkpoint(r)
    r.model = wrap_model(r.core, r.d, r.device)
    if r.d.enabled:  # SyncBatchNorm conversion makes a new module: the network is the one DDP holds
        r.core = cast(torch.nn.Module, r.model.module)
    if r.d.main:
        _prepare_folder(r, resume)


@contextmanager
def _run_settings(config: TrainConfig, d: Dist) -> Iterator[None]:
    """Deterministic kernels for the run when asked (the previous setting restored after), and the
    process group shut down at the end."""
    was_deterministic = torch.are_deterministic_algorithms_enabled()
    if config.deterministic:
        os.environ.setdefault("CUBLAS_WORKSPACE_CONFIG", ":4096:8")
        torch.use_deterministic_algorithms(True, warn_only=True)
    try:
        yield
    finally:
        torch.use_deterministic_algorithms(was_deterministic)
        shutdown_distributed(d)


def train(
    config: TrainConfig,
    resume: bool = False,
    on_epoch: Callable[[dict[str, Any]], None] | None = None,
    *,
    reporter: TrainReporter | None = None,
) -> TrainResult:
    """Run (or resume) a training run into ``config.output``; returns where the weights are.

    ``on_epoch`` is called with each epoch's record after its checkpoint is written; ``reporter``
    receives the progress (default: :class:`LogReporter`, or nothing when ``config.quiet``).
    """
    preset = get_preset(config.preset)
    if config.accum < 1 or config.batch_size < 1 or config.epochs < 1:
        raise InputError("epochs, batch size and accumulation must be at least 1")
    d = init_distributed(config.device)
    reporter = _reporter_of(config, reporter, d)
    device = pick_device(config.device, d)
    amp = autocast_dtype(config.precision, device)
    folder = Path(config.output)
    check_resume(config, folder, resume, reporter)
    r = build_run(config, preset, d, device, amp, reporter, resume)
    start_run(r, resume)
    with _run_settings(config, d):
        for epoch in range(r.start_epoch, config.epochs):
            started = time.time()
            record = train_epoch(r, epoch)
            end_epoch(r, record, started, on_epoch)
        last_path = _final_weights(r)
    best_path = (folder / BEST) if d.main else None
    return TrainResult(folder, len(r.history), r.step, r.best, best_path, last_path, r.history)
