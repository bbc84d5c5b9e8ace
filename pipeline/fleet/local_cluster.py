"""A multi-node Ray cluster on one machine: for trying the fleet on a cluster without one.

A head with no CPUs and worker nodes with ``--num-cpus`` each, every one its own raylet started
by ``ray start``, one after another, each alive before the next starts: two raylets started at
the same moment on one machine race for the same socket names in the session folder, and the
second dies with "bind: Address already in use". Each worker node's raylet pid is recorded, so a
node can be killed (its raylet and every process under it) as a lost machine would be.
:meth:`LocalCluster.stop` stops this cluster's processes only (those of its session folder and
what runs under them), not other Ray instances on the machine as ``ray stop`` would. Every
``ray`` command has a timeout. Linux only (processes are found through ``/proc``).

The fleet's cluster test and ``benchmarks/fleet_cluster.py`` use it::

    cluster = LocalCluster().start(workers=2, cpus=1)
    try:
        ...  # RAY_ADDRESS=cluster.address harpnext fleet ... --engine ray --address auto
    finally:
        cluster.stop()
"""

from __future__ import annotations

import contextlib
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

RAY = Path(sys.executable).with_name("ray")
START_TIMEOUT_S = 120.0
LOCAL = ("--node-ip-address", "127.0.0.1")  # worker nodes on the loopback: nothing leaves this machine
PROC = Path("/proc")


def free_port() -> int:
    """A TCP port on 127.0.0.1 that nothing listens on (bound and released)."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _processes() -> dict[int, Path]:
    return {int(e.name): e for e in PROC.iterdir() if e.name.isdigit()}


def _pids_named(name: str) -> set[int]:
    found = set()
    for pid, entry in _processes().items():
        with contextlib.suppress(OSError):
            if (entry / "comm").read_text().strip() == name:
                found.add(pid)
    return found


def _cmdline(entry: Path) -> str:
    try:
        return (entry / "cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace") + " "
    except OSError:
        return ""


def descendants(pid: int) -> list[int]:
    """Every process under ``pid`` (by parent pid), children first."""
    parents: dict[int, int] = {}
    for child, entry in _processes().items():
        with contextlib.suppress(OSError, IndexError, ValueError):
            parents[child] = int((entry / "stat").read_text().rsplit(")", 1)[1].split()[1])
    out, todo = [], [pid]
    while todo:
        kids = [p for p, pp in parents.items() if pp == todo[0]]
        todo = todo[1:] + kids
        out += kids
    return out


def alive(pid: int) -> bool:
    """True while ``pid`` runs (a zombie is not alive)."""
    try:
        state = (PROC / str(pid) / "stat").read_text().rsplit(")", 1)[1].split()[0]
    except (OSError, IndexError):
        return False
    return state != "Z"


def _kill(pids: list[int]) -> None:
    for pid in pids:
        with contextlib.suppress(ProcessLookupError):
            os.kill(pid, signal.SIGKILL)


class LocalCluster:
    """``ray start --head --num-cpus 0`` and worker nodes, each worker node's raylet pid recorded."""

    def __init__(self) -> None:
        self.port = free_port()
        self.address = f"127.0.0.1:{self.port}"
        self.raylets: list[int] = []  # the worker nodes' raylets, in start order
        self.session = ""  # the cluster's session folder, once the head runs
        self.env = {**os.environ, "RAY_USAGE_STATS_ENABLED": "0"}
        self.env.pop("RAY_ADDRESS", None)

    def _ray(self, *args: str) -> None:
        proc = subprocess.run(
            [str(RAY), *args], env=self.env, capture_output=True, text=True, timeout=START_TIMEOUT_S
        )
        if proc.returncode != 0:
            raise RuntimeError(f"ray {' '.join(args)} failed: {proc.stderr.strip()[-500:]}")

    def start(self, workers: int, cpus: int = 1) -> LocalCluster:
        """The head, then ``workers`` nodes one after another, each alive before the next starts."""
        before = _pids_named("raylet")
        self._ray(
            "start", "--head", "--port", str(self.port), "--num-cpus", "0", "--include-dashboard", "false"
        )
        head = self._wait_raylet(before)
        self.session = _session_of(head)
        for _ in range(workers):
            before = _pids_named("raylet")
            self._ray("start", "--address", self.address, "--num-cpus", str(cpus), *LOCAL)
            self.raylets.append(self._wait_raylet(before))
        return self

    def _wait_raylet(self, before: set[int], settle_s: float = 1.0) -> int:
        """The raylet that appeared since ``before``, once it has stayed alive ``settle_s``."""
        t_end = time.monotonic() + START_TIMEOUT_S
        while time.monotonic() < t_end:
            new = _pids_named("raylet") - before
            if new:
                pid = min(new)
                time.sleep(settle_s)
                if alive(pid):
                    return pid
                raise RuntimeError("a raylet died just after it started")
            time.sleep(0.1)
        raise TimeoutError("no raylet started")

    def kill_node(self, index: int) -> list[int]:
        """SIGKILL worker node ``index``: its raylet and every process under it (its actors)."""
        raylet = self.raylets[index]
        victims = [raylet, *descendants(raylet)]
        _kill(victims)
        return victims

    def processes(self) -> list[int]:
        """This cluster's processes: those naming its session folder or port, and every one under them."""
        marks = [f"--gcs_server_port={self.port} ", f"--gcs-address=127.0.0.1:{self.port} "]
        marks += [f"{self.session}/", f"{self.session} "] if self.session else []
        roots = [pid for pid, e in _processes().items() if any(m in _cmdline(e) for m in marks)]
        roots = [pid for pid in roots if pid != os.getpid()]
        return list(dict.fromkeys(p for root in roots for p in (root, *descendants(root))))

    def stop(self) -> None:
        """SIGKILL this cluster's processes (``ray stop --force`` for this cluster only); forget it."""
        _kill(self.processes())
        address_file = Path("/tmp/ray/ray_current_cluster")  # what `ray start` left for `address="auto"`
        with contextlib.suppress(OSError):
            if address_file.read_text().strip().endswith(f":{self.port}"):
                address_file.unlink()


def _session_of(raylet: int) -> str:
    """The session folder a raylet's sockets are in (``/tmp/ray/session_...``), from its command line."""
    for arg in _cmdline(PROC / str(raylet)).split():
        if arg.startswith("--raylet_socket_name="):
            return str(Path(arg.split("=", 1)[1]).parent.parent)
    return ""
