"""The engines the driver can run tasks on (``local`` processes or ``ray`` actors), and how many workers.

An engine only runs tasks: ``submit`` hands one to a free worker (the driver never has more than
``capacity()`` in flight: the workers ready now), ``wait`` returns the outcomes that ended within a
timeout, ``close`` stops every worker once the run is over and ``abort`` kills them at once (an
interrupted run). Both are imported only when chosen: Ray is an optional extra.
"""

from __future__ import annotations

from typing import Protocol

from harpnext.errors import InputError
from pipeline.fleet.job import Outcome, Task
from pipeline.fleet.options import FleetOptions
from pipeline.label import LabelOptions


class Engine(Protocol):
    """What the driver needs of an engine (``LocalEngine``, ``RayEngine``)."""

    def capacity(self) -> int: ...

    def submit(self, task: Task) -> None: ...

    def wait(self, timeout: float) -> list[tuple[Task, Outcome]]: ...

    def close(self) -> None: ...

    def abort(self) -> None: ...


def worker_count(requested: int, device: str, todo: int) -> int:
    """``requested`` workers (0: one per CUDA device, else 1), no more than the logs to label, at least 1."""
    workers = requested
    if workers <= 0:
        from pipeline.fleet.local import default_workers

        workers = default_workers(device)
    return max(min(workers, todo), 1)


def make_engine(opts: FleetOptions, template: LabelOptions, workers: int) -> Engine:
    """The engine ``opts.engine`` names, its ``workers`` started (Ray: with their model loaded)."""
    if opts.engine == "ray":
        from pipeline.fleet.ray_engine import RayEngine

        return RayEngine(
            template,
            opts.output,
            opts.fmt,
            workers=workers,
            address=opts.address,
            gpus_per_worker=opts.gpus_per_worker,
            cpus_per_worker=opts.cpus_per_worker,
        )
    if opts.engine != "local":
        raise InputError(f"unknown engine {opts.engine!r}; choose local or ray")
    from pipeline.fleet.local import LocalEngine

    return LocalEngine(
        template, opts.output, opts.fmt, workers=workers, cpus_per_worker=int(opts.cpus_per_worker)
    )
