"""A real multi-node Ray cluster on this machine, for the fleet's cluster test and benchmark.

A head with no CPUs and worker nodes with ``--num-cpus`` each, every one its own raylet started
by ``ray start``, one after another: two raylets started at the same moment race for the same
socket names in the session folder. Each node's raylet pid is known, so a node can be killed
(its raylet and every process under it) as a lost machine would be. ``stop`` is ``ray stop
--force``, and every command has a timeout.
"""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

RAY = Path(sys.executable).with_name("ray")
START_TIMEOUT_S = 120.0
LOCAL = ("--node-ip-address", "127.0.0.1")  # every node on the loopback: nothing leaves this machine


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _pids_named(name: str) -> set[int]:
    found = set()
    for entry in Path("/proc").iterdir():
        if entry.name.isdigit():
            try:
                if (entry / "comm").read_text().strip() == name:
                    found.add(int(entry.name))
            except OSError:
                continue
    return found


def descendants(pid: int) -> list[int]:
    """Every process under ``pid`` (by parent pid), children first."""
    parents: dict[int, int] = {}
    for entry in Path("/proc").iterdir():
        if entry.name.isdigit():
            try:
                parents[int(entry.name)] = int((entry / "stat").read_text().rsplit(")", 1)[1].split()[1])
            except (OSError, IndexError, ValueError):
                continue
    out, todo = [], [pid]
    while todo:
        kids = [p for p, pp in parents.items() if pp == todo[0]]
        todo = todo[1:] + kids
        out += kids
    return out


def alive(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except (OSError, IndexError):
        return False
    return state != "Z"


class LocalCluster:
    """``ray start --head --num-cpus 0`` and worker nodes, each node's raylet pid recorded."""

    def __init__(self) -> None:
        self.port = free_port()
        self.address = f"127.0.0.1:{self.port}"
        self.raylets: list[int] = []  # the worker nodes' raylets, in start order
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
        self._wait_raylet(before)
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
        for pid in victims:
            try:
                os.kill(pid, signal.SIGKILL)
            except ProcessLookupError:
                continue
        return victims

    def stop(self) -> None:
        subprocess.run([str(RAY), "stop", "--force"], env=self.env, capture_output=True, timeout=120)
