"""Learning-rate schedule of the paper: per-iteration linear warm-up, then cosine annealing.

The rate is a pure function of the optimiser step, so a resumed run (which restores the step)
continues on exactly the same curve.
"""

from __future__ import annotations

import math
from dataclasses import dataclass


@dataclass(frozen=True)
class WarmupCosine:
    """lr(step): 0 -> ``peak`` linearly over ``warmup_steps``, then cosine to ``final`` at ``total_steps``."""

    peak: float
    final: float
    warmup_steps: int
    total_steps: int

    def __call__(self, step: int) -> float:
        if self.warmup_steps > 0 and step < self.warmup_steps:
            return self.peak * (step + 1) / self.warmup_steps
        span = max(self.total_steps - 1 - self.warmup_steps, 1)
        t = min(max(step - self.warmup_steps, 0) / span, 1.0)
        return self.final + 0.5 * (self.peak - self.final) * (1.0 + math.cos(math.pi * t))

    @classmethod
    def for_epochs(
        cls, peak: float, final: float, warmup_epochs: float, epochs: int, steps_per_epoch: int
    ) -> WarmupCosine:
        """The schedule in epochs; warm-up is capped below the whole run."""
        total = max(epochs * steps_per_epoch, 1)
        warm = min(round(warmup_epochs * steps_per_epoch), max(total - 1, 0))
        return cls(peak, final, warm, total)
