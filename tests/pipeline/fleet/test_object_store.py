"""Fleets on an object store: a local S3 server (moto, 127.0.0.1, a free port) for listing, reading, writing.

Inputs are listed under an ``s3://`` prefix and streamed to the workers; outputs and the manifest
are written under another prefix; a failed upload leaves nothing at its key (no object, no
multipart upload left open).
"""

from __future__ import annotations

import gc
import io
import json
import os
import urllib.request

import pyarrow.parquet as pq
import pytest

from tests.helpers.fleet import check_output, output_name, write_fleet
from tests.helpers.logs import make_weights

moto_server = pytest.importorskip("moto.moto_server.threaded_moto_server", reason="moto[server] is absent")
s3fs = pytest.importorskip("s3fs", reason="the s3 extra is not installed")


@pytest.fixture
def s3(monkeypatch):
    import fsspec

    server = moto_server.ThreadedMotoServer(ip_address="127.0.0.1", port=0, verbose=False)
    server.start()
    host, port = server.get_host_and_port()
    endpoint = f"http://{host}:{port}"
    # moto keeps its buckets per process, not per server: start every test from an empty store
    urllib.request.urlopen(urllib.request.Request(f"{endpoint}/moto-api/reset", method="POST"), timeout=10)
    for key, value in {
        "AWS_ACCESS_KEY_ID": "testing",
        "AWS_SECRET_ACCESS_KEY": "testing",
        "AWS_DEFAULT_REGION": "us-east-1",
        "AWS_ENDPOINT_URL": endpoint,  # read by botocore in the spawned workers too
        "FSSPEC_S3_ENDPOINT_URL": endpoint,  # fsspec's own config, for processes that import it fresh
        "NO_PROXY": "127.0.0.1",
    }.items():
        monkeypatch.setenv(key, value)
    monkeypatch.setitem(fsspec.config.conf, "s3", {"endpoint_url": endpoint})
    s3fs.S3FileSystem.clear_instance_cache()
    fs = s3fs.S3FileSystem(endpoint_url=endpoint)
    fs.mkdir("drives")
    fs.mkdir("labels")
    yield fs
    s3fs.S3FileSystem.clear_instance_cache()
    server.stop()


def _upload_tree(fs, local, prefix):
    for p in sorted(local.rglob("*")):
        if p.is_file():
            fs.put_file(str(p), f"{prefix}/{p.relative_to(local).as_posix()}")


def test_fleet_from_and_to_s3(tmp_path, s3, monkeypatch):
    import socket
    import subprocess
    import sys
    import tempfile

    from pipeline.cli import main
    from pipeline.fleet.storage import run_temp_root

    (tmp_path / "tmp").mkdir()
    monkeypatch.setenv("TMPDIR", str(tmp_path / "tmp"))  # the workers' temporary folders, bags only
    monkeypatch.setattr(tempfile, "tempdir", None)
    dead = subprocess.Popen([sys.executable, "-c", "pass"])
    dead.wait()
    stale = run_temp_root("s3://labels/run1") / f"{socket.gethostname()}-{dead.pid}-killed01"
    (stale / "in").mkdir(parents=True)  # what a worker of this fleet killed mid-log left
    weights = make_weights(tmp_path / "random.safetensors")
    logs = write_fleet(tmp_path / "in")
    _upload_tree(s3, tmp_path / "in", "drives/fleet")
    args = ["fleet", "s3://drives/fleet/", "-o", "s3://labels/run1", "-w", str(weights)]
    args += ["--device", "cpu", "--workers", "1", "--cpus-per-worker", "1", "-q"]
    assert main(args) == 0
    assert list((tmp_path / "tmp").iterdir()) == []  # the run's parent swept and removed

    keys = sorted(k[len("labels/run1/") :] for k in s3.find("labels/run1"))
    assert keys == sorted(
        ["_harpnext/manifest.parquet", "_harpnext/report.json", *(output_name(r, "mcap") for r in logs)]
    )
    for rel, scans in logs.items():
        local = tmp_path / "check" / output_name(rel, "mcap")
        local.parent.mkdir(parents=True, exist_ok=True)
        s3.get_file(f"labels/run1/{output_name(rel, 'mcap')}", str(local))
        check_output(local, scans)
    manifest = pq.read_table(io.BytesIO(s3.cat_file("labels/run1/_harpnext/manifest.parquet"))).to_pylist()
    assert {r["rel"]: r["status"] for r in manifest} == dict.fromkeys(logs, "done")
    bag = next(r for r in manifest if r["rel"] == "day2/bag0")
    assert bag["input"] == "s3://drives/fleet/day2/bag0" and bag["identity"]  # ETags of its objects
    assert all(r["output"].startswith("s3://labels/run1/") for r in manifest)

    # resumable on the object store too: the same command finds everything done
    assert main(args) == 0
    report = json.loads(s3.cat_file("labels/run1/_harpnext/report.json"))
    assert report["run"]["labelled_this_run"] == 0 and report["totals"]["done"] == 3


def _pending_uploads(s3, bucket="labels"):
    return s3.call_s3("list_multipart_uploads", Bucket=bucket).get("Uploads", [])


def test_an_aborted_upload_leaves_no_object_and_no_parts(s3, monkeypatch):
    from pipeline import object_store
    from pipeline.object_store import ObjectWriter

    monkeypatch.setattr(object_store, "PART_SIZE", 5 * 1024 * 1024)  # S3's smallest part
    data = os.urandom(12 * 1024 * 1024)
    out = ObjectWriter("s3://labels/out/big.mcap")
    for at in range(0, len(data), 1 << 20):  # as a sink writes: a part goes up each time 5 MiB wait
        out.file.write(data[at : at + (1 << 20)])
    assert len(out.file.parts) == 2 and _pending_uploads(s3)  # type: ignore[attr-defined]
    s3.invalidate_cache()
    assert not s3.exists("labels/out/big.mcap")  # nothing visible while it is written
    out.abort()
    gc.collect()  # a dropped file object must not upload on collection
    s3.invalidate_cache()
    assert not s3.exists("labels/out/big.mcap") and _pending_uploads(s3) == []

    again = ObjectWriter("s3://labels/out/big.mcap")
    again.file.write(data)
    again.commit()
    assert s3.cat_file("labels/out/big.mcap") == data and _pending_uploads(s3) == []


def _remote_mcap_worker(tmp_path, s3, scans=3):
    """A worker writing to s3://labels/run3 and one remote MCAP log of small chunks."""
    from pipeline.fleet.discover import discover
    from pipeline.fleet.job import Worker
    from pipeline.label import LabelOptions
    from tests.helpers.fleet import POINTS
    from tests.helpers.logs import make_cloud, write_ros2_mcap

    weights = make_weights(tmp_path / "random.safetensors")
    (tmp_path / "in").mkdir()
    clouds = {"/points": [make_cloud("plain", POINTS, seed=i) for i in range(scans)]}
    write_ros2_mcap(tmp_path / "in" / "drive.mcap", clouds, chatter=6, chunk_size=4096)
    s3.put_file(str(tmp_path / "in" / "drive.mcap"), "drives/one/drive.mcap")
    (log,) = discover(["s3://drives/one/"], fmt="mcap")
    template = LabelOptions(input=tmp_path, output=tmp_path, weights=weights, device="cpu")
    return Worker(template, "s3://labels/run3", "mcap"), log


def _count_reads(monkeypatch, *, break_after: int | None = None):
    """Record each streamed read's size and each ranged fetch; optionally break the stream after N reads."""
    streamed: list[int] = []
    ranges: list[tuple[int, int]] = []
    real_read, real_fetch = s3fs.core.S3AsyncStreamedFile.read, s3fs.core.S3File._fetch_range

    async def read(self, length=-1):
        if break_after is not None and len(streamed) >= break_after:
            raise ConnectionResetError("connection reset by peer")
        out = await real_read(self, length)
        streamed.append(len(out))
        return out

    monkeypatch.setattr(s3fs.core.S3AsyncStreamedFile, "read", read)
    monkeypatch.setattr(
        s3fs.core.S3File, "_fetch_range", lambda self, a, b: ranges.append((a, b)) or real_fetch(self, a, b)
    )
    return streamed, ranges


def test_a_remote_mcap_is_read_in_one_streamed_get_and_streamed_out(tmp_path, s3, monkeypatch):
    import harpnext.atomic
    import pipeline.fleet.job as job
    from pipeline import object_store
    from pipeline.fleet.job import DONE, Task

    worker, log = _remote_mcap_worker(tmp_path, s3)
    monkeypatch.setattr(object_store, "STREAM_BUFFER", 4096)
    streamed, ranges = _count_reads(monkeypatch)
    gets = []
    real_open = s3fs.S3FileSystem.open_async

    async def open_async(self, path, mode="rb", **kwargs):
        gets.append(path)
        return await real_open(self, path, mode, **kwargs)

    monkeypatch.setattr(s3fs.S3FileSystem, "open_async", open_async)

    def no_local_copy(*args, **kwargs):
        raise AssertionError("a local copy was made")

    monkeypatch.setattr(job, "worker_temp_dir", no_local_copy)
    monkeypatch.setattr(job, "download", no_local_copy)
    monkeypatch.setattr(harpnext.atomic.AtomicFile, "__init__", no_local_copy)  # no local output file
    real_commit = object_store.ObjectWriter.commit
    seen_before_commit = []

    def commit(self):
        s3.invalidate_cache()
        seen_before_commit.append(s3.exists("labels/run3/drive.mcap"))
        real_commit(self)

    monkeypatch.setattr(object_store.ObjectWriter, "commit", commit)
    out = worker.label(Task(log))
    assert out.kind == DONE, out.error
    assert seen_before_commit == [False]  # the output appeared only when the job committed it
    assert gets == ["drives/one/drive.mcap"]  # one GET streams the log
    assert len(ranges) == 2 and all(end == log.size for _, end in ranges)  # the footer and summary only
    assert sum(streamed) == log.size and len(streamed) > 3 and max(streamed) <= 4096  # never whole
    local = tmp_path / "check.mcap"
    s3.get_file("labels/run3/drive.mcap", str(local))
    check_output(local, 3)
    assert _pending_uploads(s3) == []


def test_a_stream_broken_mid_log_goes_on_in_ranged_reads(tmp_path, s3, monkeypatch):
    from pipeline import object_store
    from pipeline.fleet.job import DONE, Task

    worker, log = _remote_mcap_worker(tmp_path, s3)
    monkeypatch.setattr(object_store, "STREAM_BUFFER", 4096)
    monkeypatch.setattr(object_store, "READ_BLOCK", 4096)
    streamed, ranges = _count_reads(monkeypatch, break_after=3)
    out = worker.label(Task(log))
    assert out.kind == DONE, out.error
    assert len(streamed) == 3 and sum(streamed) in {a for a, _ in ranges}  # resumed where it broke
    local = tmp_path / "check.mcap"
    s3.get_file("labels/run3/drive.mcap", str(local))
    check_output(local, 3)


def test_a_streamed_object_seeks_anywhere(s3, monkeypatch):
    from pipeline import object_store

    data = os.urandom(50_000)
    s3.pipe_file("drives/blob.bin", data)
    monkeypatch.setattr(object_store, "STREAM_BUFFER", 4096)
    streamed, ranges = _count_reads(monkeypatch)
    with object_store.open_read("s3://drives/blob.bin") as f:
        assert f.seek(0, io.SEEK_END) == len(data) and f.seek(0) == 0 and streamed == []  # no fetch
        assert f.read(10_000) == data[:10_000] and ranges == []
        assert f.seek(-20_000, io.SEEK_END) == 30_000 and f.read(100) == data[30_000:30_100]
        assert len(ranges) == 1  # read beside the stream, which stays where it was
        assert f.seek(10_000) == 10_000 and f.read() == data[10_000:]  # its last delivery, then on
        assert sum(streamed) == len(data) and len(ranges) == 1 and not f.raw.stream_lost
        assert f.seek(5) == 5 and f.read(10) == data[5:15] and len(ranges) == 2


def test_a_worker_whose_upload_fails_reports_a_transient_failure(tmp_path, s3, monkeypatch):
    from pipeline.fleet.discover import discover
    from pipeline.fleet.job import TRANSIENT, Task, Worker
    from pipeline.label import LabelOptions

    weights = make_weights(tmp_path / "random.safetensors")
    write_fleet(tmp_path / "in")
    log = next(x for x in discover([str(tmp_path / "in")], fmt="mcap") if x.rel == "old0.bag")
    template = LabelOptions(input=tmp_path, output=tmp_path, weights=weights, device="cpu")
    worker = Worker(template, "s3://labels/run2", "mcap")

    def broken(self, final=False):
        raise OSError("timed out")

    monkeypatch.setattr(s3fs.core.S3File, "_upload_chunk", broken)
    out = worker.label(Task(log))
    assert out.kind == TRANSIENT and "timed out" in out.error
    s3.invalidate_cache()
    assert not s3.exists("labels/run2/old0.mcap") and _pending_uploads(s3) == []


def test_listing_a_prefix_finds_every_input_kind(tmp_path, s3, monkeypatch):
    from pipeline.fleet import storage
    from pipeline.fleet.discover import discover_all, output_rel
    from tests.pipeline.fleet.test_discover import _every_kind

    monkeypatch.setattr(storage, "LIST_PAGE", 2)  # bags, pcaps and scan folders split over pages

    logs, outputs, skipped = _every_kind(tmp_path / "in")
    _upload_tree(s3, tmp_path / "in", "drives/tree")
    found = discover_all(["s3://drives/tree/"], fmt="mcap")
    assert sorted(x.rel for x in found.logs) == sorted(logs)
    assert sorted(output_rel(x.rel, "mcap") for x in found.logs) == sorted(outputs)
    pcap = next(x for x in found.logs if x.rel == "cap.pcap")
    assert pcap.sidecars == ("s3://drives/tree/cap.json",)  # fetched beside the pcap by the worker
    scans = next(x for x in found.logs if x.rel == "scans")
    assert sorted(u.rsplit("/", 2)[-2:][-1] for u in scans.files) == ["a.pcd", "b.ply"]
    assert {s.path.split("/tree/", 1)[1] for s in found.skipped} == skipped


def test_uploads_a_killed_writer_left_open_are_aborted(s3):
    from pipeline.fleet.storage import Store, abort_stale_uploads

    for key in ("labels/v1/a.mcap", "labels/v1/day1/b.mcap", "labels/other/c.mcap"):
        s3.call_s3("create_multipart_upload", Bucket="labels", Key=key.split("/", 1)[1])
    assert abort_stale_uploads(Store("s3://labels/v1/")) == 2  # only those under the output prefix
    left = s3.call_s3("list_multipart_uploads", Bucket="labels").get("Uploads", [])
    assert [u["Key"] for u in left] == ["other/c.mcap"]


class _CountedPages:
    """An s3fs filesystem that counts the ListObjectsV2 pages asked of it."""

    def __init__(self, fs):
        self.fs, self.pages = fs, 0

    def __getattr__(self, name):
        return getattr(self.fs, name)

    def call_s3(self, method, **kwargs):
        self.pages += method == "list_objects_v2"
        return self.fs.call_s3(method, **kwargs)


def _counted(monkeypatch, page):
    from pipeline.fleet import storage

    monkeypatch.setattr(storage, "LIST_PAGE", page)
    spy: list[_CountedPages] = []
    real = storage.filesystem

    def counted(uri):
        fs, path = real(uri)
        spy.append(_CountedPages(fs))
        return spy[-1], path

    monkeypatch.setattr(storage, "filesystem", counted)
    return spy


def test_an_s3_listing_is_streamed_page_by_page_in_key_order(s3, monkeypatch):
    from pipeline.fleet.storage import walk_remote

    keys = [
        f"many/{name}" for name in ("z.mcap", "a/b.mcap", "a.mcap", *(f"d{i:02d}.bin" for i in range(22)))
    ]
    for key in [*keys, "manyx/outside.mcap"]:  # a key beside the prefix, not under it
        s3.pipe_file(f"drives/{key}", b"x")
    spy = _counted(monkeypatch, page=7)
    listing = walk_remote("s3://drives/many/")
    first = next(listing)
    assert spy[0].pages == 1  # the first object came before the second page was asked for
    urls = [first[0], *(url for url, _ in listing)]
    assert urls == [f"s3://drives/{k}" for k in sorted(keys)] and spy[0].pages == 4  # 25 keys, 7 a page
    assert first[1]["size"] == 1 and first[1]["ETag"]


def test_a_remote_walk_decides_logs_while_the_listing_streams(s3, monkeypatch):
    from pipeline.fleet import remote_tree

    for i in range(30):
        s3.pipe_file(f"drives/flat/d{i:02d}.mcap", b"x")
        s3.pipe_file(f"drives/flat/d{i:02d}.txt", b"x")  # skipped: counted, not kept
    walk = remote_tree.RemoteWalk("s3://drives/flat/")
    held: list[tuple[int, int]] = []  # (logs found, objects waiting) as each object arrives
    real = remote_tree.walk_remote

    def watched(uri):
        for item in real(uri):
            held.append((len(walk.logs), len(walk._waiting)))
            yield item

    monkeypatch.setattr(remote_tree, "walk_remote", watched)
    spy = _counted(monkeypatch, page=10)
    walk.run()
    assert len(walk.logs) == 30 and walk.skipped_count == 30 and spy[0].pages == 6
    assert held[-1] == (30, 0)  # every log was found before the last object (d29.txt) arrived
    assert max(waiting for _, waiting in held) == 0  # at the prefix's level none waits for a later one
