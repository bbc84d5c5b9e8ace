"""The Ray engine's scheduling on a fake Ray: a log is only ever handed to an actor with its model loaded.

Two one-CPU nodes and a head with none; the actor on node b dies with a log in hand while the
cluster still lists b as alive. The engine may ask for a replacement (b seems to have room) but
that actor never starts: the lost log's retry must go to the live actor on a, at once.
"""

from __future__ import annotations

import itertools
import sys
import types

import pytest

from pipeline.fleet.job import DONE, WORKER_LOST, Outcome, Task
from pipeline.fleet.log_input import LogInput
from pipeline.label import LabelOptions


class _Ref:
    ids = itertools.count()

    def __init__(self, value=None, pending=False, error=None):
        self.id, self.value, self.pending, self.error = next(self.ids), value, pending, error

    def __hash__(self):
        return self.id


class _RayError(Exception):
    pass


class _FakeRay(types.SimpleNamespace):
    """Just what ``RayEngine`` calls; actors are placed on the nodes in ``placements`` in order."""

    def __init__(self):
        super().__init__(exceptions=types.SimpleNamespace(RayError=_RayError))
        self.alive = {"h": {"CPU": 0.0}, "a": {"CPU": 1.0}, "b": {"CPU": 1.0}}
        self.placements = iter(["a", "b"])
        self.actors, self.killed = [], []

    def is_initialized(self):
        return True

    def nodes(self):
        return [{"NodeID": n, "Alive": True, "Resources": r} for n, r in self.alive.items()]

    def remote(self, **_):
        ray = self

        class Actor:
            def __init__(self, *args):
                self.node = next(ray.placements, None)  # None: no room, it never starts
                self.dead = False
                self.ready = types.SimpleNamespace(
                    remote=lambda: _Ref((None, self.node), pending=self.node is None)
                )
                self.label = types.SimpleNamespace(remote=self._label)
                self.refs = []
                ray.actors.append(self)

            def _label(self, task):
                ref = _Ref(Outcome(DONE, node=self.node), pending=True)
                self.refs.append(ref)
                return ref

        return lambda cls: types.SimpleNamespace(remote=lambda *a: Actor(*a))

    def wait(self, refs, num_returns=1, timeout=None):
        done = [r for r in refs if not r.pending][: max(num_returns, 1)]
        return done, [r for r in refs if r not in done]

    def get(self, ref):
        if ref.error:
            raise ref.error
        return ref.value

    def kill(self, actor):
        self.killed.append(actor)

    def shutdown(self):
        pass


@pytest.fixture
def fake_ray(monkeypatch):
    ray = _FakeRay()
    monkeypatch.setitem(sys.modules, "ray", ray)
    monkeypatch.setattr("pipeline.fleet.ray_engine.ROOM_CHECK_S", 0.0)
    return ray


def _task(name):
    return Task(LogInput(f"/logs/{name}", name, 1, "i"))


def test_a_lost_log_goes_to_the_live_actor_not_a_pending_replacement(tmp_path, fake_ray):
    from pipeline.fleet.ray_engine import RayEngine

    template = LabelOptions(input=tmp_path, output=tmp_path, weights=tmp_path / "w")
    engine = RayEngine(template, str(tmp_path), "mcap", workers=2, start_timeout_s=5)
    assert engine.cpus == 1.0 and engine.capacity() == 2  # the CPUs a node offers per worker
    on_a, on_b = fake_ray.actors
    engine.submit(_task("x"))
    engine.submit(_task("y"))
    by_node = {a.node: a for a in (on_a, on_b)}
    by_node["b"].refs[0].error = _RayError("node b died")  # its log is lost; b still listed alive
    by_node["b"].refs[0].pending = False
    ((task, out),) = engine.wait(0.0)
    assert out.kind == WORKER_LOST and engine.capacity() == 1
    engine.wait(0.0)  # looks for room: b seems free, a replacement is asked for, it never starts
    assert len(fake_ray.actors) == 3 and fake_ray.actors[2].node is None
    assert engine.capacity() == 1  # the pending replacement takes no log
    by_node["a"].refs[0].pending = False  # a finishes its log and is free again
    assert [o.kind for _, o in engine.wait(0.0)] == [DONE]
    engine.submit(task)  # the retry: to the actor on a
    assert by_node["a"].refs[-1] is not by_node["a"].refs[0] and len(by_node["a"].refs) == 2
    engine.close()
    assert fake_ray.actors[2] in fake_ray.killed  # the pending replacement is not left behind
