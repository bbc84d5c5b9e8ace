"""Fine-tuning: a few to a few hundred corrected scans on top of existing weights, in minutes.

:class:`FinetuneRecipe` is the recipe as settings of :class:`harpnext.train.loop.TrainConfig`:

- a short schedule: about ``scans_seen`` training scans in all (144: 24 epochs of 6 scans, 72
  steps), at least ``min_epochs`` and at most ``max_epochs`` epochs. On the drives of
  ``benchmarks/loop.py --seed 1`` 24 epochs gained as much as 40 (random scans 52.6 against 52.4 %
  mIoU, ``score`` scans 49.9 against 49.2 %) in 9.7-9.8 minutes instead of 16-17; on those of
  ``--seed 0`` 2.6 points less on the random scans (45.3 against 47.9 %), as much on ``score``'s;
- whole scans (``crop`` None): windows of a third of the width (``harpnext.train.crop``) cost a
  third of a step, but 120 steps on them (40 epochs) took the simulated VLP-16 drive from 50.4 %
  to 27.0 % mIoU;
- a peak learning rate of 3e-4 (a third of the paper's 1e-3: the start weights are already good),
  one warm-up epoch, cosine to 1e-5;
- BatchNorm statistics that move, at momentum 0.1: a new sensor's features have other statistics,
  and the weights adapt to them only when they are used. They cost accuracy first: on a simulated
  VLP-16 drive the demo weights score 50.4 % mIoU with their own statistics, 30.5 % with each
  batch's and 19.9 % with statistics re-estimated on 6 of its scans. Frozen statistics
  (``bn_frozen``) leave each weight's change unrenormalised: at lr 3e-4 they lost within 3 steps
  too, at 3e-5 they gained about 5 points within 6 steps and fell back by 12. Neither setting
  gains on that drive yet: the whole recipe (72 steps) ended at 31.1 % on the 6 most uncertain
  scans and 45.3 % on 6 random ones, from 50.4 % (``benchmarks/loop.py``; docs/training.md says why);
  on the drives of ``--seed 1`` the same recipe took 44.4 % to 49.9 % and 52.6 %;
- augmentation on (the preset's, as in full training; ``augment`` overrides settings);
- batch 2 and no DataLoader workers: on a CPU the batch's activations and each worker's copy of
  torch and the data are what cost memory, and two scans a step is as fast per scan;
- best weights by validation mIoU when the dataset has the validation split, else the last
  epoch's (a few scans' training mIoU says nothing about the held-out sensor).

:func:`finetune_config` applies the recipe to a config, keeping every setting the caller named in
``given`` (the CLI's options given on the command line, whatever their value: ``--lr 1e-3`` stays
1e-3 though it is ``TrainConfig``'s default); :func:`finetune` trains such a config and makes
``best.safetensors`` the last weights when there was no validation.
"""

from __future__ import annotations

import math
import shutil
from collections.abc import Callable
from dataclasses import dataclass, replace
from typing import Any

from harpnext.atomic import atomic_target
from harpnext.errors import InputError
from harpnext.presets import Preset, get_preset
from harpnext.train.loop import BEST, LAST, TrainConfig, TrainReporter, TrainResult, train


@dataclass(frozen=True)
class FinetuneRecipe:
    """The fine-tuning settings (see the module docstring for why each has its value)."""

    scans_seen: int = 144
    min_epochs: int = 3
    max_epochs: int = 40
    lr: float = 3e-4
    min_lr: float = 1e-5
    warmup_epochs: float = 1.0
    bn_momentum: float = 0.1
    bn_frozen: bool = False
    batch_size: int = 2
    workers: int = 0
    crop: float | None = None  # share of the preset's range-image width; None: whole scans
    #: augmentation settings over the preset's (none: the preset's augmentations as they are)
    augment: tuple[tuple[str, float], ...] = ()

    def epochs_for(self, scans: int) -> int:
        """Epochs for a training split of ``scans`` scans: ``scans_seen`` scans in all, within bounds."""
        return max(self.min_epochs, min(self.max_epochs, math.ceil(self.scans_seen / max(scans, 1))))

    def columns_for(self, preset: str | Preset) -> int | None:
        """The window's width in columns for ``preset``: ``crop`` of its width, rounded to a
        multiple of the network's total stride (at least one stride); None without a crop."""
        if self.crop is None:
            return None
        p = get_preset(preset)
        stride = math.prod(p.strides)
        return min(p.width, max(stride, round(p.width * self.crop / stride) * stride))

    def settings(self, scans: int, preset: str | Preset = "nuscenes") -> dict[str, Any]:
        """The ``TrainConfig`` fields the recipe sets for a split of ``scans`` scans of ``preset``."""
        return {
            "epochs": self.epochs_for(scans),
            "lr": self.lr,
            "min_lr": self.min_lr,
            "warmup_epochs": self.warmup_epochs,
            "bn_momentum": self.bn_momentum,
            "bn_frozen": self.bn_frozen,
            "batch_size": self.batch_size,
            "workers": self.workers,
            "crop": self.columns_for(preset),
            "augment": dict(self.augment),
            "no_augment": False,
        }


FINETUNE = FinetuneRecipe()


def describe(config: TrainConfig, scans: int) -> str:
    """One line: what a (fine-tuning) run of ``config`` does with its ``scans`` training scans."""
    width = get_preset(config.preset).width
    samples = f" (windows of {config.crop} of {width} columns)" if config.crop else ""
    return (
        f"fine-tuning {scans} scans{samples}: {config.epochs} epochs, lr {config.lr:g} (warm-up "
        f"{config.warmup_epochs:g} epochs, cosine to {config.min_lr:g}), BatchNorm {_bn(config)}, batch "
        f"{config.batch_size}, augmentation {_augmentation(config)}"
    )


def _augmentation(config: TrainConfig) -> str:
    if config.no_augment:
        return "off"
    changed = ", ".join(
        f"{k} {v:g}" if isinstance(v, float | int) else f"{k} {v}" for k, v in config.augment.items()
    )
    return f"on ({changed})" if changed else "on"


def _bn(config: TrainConfig) -> str:
    if config.bn_frozen:
        return "frozen (the start weights' statistics)"
    return f"momentum {config.bn_momentum if config.bn_momentum is not None else 'of the network'}"


def training_scans(config: TrainConfig) -> int:
    """How many scans the run trains on (the split's size, or ``max_scans`` when smaller)."""
    from harpnext.data import ScanDataset

    n = len(ScanDataset(config.dataset, config.train_split))
    return min(n, config.max_scans) if config.max_scans else n


def finetune_config(
    config: TrainConfig,
    given: frozenset[str],
    recipe: FinetuneRecipe = FINETUNE,
    scans: int | None = None,
) -> TrainConfig:
    """``config`` with the recipe's settings, except the ``TrainConfig`` fields named in ``given``.

    ``given``: the settings the caller chose (the CLI: the options on the command line), kept as they
    are even where equal to ``TrainConfig``'s default. Needs start weights (``init_weights``);
    ``scans`` (the training split's size) is read from the dataset when not given."""
    if not config.init_weights:
        raise InputError("fine-tuning starts from weights: give --init WEIGHTS")
    n = training_scans(config) if scans is None else scans
    if config.scans_per_epoch:
        n = config.scans_per_epoch
    kept = given | ({"bn_frozen"} if "bn_momentum" in given else set())  # a momentum given: stats move
    chosen = {k: v for k, v in recipe.settings(n, config.preset).items() if k not in kept}
    if "augment" in given:  # the caller's augmentation settings over the recipe's
        chosen["augment"] = dict(recipe.augment) | config.augment
    return replace(config, **chosen)


def _validated(result: TrainResult) -> bool:
    return any(r.get("val_miou") is not None for r in result.history)


def finetune(
    config: TrainConfig,
    *,
    resume: bool = False,
    reporter: TrainReporter | None = None,
    on_epoch: Callable[[dict[str, Any]], None] | None = None,
) -> TrainResult:
    """Train ``config`` (the recipe applied by :func:`finetune_config`); without validation,
    ``best.safetensors`` is the last epoch's weights."""
    result = train(config, resume=resume, on_epoch=on_epoch, reporter=reporter)
    if not _validated(result) and result.last_weights is not None:
        best = result.run / BEST
        with atomic_target(best) as tmp:
            shutil.copyfile(result.run / LAST, tmp)
        last = result.history[-1] if result.history else {}
        return replace(result, best_weights=best, best_miou=last.get("train_miou"))
    return result
