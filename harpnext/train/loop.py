"""Training of HARP-NeXt on a dataset in the scan schema (``harpnext.data``), as the paper has it.

One process per device; ``torchrun`` starts several (env RANK / WORLD_SIZE / LOCAL_RANK) and the
same code then runs DistributedDataParallel with SyncBatchNorm. Nothing needs a GPU; a GPU is used
when present (``device="auto"``), with mixed precision.

The run folder holds:
    config.json        the TrainConfig of the run
    checkpoint.pt      model, optimiser, grad scaler, step, epoch, best score, RNG states (every epoch)
    metrics.jsonl      one JSON object per epoch (losses, lr, train and val mIoU, per-class IoU, time)
    best.safetensors   weights with the best validation mIoU (our format, ``harpnext.inference.weights_file``)
    last.safetensors   weights after the last epoch
Resuming loads checkpoint.pt and continues at the next epoch; since every random draw is a function
of (seed, epoch, sample) and the learning rate a function of the step, the resumed run is the one
that would have run uninterrupted.
"""

from __future__ import annotations

import json
import math
import os
import random
import sys
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field, fields
from pathlib import Path

import numpy as np
import torch
import torch.distributed as dist
from torch.utils.data import DataLoader

from harpnext.atomic import atomic_write
from harpnext.errors import InputError
from harpnext.evaluation.metrics import ConfusionMeter
from harpnext.presets import Preset, get_preset
from harpnext.train.augment import AugmentConfig
from harpnext.train.losses import LossWeights, harpnext_loss
from harpnext.train.schedule import WarmupCosine
from harpnext.train.trainset import EpochSampler, TrainScans, collate

CHECKPOINT = "checkpoint.pt"
METRICS = "metrics.jsonl"
BEST = "best.safetensors"
LAST = "last.safetensors"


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
    augment: dict = field(default_factory=dict)  # AugmentConfig fields overriding the preset's
    no_augment: bool = False
    loss: dict = field(default_factory=dict)  # LossWeights fields
    grad_clip: float | None = None
    init_weights: str | None = None  # start from these weights (fine-tuning) instead of a fresh network
    bn_momentum: float | None = None  # override the network's BatchNorm momentum (0.01) for short runs
    deterministic: bool = True  # deterministic kernels (CPU index_put backward is not, by default)
    log_every: int = 0  # a plain log line every N iterations (0: only with no bar)
    quiet: bool = False

    def augment_config(self) -> AugmentConfig | None:
        if self.no_augment:
            return None
        base = AugmentConfig.for_preset(self.preset).to_dict()
        unknown = set(self.augment) - set(base)
        if unknown:
            raise InputError(f"unknown augmentation setting(s): {', '.join(sorted(unknown))}")
        merged = {**base, **self.augment}
        return AugmentConfig(**{k: tuple(v) if isinstance(v, list) else v for k, v in merged.items()})

    def to_dict(self) -> dict:
        out = asdict(self)
        if isinstance(self.preset, Preset):
            out["preset"] = (
                self.preset.name if self.preset == get_preset(self.preset.name) else self.preset.to_dict()
            )
        return out

    @classmethod
    def from_dict(cls, data: dict) -> TrainConfig:
        names = {f.name for f in fields(cls)}
        kw = {k: v for k, v in data.items() if k in names}
        if isinstance(kw.get("preset"), dict):
            p = dict(kw["preset"])
            kw["preset"] = Preset(**{k: tuple(v) if isinstance(v, list) else v for k, v in p.items()})
        return cls(**kw)


@dataclass
class TrainResult:
    run: Path
    epochs_done: int
    steps: int
    best_miou: float | None
    best_weights: Path | None
    last_weights: Path | None
    history: list[dict]


# ----------------------------------------------------------------------------- distributed helpers
@dataclass
class Dist:
    rank: int = 0
    world: int = 1
    local_rank: int = 0

    @property
    def enabled(self) -> bool:
        return self.world > 1

    @property
    def main(self) -> bool:
        return self.rank == 0


def init_distributed(device: str) -> Dist:
    """Join the torchrun process group when WORLD_SIZE > 1 (NCCL on CUDA, gloo on CPU)."""
    world = int(os.environ.get("WORLD_SIZE", "1"))
    if world <= 1:
        return Dist()
    rank, local = int(os.environ.get("RANK", "0")), int(os.environ.get("LOCAL_RANK", "0"))
    use_cuda = (torch.cuda.is_available() and device in ("auto", "cuda")) or device.startswith("cuda")
    if not dist.is_initialized():
        dist.init_process_group(backend="nccl" if use_cuda else "gloo")
    if use_cuda:
        torch.cuda.set_device(local)
    return Dist(rank, world, local)


def pick_device(name: str, d: Dist) -> torch.device:
    if name == "auto":
        name = "cuda" if torch.cuda.is_available() else "cpu"
    if name == "cuda" and d.enabled:
        return torch.device("cuda", d.local_rank)
    try:
        device = torch.device(name)
    except RuntimeError as exc:
        raise InputError(f"unknown device {name!r} ({exc})") from None
    if device.type == "cuda" and not torch.cuda.is_available():
        raise InputError("device cuda asked for, but torch sees no CUDA device")
    return device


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


# ----------------------------------------------------------------------------- state, files
def _atomic_save(obj: object, path: Path) -> None:
    with atomic_write(path) as fh:
        torch.save(obj, fh)


def _rng_state() -> dict:
    state = {
        "torch": torch.get_rng_state(),
        "numpy": np.random.get_state(),
        "python": random.getstate(),
    }
    if torch.cuda.is_available():
        state["cuda"] = torch.cuda.get_rng_state_all()
    return state


def _set_rng_state(state: dict) -> None:
    torch.set_rng_state(state["torch"])
    np.random.set_state(state["numpy"])
    random.setstate(state["python"])
    if "cuda" in state and torch.cuda.is_available():
        torch.cuda.set_rng_state_all(state["cuda"])


def seed_everything(seed: int) -> None:
    random.seed(seed)
    np.random.seed(seed % (2**32))
    torch.manual_seed(seed)


def export_weights(
    model: torch.nn.Module,
    path: Path,
    preset: Preset,
    metadata: dict,
    dtype: torch.dtype | None = None,
) -> Path:
    """Write ``model`` in our safetensors format (``harpnext.inference.weights_file``), optionally cast (fp16)."""
    from harpnext.inference.weights_file import save_weights

    save_weights(
        model,
        path,
        preset,
        extra_metadata={k: str(v) for k, v in metadata.items()},
        dtype=dtype or torch.float32,
    )
    return path


def export_run_weights(
    run: str | Path,
    path: str | Path,
    fp16: bool = False,
    metadata: dict | None = None,
    which: str = BEST,
) -> Path:
    """Copy a run's best (or last) weights to ``path``, in fp16 if asked, adding training facts
    (epochs, steps, scans, best validation mIoU, the run's config) to the file's metadata."""
    from harpnext.inference.weights_file import load_weights, save_weights

    run = Path(run)
    source = run / which
    state, meta = load_weights(source)
    config = json.loads((run / "config.json").read_text()) if (run / "config.json").is_file() else {}
    history = []
    if (run / METRICS).is_file():
        history = [json.loads(line) for line in (run / METRICS).read_text().splitlines() if line.strip()]
    extra = {
        k: v
        for k, v in meta.items()
        if k
        not in (
            "format",
            "format_version",
            "preset",
            "preset_config",
            "labelset",
            "class_names",
            "num_classes",
            "harpnext_version",
            "dtype",
        )
    }
    extra.update(
        {
            "train_config": json.dumps(config, sort_keys=True),
            "train_epochs_done": str(len(history)),
            "train_steps": str(history[-1]["step"]) if history else "0",
            "train_scans_seen": str(sum(h.get("train_scans", 0) for h in history)),
        }
    )
    extra.update({str(k): str(v) for k, v in (metadata or {}).items()})
    return save_weights(
        state,
        path,
        meta["preset"],
        extra_metadata=extra,
        dtype=torch.float16 if fp16 else torch.float32,
    )


def _subset(n: int, limit: int | None, seed: int) -> np.ndarray | None:
    if limit is None or limit >= n:
        return None
    return np.sort(np.random.default_rng([seed, 99]).choice(n, limit, replace=False))


def open_split(root: str, split: str, preset: Preset):
    """A ``ScanDataset`` split checked against the preset's label set."""
    from harpnext.data import ScanDataset

    ds = ScanDataset(root, split)
    if ds.labelset.name != preset.labelset:
        raise InputError(
            f"{root}: dataset label set {ds.labelset.name} does not match preset {preset.name} "
            f"({preset.labelset})"
        )
    return ds


# ----------------------------------------------------------------------------- progress
class _Progress:
    """A rich bar on a terminal; otherwise plain lines every ``log_every`` iterations."""

    def __init__(self, enabled: bool, log_every: int):
        self.bar = None
        self.log_every = log_every
        self.enabled = enabled
        if enabled and sys.stderr.isatty():
            from rich.progress import (
                BarColumn,
                MofNCompleteColumn,
                Progress,
                TextColumn,
                TimeRemainingColumn,
            )

            self.bar = Progress(
                TextColumn("{task.description}"),
                BarColumn(),
                MofNCompleteColumn(),
                TimeRemainingColumn(),
                TextColumn("{task.fields[info]}"),
                transient=False,
            )
            self.bar.start()
        self.task = None

    def start(self, description: str, total: int) -> None:
        if self.bar is not None:
            if self.task is not None:
                self.bar.remove_task(self.task)
            self.task = self.bar.add_task(description, total=total, info="")

    def advance(self, i: int, total: int, info: str, epoch: int) -> None:
        if self.bar is not None:
            self.bar.update(self.task, advance=1, info=info)
        elif self.enabled and self.log_every and (i + 1) % self.log_every == 0:
            print(f"epoch {epoch} iter {i + 1}/{total} {info}", file=sys.stderr, flush=True)

    def line(self, text: str) -> None:
        if not self.enabled:
            return
        if self.bar is not None:
            self.bar.console.print(text)
        else:
            print(text, file=sys.stderr, flush=True)

    def close(self) -> None:
        if self.bar is not None:
            self.bar.stop()


# ----------------------------------------------------------------------------- evaluation helper
@torch.no_grad()
def evaluate_model(
    model: torch.nn.Module,
    loader: DataLoader,
    preset: Preset,
    device: torch.device,
    amp: torch.dtype | None,
    d: Dist | None = None,
) -> ConfusionMeter:
    """Confusion matrix of ``model`` over every batch of ``loader`` (original points only).

    Under DDP each rank scores its own shard (no padding) and the matrices are summed.
    """
    from harpnext.model.preprocess import preprocess

    meter = ConfusionMeter(preset.num_classes, preset.ignore_index)
    was_training = model.training
    model.eval()
    for batch in loader:
        pts = batch["points"].to(device, non_blocking=True)
        pb = preprocess(pts, batch["sizes"], preset)
        with torch.autocast(device.type, dtype=amp, enabled=amp is not None):
            logits = model(pb, with_aux=False)["logits"]
        meter.update(batch["labels"], logits.argmax(1).cpu(), batch["original"])
    if d is not None and d.enabled:
        m = meter.matrix.to(device)
        dist.all_reduce(m)
        meter.matrix = m.cpu()
    model.train(was_training)
    return meter


# ----------------------------------------------------------------------------- the loop
def train(
    config: TrainConfig, resume: bool = False, on_epoch: Callable[[dict], None] | None = None
) -> TrainResult:
    """Run (or resume) a training run into ``config.output``; returns where the weights are."""
    from harpnext.model.network import HARPNeXt
    from harpnext.model.preprocess import preprocess

    preset = get_preset(config.preset)
    if config.accum < 1 or config.batch_size < 1 or config.epochs < 1:
        raise InputError("epochs, batch size and accumulation must be at least 1")
    d = init_distributed(config.device)
    device = pick_device(config.device, d)
    amp = autocast_dtype(config.precision, device)
    run = Path(config.output)
    ckpt_path = run / CHECKPOINT
    if resume:
        if not ckpt_path.is_file():
            raise InputError(f"{run}: nothing to resume (no {CHECKPOINT})")
        try:
            saved = TrainConfig.from_dict(json.loads((run / "config.json").read_text()))
        except (OSError, ValueError, TypeError) as exc:
            raise InputError(f"{run}: unreadable config.json ({exc})") from None
        if saved.epochs != config.epochs and not config.quiet:
            print(
                f"note: --epochs {config.epochs} differs from the run's {saved.epochs}: the learning-rate "
                "schedule is recomputed, so the run is no longer the uninterrupted one",
                file=sys.stderr,
            )
        for key in (
            "preset",
            "batch_size",
            "accum",
            "seed",
            "max_scans",
            "scans_per_epoch",
            "train_split",
            "dataset",
        ):
            mine, theirs = getattr(config, key), getattr(saved, key)
            if key == "preset":
                mine, theirs = get_preset(mine), get_preset(theirs)
            if mine != theirs:
                raise InputError(
                    f"--resume: {key} differs from the run's ({getattr(saved, key)!r}); "
                    "resume with the same settings"
                )
    elif ckpt_path.exists() or (run / METRICS).exists():
        raise InputError(f"{run}: already holds a run; use --resume to continue it or choose another folder")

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

    elif config.val_split and config.val_split != "val" and not config.quiet:
        print(
            f"note: no split {config.val_split!r} in {config.dataset}; best weights = last epoch's",
            file=sys.stderr,
        )

    seed_everything(config.seed)
    train_set = TrainScans(
        train_scans,
        preset,
        config.augment_config(),
        config.seed,
        _subset(len(train_scans), config.max_scans, config.seed),
        config.max_points,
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
    loader_kw = {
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

    model = HARPNeXt(preset)
    if config.init_weights and not resume:
        from harpnext.inference.weights_file import load_into

        load_into(model, config.init_weights)
    model = model.to(device)
    if config.bn_momentum is not None:
        for module in model.modules():
            if isinstance(module, torch.nn.modules.batchnorm._BatchNorm):
                module.momentum = config.bn_momentum
    optimizer = torch.optim.AdamW(model.parameters(), lr=config.lr, weight_decay=config.weight_decay)
    scaler = torch.amp.GradScaler("cuda", enabled=amp is torch.float16)
    batches = len(loader)
    steps_per_epoch = math.ceil(batches / config.accum)
    schedule = WarmupCosine.for_epochs(
        config.lr, config.min_lr, config.warmup_epochs, config.epochs, steps_per_epoch
    )
    weights = LossWeights(**config.loss)

    start_epoch, step, best, history = 0, 0, None, []
    if resume:
        try:
            state = torch.load(ckpt_path, map_location=device, weights_only=False)
            model.load_state_dict(state["model"])
        except Exception as exc:  # noqa: BLE001 - a truncated or foreign checkpoint
            raise InputError(
                f"{ckpt_path}: cannot resume from it ({' '.join(str(exc).split())[:160]})"
            ) from None
        optimizer.load_state_dict(state["optimizer"])
        scaler.load_state_dict(state["scaler"])
        start_epoch, step, best = state["epoch"], state["step"], state["best_miou"]
        history = state.get("history", [])
        _set_rng_state(state["rng"])
    if d.enabled:
        if device.type == "cuda":  # SyncBatchNorm runs on GPUs only; CPU ranks keep per-rank statistics
            model = torch.nn.SyncBatchNorm.convert_sync_batchnorm(model)
        model = torch.nn.parallel.DistributedDataParallel(
            model, device_ids=[device.index] if device.type == "cuda" else None
        )
    core = model.module if d.enabled else model
    if d.main:
        run.mkdir(parents=True, exist_ok=True)
        (run / "config.json").write_text(json.dumps(config.to_dict(), indent=2) + "\n")
        if resume:  # the metrics of the checkpointed epochs only (a crash may have left one more line)
            (run / METRICS).write_text("".join(json.dumps(h) + "\n" for h in history))
    progress = _Progress(d.main and not config.quiet, config.log_every or (0 if sys.stderr.isatty() else 10))
    meta = {"preset": preset.name, "dataset": config.dataset, "seed": config.seed}
    best_path = run / BEST if d.main else None
    was_deterministic = torch.are_deterministic_algorithms_enabled()
    if config.deterministic:
        os.environ.setdefault("CUBLAS_WORKSPACE_CONFIG", ":4096:8")
        torch.use_deterministic_algorithms(True, warn_only=True)
    try:
        for epoch in range(start_epoch, config.epochs):
            t0 = time.time()
            sampler.set_epoch(epoch)
            model.train()
            meter = ConfusionMeter(preset.num_classes, preset.ignore_index)
            sums: dict[str, float] = {}
            progress.start(f"epoch {epoch + 1}/{config.epochs}", batches)
            optimizer.zero_grad(set_to_none=True)
            scans = 0
            for i, batch in enumerate(loader):
                lr = schedule(step)
                for group in optimizer.param_groups:
                    group["lr"] = lr
                pts = batch["points"].to(device, non_blocking=True)
                labels = batch["labels"].to(device, non_blocking=True)
                last_micro = (i + 1) % config.accum == 0 or i + 1 == batches
                sync = model.no_sync() if d.enabled and not last_micro else _null()
                with sync:
                    pb = preprocess(pts, batch["sizes"], preset)
                    with torch.autocast(device.type, dtype=amp, enabled=amp is not None):
                        out = model(pb, with_aux=True)
                    loss, parts = harpnext_loss(
                        out["logits"], out["aux"], labels, pb.pixel, weights, preset.ignore_index
                    )
                    if not math.isfinite(parts["total"]):
                        raise FloatingPointError(
                            f"loss is {parts['total']} at epoch {epoch + 1} iteration {i + 1}"
                        )
                    scaler.scale(loss / config.accum).backward()
                if last_micro:
                    if config.grad_clip:
                        scaler.unscale_(optimizer)
                        torch.nn.utils.clip_grad_norm_(model.parameters(), config.grad_clip)
                    scaler.step(optimizer)
                    scaler.update()
                    optimizer.zero_grad(set_to_none=True)
                    step += 1
                meter.update(batch["labels"], out["logits"].detach().argmax(1).cpu(), batch["original"])
                for k, v in parts.items():
                    sums[k] = sums.get(k, 0.0) + v
                scans += len(batch["sizes"])
                progress.advance(i, batches, f"loss {parts['total']:.3f} lr {lr:.2e}", epoch + 1)
            if d.enabled:
                dist.all_reduce(m := meter.matrix.to(device))
                meter.matrix = m.cpu()
            train_scores = meter.scores(train_scans.labelset.class_names)
            record = {
                "epoch": epoch + 1,
                "step": step,
                "lr": lr,
                "loss": {k: v / batches for k, v in sums.items()},
                "train_miou": train_scores.miou,
                "train_oacc": train_scores.oacc,
                "train_scans": scans * d.world,
                "time_s": None,
            }
            if val_loader is not None:
                vm = evaluate_model(
                    core, val_loader, preset, device, amp, d
                )  # not through DDP: no collectives
                vs = vm.scores(train_scans.labelset.class_names)
                record.update(
                    val_miou=vs.miou,
                    val_oacc=vs.oacc,
                    val_iou=dict(zip(vs.class_names, vs.iou, strict=False)),
                    val_points=vs.points,
                )
                score = vs.miou
            else:
                score = train_scores.miou
            record["time_s"] = round(time.time() - t0, 2)
            history.append(record)
            if d.main:
                improved = score is not None and (best is None or score > best)
                if improved:
                    best = score
                    export_weights(
                        core,
                        best_path,
                        preset,
                        {
                            **meta,
                            "epoch": epoch + 1,
                            "selected_by": "val_miou" if val_loader is not None else "train_miou",
                            "miou": score,
                        },
                    )
                record["best"] = improved
                with open(run / METRICS, "a") as fh:
                    fh.write(json.dumps(record) + "\n")
                _atomic_save(
                    {
                        "model": core.state_dict(),
                        "optimizer": optimizer.state_dict(),
                        "scaler": scaler.state_dict(),
                        "epoch": epoch + 1,
                        "step": step,
                        "best_miou": best,
                        "rng": _rng_state(),
                        "history": history,
                        "config": config.to_dict(),
                    },
                    ckpt_path,
                )
                val_text = (
                    f" val mIoU {100 * record['val_miou']:.1f}" if record.get("val_miou") is not None else ""
                )
                train_text = f"{100 * train_scores.miou:.1f}" if train_scores.miou is not None else "-"
                progress.line(
                    f"epoch {epoch + 1}/{config.epochs}: loss {record['loss'].get('total', 0):.3f} "
                    f"train mIoU {train_text}{val_text} ({record['time_s']:.0f} s)"
                )
                if on_epoch is not None:
                    on_epoch(record)
        last_path = None
        if d.main:
            last_path = export_weights(core, run / LAST, preset, {**meta, "epoch": len(history)})
            if best is None or not (run / BEST).exists():
                export_weights(core, run / BEST, preset, {**meta, "epoch": len(history)})
    finally:
        progress.close()
        torch.use_deterministic_algorithms(was_deterministic)
        if d.enabled and dist.is_initialized():
            dist.destroy_process_group()
    return TrainResult(run, len(history), step, best, (run / BEST) if d.main else None, last_path, history)


class _null:
    def __enter__(self):
        return self

    def __exit__(self, *exc):
        return False
