"""The driver's steps on their own: the queue's order, the retry policy, the ledger, the report."""

from __future__ import annotations

import time

from pipeline.fleet.discover import LogInput
from pipeline.fleet.job import BAD_INPUT, DONE, INTERNAL, TRANSIENT, Outcome, Task
from pipeline.fleet.ledger import Ledger
from pipeline.fleet.manifest import Manifest, Record
from pipeline.fleet.policy import MAX_BACKOFF_S, RETRY, backoff, next_step
from pipeline.fleet.progress import FleetProgress
from pipeline.fleet.report import build_report
from pipeline.fleet.resume import ResumeKey
from pipeline.fleet.schedule import POLL_S, TaskQueue
from pipeline.fleet.storage import Store


def _log(rel: str, size: int) -> LogInput:
    return LogInput(f"/logs/{rel}", rel, size, "mtime_ns=1")


def test_queue_hands_out_largest_first_and_retries_when_due():
    queue = TaskQueue([_log("small", 1), _log("big", 9), _log("mid", 5), _log("mid2", 5)])
    assert [queue.pop().log.rel for _ in range(4)] == ["big", "mid", "mid2", "small"]
    assert not queue and queue.wait_timeout() == POLL_S
    now = time.monotonic()
    queue.retry_later(Task(_log("again", 3), 2), now + 60)
    assert queue and not queue.ready and 0.01 <= queue.wait_timeout() <= POLL_S
    queue.release_due(now)
    assert not queue.ready  # not due yet
    queue.release_due(now + 60)
    task = queue.pop()
    assert task.log.rel == "again" and task.attempt == 2 and not queue


def test_policy_ends_or_retries_by_kind_and_attempt():
    assert next_step(Outcome(DONE), 1, 3) == "done"
    assert next_step(Outcome(BAD_INPUT), 1, 3) == "quarantined"
    assert next_step(Outcome(TRANSIENT), 3, 3) == RETRY
    assert next_step(Outcome(TRANSIENT), 4, 3) == "failed"  # the retries are spent
    assert next_step(Outcome(INTERNAL), 1, 3) == "failed"
    assert [backoff(1.0, a) for a in (1, 2, 3)] == [1.0, 2.0, 4.0]
    assert backoff(1.0, 10) == MAX_BACKOFF_S


def test_ledger_writes_each_ended_input_and_counts_it(tmp_path):
    seen: list[str] = []
    manifest = Manifest(Store(tmp_path))
    progress = FleetProgress(total=2)
    ledger = Ledger(manifest, ResumeKey("w", "s"), progress, lambda p: seen.append(p.last))
    ledger.end(Task(_log("a.mcap", 4)), Outcome(DONE, scans=3, output="out/a.mcap"), "done")
    ledger.retrying(_log("b.bag", 2), 2.0, "OSError: gone")
    ledger.end(Task(_log("b.bag", 2), 2), Outcome(BAD_INPUT, error="truncated"), "quarantined")
    assert seen == ["done a.mcap", "retrying b.bag in 2.0 s: OSError: gone", "quarantined b.bag: truncated"]
    assert (progress.done, progress.scans, progress.quarantined, progress.retried) == (1, 3, 1, 1)
    loaded = Manifest(Store(tmp_path)).load()
    assert loaded["a.mcap"].output == "out/a.mcap" and loaded["a.mcap"].weights_sha256 == "w"
    assert loaded["b.bag"].attempts == 2 and loaded["b.bag"].error == "truncated"
    assert not hasattr(ledger, "records")  # the records are in the manifest only: none held per input


def _rec(rel: str, status: str, **kw) -> Record:
    return Record(
        input=f"/logs/{rel}", rel=rel, size=1, identity="i", weights_sha256="w", settings_hash="s",
        status=status, **kw,
    )  # fmt: skip


def test_report_sections():
    counts = [0] * 256
    counts[0], counts[1], counts[255] = 6, 2, 2
    records = [
        _rec("b", "done", scans=4, points=10, seconds=2.0, worker="w1", device="cpu",
             class_counts=counts, review=[[0.9, "/p", 5], [0.2, "/p", 7]]),
        _rec("a", "failed", error="boom"),
    ]  # fmt: skip
    report = build_report(records, class_names=("road", "car"), run={"engine": "local"}, review_scans=1)
    assert report["run"] == {"engine": "local"}
    assert report["totals"] == {
        "inputs": 2, "done": 1, "failed": 1, "scans": 4, "points": 10, "label_seconds": 2.0,
    }  # fmt: skip
    assert report["class_shares"] == {"road": 0.6, "car": 0.2, "ignored": 0.2}
    assert report["workers"] == [
        {"worker": "w1", "device": "cpu", "logs": 1, "scans": 4, "seconds": 2.0, "scans_per_s": 2.0}
    ]
    assert report["review_first"] == [{"log": "/logs/b", "topic": "/p", "log_time_ns": 7, "mean_score": 0.2}]
    assert [r["input"] for r in report["inputs"]] == ["/logs/a", "/logs/b"]
    assert report["inputs"][0]["error"] == "boom"


def test_a_log_that_keeps_killing_its_worker_is_quarantined():
    from pipeline.fleet.job import WORKER_LOST
    from pipeline.fleet.policy import final_error

    lost = Outcome(WORKER_LOST, error="worker lost: its process died")
    assert [next_step(lost, a, 3) for a in (1, 2, 3)] == [RETRY] * 3  # on any live worker
    assert next_step(lost, 4, 3) == "quarantined"  # not retried forever
    assert final_error(lost, 4).startswith("lost its worker on all 4 tries")
    assert final_error(Outcome(TRANSIENT, error="OSError: gone"), 4) == "OSError: gone"


def test_room_and_default_cpus_on_ray_nodes():
    from pipeline.fleet.ray_cluster import cpus_per_actor, fits, room

    head, one, big = {"CPU": 0.0}, {"CPU": 1.0}, {"CPU": 16.0, "GPU": 2.0}
    assert cpus_per_actor({"h": head, "a": one, "b": one}, 2, 0.0) == 1.0  # two one-CPU nodes
    assert cpus_per_actor({"n": big}, 4, 0.0) == 4.0  # a node's CPUs per worker
    assert cpus_per_actor({"n": {"CPU": 2.0}}, 3, 0.0) == 1.0  # at least one (Ray queues the rest)
    assert fits(big, 4.0, 1.0) == 2 and fits(head, 1.0, 0.0) == 0
    nodes = {"h": head, "a": one, "b": one}
    assert room(nodes, ["a"], 1.0, 0.0) == 1  # our actor holds a; b is free
    assert room(nodes, ["a", "b"], 1.0, 0.0) == 0  # a replacement would never start: none asked for
