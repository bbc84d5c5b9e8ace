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


def test_fleet_from_and_to_s3(tmp_path, s3):
    from pipeline.cli import main

    weights = make_weights(tmp_path / "random.safetensors")
    logs = write_fleet(tmp_path / "in")
    _upload_tree(s3, tmp_path / "in", "drives/fleet")
    args = ["fleet", "s3://drives/fleet/", "-o", "s3://labels/run1", "-w", str(weights)]
    args += ["--device", "cpu", "--workers", "1", "--cpus-per-worker", "1", "-q"]
    assert main(args) == 0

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


def test_failed_upload_leaves_nothing_behind(tmp_path, s3, monkeypatch):
    from pipeline.fleet.storage import upload_file

    big = tmp_path / "big.mcap"
    big.write_bytes(os.urandom(20 * 1024 * 1024))  # > one part: a multipart upload is started
    calls = {"n": 0}
    real = s3fs.core.S3File._upload_chunk

    def flaky(self, final=False):
        calls["n"] += 1
        if calls["n"] >= 2:
            raise OSError("connection reset by peer")
        return real(self, final)

    monkeypatch.setattr(s3fs.core.S3File, "_upload_chunk", flaky)
    with pytest.raises(OSError, match="connection reset"):
        upload_file(s3, big, "labels/out/big.mcap")
    gc.collect()
    assert calls["n"] >= 2  # the first part did go up
    s3.invalidate_cache()
    assert not s3.exists("labels/out/big.mcap")
    assert s3.call_s3("list_multipart_uploads", Bucket="labels").get("Uploads", []) == []

    # and the whole file goes up once the network is back
    monkeypatch.setattr(s3fs.core.S3File, "_upload_chunk", real)
    upload_file(s3, big, "labels/out/big.mcap")
    assert s3.cat_file("labels/out/big.mcap") == big.read_bytes()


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
    assert not s3.exists("labels/run2/old0.mcap")


def test_listing_a_prefix_finds_every_input_kind(tmp_path, s3):
    from pipeline.fleet.discover import discover_all, output_rel
    from tests.pipeline.fleet.test_discover import _every_kind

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
