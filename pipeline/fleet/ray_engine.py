"""The Ray engine: one Ray actor per worker, the model loaded once per actor, logs handed out one at a time.

``--address auto`` joins a running cluster (``ray start --head`` on one machine, ``ray start
--address HEAD:6379`` on the others), ``ray://HOST:10001`` goes through Ray Client, no address
starts a fresh local Ray (or uses the one this process already started): see
:mod:`pipeline.fleet.ray_cluster`. Each actor asks Ray for ``--gpus-per-worker`` GPUs (fractions
share a GPU) and ``--cpus-per-worker`` CPUs (default: the CPUs a node offers per worker).

A log is only ever handed to an actor whose model is loaded (``ready``). An actor that dies (its
node lost, its process killed) gives its log back to the driver as a lost worker, which retries
it on any live actor; a replacement is asked for only where a node has room for it, and it joins
only once its model is loaded, so a replacement that never starts never holds a log. When no
actor is left and none can start, the run ends with an error (the logs not done are labelled by
the next run). Every actor reads and writes object stores itself: no log passes through the driver.
"""

from __future__ import annotations

import contextlib
import time
from typing import Any

from harpnext.errors import HarpnextError, InputError
from pipeline.fleet.job import WORKER_LOST, Outcome, Task, Worker
from pipeline.fleet.ray_cluster import alive_nodes, connect, cpus_per_actor, room
from pipeline.label import LabelOptions

RAY_HINT = 'install it with: pip install "harpnext[ray]"'
START_TIMEOUT_S = 300.0  # the longest the fleet waits for a first actor to load its model
JOIN_WAIT_S = 30.0  # once one actor is ready, how long the start waits for the others
ROOM_CHECK_S = 5.0  # how often a fleet short of actors looks for room for a replacement


def import_ray() -> Any:
    """``ray``, or a one-line error saying how to install it."""
    try:
        import ray
    except ImportError:
        raise InputError("--engine ray needs Ray, which is not installed", hint=RAY_HINT) from None
    return ray


class NoWorkersError(HarpnextError):
    """Every Ray actor was lost and no node has room for another: the fleet cannot go on."""


class _LabelActor:
    """Runs inside a Ray worker process: one model, many logs."""

    def __init__(self, template: LabelOptions, out_root: str, fmt: str, threads: int):
        import ray
        import torch

        from harpnext.inference.allocator import retain_freed_memory

        retain_freed_memory()
        torch.set_num_threads(max(threads, 1))
        self.error: str | None = None
        self.worker: Worker | None = None
        self.node = ray.get_runtime_context().get_node_id()
        try:
            self.worker = Worker(template, out_root, fmt)
            self.worker.node = self.node
        except HarpnextError as exc:
            self.error = str(exc)

    def ready(self) -> tuple[str | None, str]:
        """(None once the model is loaded, else the one-line reason it could not be; the node id)."""
        return self.error, self.node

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
        cpus_per_worker: float = 0.0,
        start_timeout_s: float = START_TIMEOUT_S,
    ):
        ray = self.ray = import_ray()
        self.started_ray = connect(ray, address)
        self.wanted, self.gpus = workers, gpus_per_worker
        self.cpus = cpus_per_worker or cpus_per_actor(alive_nodes(ray), workers, gpus_per_worker)
        self.actor_cls = self._actor_class(ray)
        self.actor_args = (_actor_template(template, gpus_per_worker), out_root, fmt, max(int(self.cpus), 1))
        self.idle: list[Any] = []  # ready actors without a log
        self.inflight: dict[Any, tuple[Task, Any]] = {}  # object ref -> (task, actor)
        self.starting: dict[Any, tuple[Any, float]] = {}  # ready() ref -> (actor, asked at)
        self.nodes: dict[Any, str] = {}  # ready actor -> its node id
        self.room_checked = 0.0
        try:
            self._start(start_timeout_s)
        except BaseException:
            self.close()
            raise

    def _actor_class(self, ray: Any) -> Any:
        from harpnext.inference.allocator import malloc_environment

        env = malloc_environment()  # at the actor's start: Ray's threads hold arenas before ours runs
        return ray.remote(
            num_cpus=self.cpus,
            num_gpus=self.gpus,
            max_restarts=0,
            **({"runtime_env": {"env_vars": env}} if env else {}),
        )(_LabelActor)

    def _start(self, timeout_s: float) -> None:
        """Ask for the actors that fit (at least one), then wait for the first to load its model."""
        fit = room(alive_nodes(self.ray), [], self.cpus, self.gpus)
        if fit == 0:
            raise NoWorkersError(self._no_room())
        for _ in range(min(self.wanted, fit)):
            self._ask()
        t0 = time.monotonic()
        while self.starting:
            waited = time.monotonic() - t0
            if waited > timeout_s or (self.idle and waited > JOIN_WAIT_S):
                break  # the others join when they are ready
            self._promote(self.ray.wait(list(self.starting), num_returns=len(self.starting), timeout=1.0)[0])
        if not self.idle:
            raise NoWorkersError(f"no Ray actor loaded its model within {timeout_s:.0f} s; {self._no_room()}")

    def _no_room(self) -> str:
        nodes = alive_nodes(self.ray)
        offer = (
            ", ".join(f"{r.get('CPU', 0):g} CPU/{r.get('GPU', 0):g} GPU" for r in nodes.values()) or "none"
        )
        return (
            f"no Ray node has room for a worker of {self.cpus:g} CPUs and {self.gpus:g} GPUs "
            f"(alive nodes offer: {offer}); lower --cpus-per-worker / --gpus-per-worker or add nodes"
        )

    def _ask(self) -> None:
        actor = self.actor_cls.remote(*self.actor_args)
        self.starting[actor.ready.remote()] = (actor, time.monotonic())

    def _promote(self, refs: list[Any]) -> None:
        """Actors whose ``ready`` answered: loaded ones join the idle, failed ones are dropped."""
        for ref in refs:
            actor, _ = self.starting.pop(ref)
            try:
                error, node = self.ray.get(ref)
            except self.ray.exceptions.RayError:  # died while starting (its node lost): gone
                _kill(self.ray, actor)
                continue
            if error:
                raise HarpnextError(error)  # the model cannot load: every actor would say the same
            self.nodes[actor] = node
            self.idle.append(actor)

    def capacity(self) -> int:
        """Logs that can run at once now: one per actor with its model loaded."""
        return len(self.idle) + len(self.inflight)

    def submit(self, task: Task) -> None:
        """Hand ``task`` to a ready actor (the driver submits only while :meth:`capacity` allows)."""
        actor = self.idle.pop()
        self.inflight[actor.label.remote(task)] = (task, actor)

    def wait(self, timeout: float) -> list[tuple[Task, Outcome]]:
        """The outcomes that ended within ``timeout``; starting actors that became ready join."""
        self._replace_if_room()
        refs = [*self.inflight, *self.starting]
        if not refs:
            if not self.idle:
                raise NoWorkersError(f"every Ray worker was lost; {self._no_room()}")
            time.sleep(timeout)  # nothing running: the driver waits for a retry's backoff
            return []
        ready, _ = self.ray.wait(refs, num_returns=1, timeout=timeout)
        self._promote([r for r in ready if r in self.starting])
        return [self._outcome(ref) for ref in ready if ref in self.inflight]

    def _outcome(self, ref: Any) -> tuple[Task, Outcome]:
        task, actor = self.inflight.pop(ref)
        try:
            out: Outcome = self.ray.get(ref)
        except self.ray.exceptions.RayError as exc:  # actor died, node lost, worker crashed
            reason = " ".join(str(exc).split())[:200]
            self.nodes.pop(actor, None)
            _kill(self.ray, actor)
            return task, Outcome(WORKER_LOST, error=f"worker lost: {type(exc).__name__}: {reason}")
        self.idle.append(actor)
        return task, out

    def _replace_if_room(self) -> None:
        """Short of actors: ask for one more where a node has room (looked at every ROOM_CHECK_S)."""
        have = len(self.idle) + len(self.inflight) + len(self.starting)
        now = time.monotonic()
        if have >= self.wanted or now - self.room_checked < ROOM_CHECK_S:
            return
        self.room_checked = now
        used = [*self.nodes.values()]
        free = room(alive_nodes(self.ray), used, self.cpus, self.gpus) - len(self.starting)
        for _ in range(min(max(free, 0), self.wanted - have)):
            self._ask()
        if not self.idle and not self.inflight and self.starting:
            oldest = min(at for _, at in self.starting.values())
            if now - oldest > START_TIMEOUT_S:
                raise NoWorkersError(f"every Ray worker was lost; {self._no_room()}")

    def close(self) -> None:
        """Kill every actor (ready, busy or starting); shut Ray down when this engine started it."""
        actors = [
            *self.idle,
            *(a for _, a in self.inflight.values()),
            *(a for a, _ in self.starting.values()),
        ]
        for actor in actors:
            _kill(self.ray, actor)
        self.idle, self.inflight, self.starting = [], {}, {}
        if self.started_ray:
            self.ray.shutdown()

    abort = close  # ray.kill does not wait for a log to finish


def _kill(ray: Any, actor: Any) -> None:
    with contextlib.suppress(Exception):  # already gone
        ray.kill(actor)


def _actor_template(template: LabelOptions, gpus_per_worker: float) -> LabelOptions:
    """The label options an actor runs with: ``auto`` resolved to what its Ray lease gives it."""
    import dataclasses

    device = template.device
    if device == "auto":  # an actor without a GPU lease must not grab one Ray did not give it
        device = "cuda" if gpus_per_worker > 0 else "cpu"
    return dataclasses.replace(template, device=device)
