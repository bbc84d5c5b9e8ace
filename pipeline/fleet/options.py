"""What ``harpnext fleet`` accepts beyond the label options: sources, output, engine, retries."""

from __future__ import annotations

from dataclasses import dataclass


@dataclass
class FleetOptions:
    """Everything ``harpnext fleet`` accepts beyond the label options (see ``pipeline/commands/fleet.py``)."""

    sources: list[str]
    output: str
    fmt: str = "mcap"
    engine: str = "local"
    workers: int = 0  # 0: one per CUDA device, else 1
    address: str | None = None
    gpus_per_worker: float = 0.0
    cpus_per_worker: float = 0.0
    retries: int = 3
    retry_failed: bool = False
    force: bool = False
    review_scans: int = 20
    backoff_s: float = 1.0
