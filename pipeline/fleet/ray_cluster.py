"""Reaching a Ray cluster for the fleet, and what room its nodes have for the fleet's actors.

No ``--address`` starts a fresh local Ray (``ray.init(address="local")``), whatever a cluster
started earlier on this machine left in ``/tmp/ray/ray_current_cluster`` or ``RAY_ADDRESS``
names. A named cluster (``auto``, ``HOST:PORT``, ``ray://HOST:PORT``) is reached with a TCP
connection first, so a cluster that is gone is a one-line error within :data:`CONNECT_TIMEOUT_S`,
not a silent wait inside ``ray.init``.
"""

from __future__ import annotations

import math
import socket
from collections.abc import Iterable, Mapping
from typing import Any

from harpnext.errors import InputError

CONNECT_TIMEOUT_S = 5.0
START_HINT = "start one with: ray start --head (or leave --address out for a local Ray)"


def connect(ray: Any, address: str | None) -> bool:
    """Initialise Ray for the fleet; True when this call started it (so the engine shuts it down)."""
    if ray.is_initialized():  # the caller's own Ray (a notebook, the tests): use it as it is
        return False
    if address:
        check_reachable(ray, address)
    try:
        ray.init(
            address=address or "local",
            include_dashboard=False,
            log_to_driver=False,
            configure_logging=False,
        )
    except ConnectionError as exc:
        raise InputError(f"cannot join the Ray cluster at {address}: {_line(exc)}", hint=START_HINT) from None
    return True


def check_reachable(ray: Any, address: str, timeout_s: float = CONNECT_TIMEOUT_S) -> None:
    """An ``InputError`` unless the cluster at ``address`` accepts a TCP connection within ``timeout_s``."""
    host_port = _host_port(ray, address)
    host, _, port = host_port.rpartition(":")
    try:
        with socket.create_connection((host or "127.0.0.1", int(port)), timeout=timeout_s):
            pass
    except (OSError, ValueError) as exc:
        raise InputError(
            f"cannot reach the Ray cluster at {host_port} (--address {address}): {_line(exc)}",
            hint=START_HINT,
        ) from None


def _host_port(ray: Any, address: str) -> str:
    """``HOST:PORT`` of the cluster ``address`` names (``auto``: the one ``ray start`` last recorded)."""
    if address.startswith("ray://"):
        return address[len("ray://") :].split("/", 1)[0]
    if address != "auto":
        return address
    from ray._private.services import canonicalize_bootstrap_address  # the resolution ray.init uses

    try:
        found = canonicalize_bootstrap_address(address)
    except (ConnectionError, ValueError) as exc:
        raise InputError(f"--address auto: {_line(exc)}", hint=START_HINT) from None
    if not found:
        raise InputError("--address auto: no running Ray cluster found on this machine", hint=START_HINT)
    return str(found)


def _line(exc: BaseException) -> str:
    return " ".join(str(exc).split())[:200] or type(exc).__name__


def alive_nodes(ray: Any) -> dict[str, dict[str, float]]:
    """Node id -> total resources of every node the cluster counts as alive."""
    return {n["NodeID"]: dict(n.get("Resources", {})) for n in ray.nodes() if n.get("Alive")}


def fits(resources: Mapping[str, float], cpus: float, gpus: float) -> int:
    """How many actors of ``cpus`` CPUs and ``gpus`` GPUs a node of ``resources`` holds."""
    counts = [math.floor(resources.get("CPU", 0.0) / cpus + 1e-9)] if cpus > 0 else []
    if gpus > 0:
        counts.append(math.floor(resources.get("GPU", 0.0) / gpus + 1e-9))
    return min(counts) if counts else 1_000_000


def room(nodes: Mapping[str, Mapping[str, float]], used: Iterable[str], cpus: float, gpus: float) -> int:
    """Actors that still fit on ``nodes`` besides ours (``used``: the node id of each of our actors)."""
    taken: dict[str, int] = {}
    for node in used:
        taken[node] = taken.get(node, 0) + 1
    return sum(max(fits(res, cpus, gpus) - taken.get(node, 0), 0) for node, res in nodes.items())


def cpus_per_actor(nodes: Mapping[str, Mapping[str, float]], workers: int, gpus: float) -> float:
    """The default ``--cpus-per-worker`` on Ray: the most whole CPUs each actor can have with all fitting.

    That is the CPUs a node offers per worker (a local Ray of 16 CPUs and 4 workers: 4 each; two
    one-CPU nodes and 2 workers: 1 each); at least 1 (Ray queues what does not fit).
    """
    most = max((int(res.get("CPU", 0.0)) for res in nodes.values()), default=1)
    for cpus in range(max(most, 1), 1, -1):
        if sum(fits(res, cpus, gpus) for res in nodes.values()) >= workers:
            return float(cpus)
    return 1.0
