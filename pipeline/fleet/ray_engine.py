"""The Ray engine: one Ray actor per worker, the model loaded once per actor, logs handed out one at a time.

``--address auto`` joins a running cluster (``ray start --head`` on one machine, ``ray start
--address HEAD:6379`` on the others), ``ray://HOST:10001`` goes through Ray Client, no address
starts a local Ray (or uses the one this process already started). Each actor asks Ray for
``--gpus-per-worker`` GPUs (fractions share a GPU) and ``--cpus-per-worker`` CPUs. The driver keeps
one log in flight per actor; an actor that dies (its node lost, its process killed) is replaced
and its log goes back to the driver as a lost worker, which retries it. Every actor reads and
writes object stores itself, so inputs and outputs never pass through the driver.
"""

from __future__ import annotations

import contextlib
from typing import Any

from harpnext.errors import HarpnextError, InputError
from pipeline.fleet.job import TRANSIENT, Outcome, Task, Worker
from pipeline.label import LabelOptions

RAY_HINT = 'install it with: pip install "harpnext[ray]"'


def import_ray() -> Any:
    """``ray``, or a one-line error saying how to install it."""
    try:
        import ray
    except ImportError:
        raise InputError("--engine ray needs Ray, which is not installed", hint=RAY_HINT) from None
    return ray


class _LabelActor:
    """Runs inside a Ray worker process: one model, many logs."""

    def __init__(self, template: LabelOptions, out_root: str, fmt: str, threads: int):
        import torch

        from harpnext.inference.allocator import retain_freed_memory

        retain_freed_memory()
        torch.set_num_threads(max(threads, 1))
        self.error: str | None = None
        self.worker: Worker | None = None
        try:
            self.worker = Worker(template, out_root, fmt)
        except HarpnextError as exc:
            self.error = str(exc)

    def ready(self) -> str | None:
        """None once the model is loaded, else the one-line reason it could not be."""
        return self.error

    def label(self, task: Task) -> Outcome:
        assert self.worker is not None
        return self.worker.label(task)


class RayEngine:
    """``workers`` actors on a Ray cluster; ``submit`` / ``wait`` as the driver uses."""

    name = "ray"

    def __init__(
        self,
        template: LabelOptions,
        out_root: str,
        fmt: str,
        *,
        workers: int,
        address: str | None = None,
        gpus_per_worker: float = 0.0,
        cpus_per_worker: float = 1.0,
    ):
        ray = self.ray = import_ray()
        self.started_ray = False
        if not ray.is_initialized():
            ray.init(
                address=address or None,
                include_dashboard=False,
                log_to_driver=False,
                configure_logging=False,
            )
            self.started_ray = True
        self.template, self.out_root, self.fmt = template, out_root, fmt
        self.slots = workers
        device = template.device
        if gpus_per_worker > 0 and device == "auto":
            device = "cuda"
        elif gpus_per_worker == 0 and device == "auto":
            device = "cpu"  # an actor without a GPU lease must not grab one Ray did not give it
        self.actor_template = _replace(template, device=device)
        from harpnext.inference.allocator import malloc_environment

        env = malloc_environment()  # at the actor's start: Ray's threads hold arenas before ours runs
        self.actor_cls = ray.remote(
            num_cpus=cpus_per_worker,
            num_gpus=gpus_per_worker,
            max_restarts=0,
            **({"runtime_env": {"env_vars": env}} if env else {}),
        )(_LabelActor)
        self.threads = max(int(cpus_per_worker), 1)
        self.idle: list[Any] = []
        self.inflight: dict[Any, tuple[Task, Any]] = {}  # object ref -> (task, actor)
        actors = [self._new_actor() for _ in range(workers)]
        errors = ray.get([a.ready.remote() for a in actors])
        for err in errors:
            if err:
                self.close()
                raise HarpnextError(err)
        self.idle = actors

    def _new_actor(self) -> Any:
        return self.actor_cls.remote(self.actor_template, self.out_root, self.fmt, self.threads)

    def submit(self, task: Task) -> None:
        actor = self.idle.pop() if self.idle else self._new_actor()
        self.inflight[actor.label.remote(task)] = (task, actor)

    def wait(self, timeout: float) -> list[tuple[Task, Outcome]]:
        ray = self.ray
        if not self.inflight:
            return []
        ready, _ = ray.wait(list(self.inflight), num_returns=1, timeout=timeout)
        out = []
        for ref in ready:
            task, actor = self.inflight.pop(ref)
            try:
                out.append((task, ray.get(ref)))
                self.idle.append(actor)
            except ray.exceptions.RayError as exc:  # actor died, node lost, worker crashed
                reason = " ".join(str(exc).split())[:200]
                out.append((task, Outcome(TRANSIENT, error=f"worker lost: {type(exc).__name__}: {reason}")))
                with contextlib.suppress(Exception):  # it is already gone
                    ray.kill(actor)
                self.idle.append(self._new_actor())  # the replacement
        return out

    def close(self) -> None:
        ray = self.ray
        for actor in self.idle + [a for _, a in self.inflight.values()]:
            with contextlib.suppress(Exception):  # already gone
                ray.kill(actor)
        self.idle, self.inflight = [], {}
        if self.started_ray:
            ray.shutdown()


def _replace(opts: LabelOptions, **changes: Any) -> LabelOptions:
    import dataclasses

    return dataclasses.replace(opts, **changes)
