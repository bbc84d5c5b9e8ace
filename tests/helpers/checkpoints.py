"""Checkpoints written the way the authors' trainer ``save_state`` writes them.

``{epoch, net, optim, scheduler, scaler, best_miou}``: the network under DataParallel (``module.``
prefixes), a real AdamW state after one step, a real LambdaLR state, a real GradScaler state and
``best_miou = 100 * np.nanmean(ious)``, a numpy.float64.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch


def write_save_state_checkpoint(net: dict[str, torch.Tensor], path: Path, *, epoch: int = 7) -> Path:
    """Write ``net`` (official keys) as the authors' save_state would, after one real training step."""
    params = {
        k: v.detach().clone().float().requires_grad_(True) for k, v in net.items() if v.is_floating_point()
    }
    optim = torch.optim.AdamW(params.values(), lr=1e-3, weight_decay=0.003)
    scheduler = torch.optim.lr_scheduler.LambdaLR(optim, lr_lambda=lambda e: (1 - e / 50) ** 0.9)
    scaler = torch.amp.GradScaler("cpu", init_scale=2.0**16)
    loss = sum((p.float() ** 2).mean() for p in list(params.values())[:4])
    scaler.scale(loss).backward()
    scaler.step(optim)
    scaler.update()
    scheduler.step()
    ious = np.array([0.5, np.nan, 0.7])
    torch.save(
        {
            "epoch": epoch,
            "net": {f"module.{k}": v for k, v in net.items()},
            "optim": optim.state_dict(),
            "scheduler": scheduler.state_dict(),
            "scaler": scaler.state_dict(),
            "best_miou": 100 * np.nanmean(ious),
            "best_epoch": np.int64(epoch),
        },
        path,
    )
    return path
