"""``harpnext fleet`` with the local engine: mixed containers, 2 workers, quarantine, resume, --force."""

from __future__ import annotations

import hashlib
import json

import pyarrow.parquet as pq
import pytest

from pipeline.cli import main
from pipeline.sources.containers import MCAP_MAGIC
from tests.helpers.fleet import check_fleet, output_name, write_fleet
from tests.helpers.logs import make_cloud, make_weights, write_ros2_mcap
from tests.helpers.training import MICRO_PRESET


@pytest.fixture(scope="module")
def weights(tmp_path_factory):
    return make_weights(tmp_path_factory.mktemp("weights") / "random.safetensors", MICRO_PRESET)


def _fleet(weights, *args):
    return main(["fleet", *map(str, args), "-w", str(weights), "--device", "cpu", "--cpus-per-worker", "1"])


def _tree_sha(folder):
    return {
        p.relative_to(folder).as_posix(): hashlib.sha256(p.read_bytes()).hexdigest()
        for p in sorted(folder.rglob("*"))
        if p.is_file()
    }


def _stamps(out, logs):
    return {rel: (out / output_name(rel, "mcap")).stat().st_mtime_ns for rel in logs}


def test_two_workers_quarantine_then_resume(tmp_path, weights, capsys):
    src, out = tmp_path / "in", tmp_path / "out"
    logs = write_fleet(src)  # an MCAP file, a ROS 1 bag and a ROS 2 bag folder
    (src / "broken.mcap").write_bytes(MCAP_MAGIC + b"junk" * 10)
    before = _tree_sha(src)

    assert _fleet(weights, src, "-o", out, "--workers", 2) == 1
    err = capsys.readouterr().err
    assert "3 labelled" in err and "1 not done" in err
    assert f"quarantined: {src / 'broken.mcap'}:" in err and "truncated" in err
    check_fleet(out, logs)  # the rest are done, complete, each once; nothing for the broken log
    assert _tree_sha(src) == before  # inputs untouched

    manifest = pq.read_table(out / "_harpnext" / "manifest.parquet").to_pylist()
    status = {r["rel"]: r["status"] for r in manifest}
    assert status == {**dict.fromkeys(logs, "done"), "broken.mcap": "quarantined"}
    broken = next(r for r in manifest if r["rel"] == "broken.mcap")
    assert broken["attempts"] == 1 and "truncated" in broken["error"]
    for r in manifest:
        assert r["weights_sha256"] and r["settings_hash"] and r["identity"] and r["size"] > 0
        if r["status"] == "done":
            assert r["scans"] == 1 and r["points"] == 300 and r["device"] == "cpu" and r["worker"]
    assert not list((out / "_harpnext" / "records").glob("*.json"))  # compacted

    report = json.loads((out / "_harpnext" / "report.json").read_text())
    assert report["totals"]["done"] == 3 and report["totals"]["quarantined"] == 1
    assert report["totals"]["scans"] == 3 and report["run"]["workers"] == 2
    assert abs(sum(report["class_shares"].values()) - 1.0) < 1e-6
    assert len(report["review_first"]) == 3
    assert all(x["topic"] == "/points" and x["log_time_ns"] > 0 for x in report["review_first"])
    scores = [x["mean_score"] for x in report["review_first"]]
    assert scores == sorted(scores) and all(0 < s <= 1 for s in scores)
    assert sum(w["scans"] for w in report["workers"]) == 3

    # the same command again: nothing relabelled, the quarantined log is still reported (exit 1)
    stamps = _stamps(out, logs)
    assert _fleet(weights, src, "-o", out, "-q") == 1
    err = capsys.readouterr().err  # quiet: no summary, but the failure and why
    assert err.startswith("error: 1 of 4 logs not done; see ") and "labelled" not in err
    assert f"quarantined: {src / 'broken.mcap'}:" in err
    assert _stamps(out, logs) == stamps
    again = {r["rel"]: r for r in pq.read_table(out / "_harpnext" / "manifest.parquet").to_pylist()}
    assert again["broken.mcap"]["finished_at"] == broken["finished_at"]  # not even tried again

    # --retry-failed tries it once more (still bad); the done logs stay as they are
    assert _fleet(weights, src, "-o", out, "-q", "--retry-failed") == 1
    retried = {r["rel"]: r for r in pq.read_table(out / "_harpnext" / "manifest.parquet").to_pylist()}
    assert retried["broken.mcap"]["finished_at"] > broken["finished_at"]
    assert _stamps(out, logs) == stamps

    # the log is replaced by a good one: its identity changed, so it is labelled; exit 0
    write_ros2_mcap(src / "broken.mcap", {"/points": [make_cloud("plain", 300, seed=5)]})
    assert _fleet(weights, src, "-o", out, "-q") == 0
    check_fleet(out, {**logs, "broken.mcap": 1})
    assert _stamps(out, logs) == stamps

    # --force relabels what it is given, and only that
    assert _fleet(weights, src / "old0.bag", "-o", out, "-q", "--force") == 0
    after = _stamps(out, logs)
    assert after["old0.bag"] != stamps["old0.bag"]
    assert {k: v for k, v in after.items() if k != "old0.bag"} == {
        k: v for k, v in stamps.items() if k != "old0.bag"
    }
    check_fleet(out, {**logs, "broken.mcap": 1})


def test_ray_engine_without_ray_says_how_to_install(tmp_path, weights, capsys, monkeypatch):
    import sys

    monkeypatch.setitem(sys.modules, "ray", None)  # as if the extra were not installed
    write_fleet(tmp_path / "in")
    assert _fleet(weights, tmp_path / "in", "-o", tmp_path / "out", "--engine", "ray") == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and 'pip install "harpnext[ray]"' in err[0]
    assert not (tmp_path / "out").exists()


def test_usage_errors_exit_2(tmp_path, weights):
    write_fleet(tmp_path / "in")
    assert _fleet(weights, tmp_path / "in", "-o", tmp_path / "out", "--format", "csv") == 2
    assert _fleet(weights, tmp_path / "in", "-o", tmp_path / "out", "--engine", "spark") == 2


def test_bad_input_leaves_no_output_folder(tmp_path, weights, capsys):
    write_fleet(tmp_path / "in")
    garbage = tmp_path / "garbage.safetensors"
    garbage.write_bytes(b"not a weights file")
    cases = [
        (weights, tmp_path / "missing"),  # no such source
        (garbage, tmp_path / "in"),  # found before a worker loads it
    ]
    for i, (w, src) in enumerate(cases):
        out = tmp_path / f"out{i}"
        assert _fleet(w, src, "-o", out) == 1
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and err[0].startswith("error:"), err
        assert not out.exists()
