"""The manifest: records written whole, compacted to Parquet, newer records winning, resume keys."""

from __future__ import annotations

import json
from pathlib import Path

import pyarrow.parquet as pq

from pipeline.fleet.discover import LogInput
from pipeline.fleet.manifest import MANIFEST, RECORDS, Manifest, Record, record_key, settings_hash
from pipeline.fleet.run import output_settings
from pipeline.fleet.storage import Store
from pipeline.label import LabelOptions


def _rec(rel, status, t, **kw):
    return Record(
        input=f"/logs/{rel}", rel=rel, size=10, identity="mtime_ns=1", weights_sha256="w",
        settings_hash="s", status=status, finished_at=t, **kw,
    )  # fmt: skip


def test_records_compaction_and_newer_records_win(tmp_path):
    store = Store(tmp_path)
    m = Manifest(store)
    m.write(_rec("a.mcap", "done", 1.0, scans=3, class_counts=[1, 2], review=[[0.5, "/p", 7]]))
    m.write(_rec("b.bag", "quarantined", 1.0, error="truncated"))
    assert sorted(store.list(RECORDS)) == sorted([record_key("a.mcap"), record_key("b.bag")])
    m.compact()
    assert store.list(RECORDS) == [] and (tmp_path / MANIFEST).is_file()
    rows = {r["rel"]: r for r in pq.read_table(tmp_path / MANIFEST).to_pylist()}
    assert rows["a.mcap"]["scans"] == 3 and rows["b.bag"]["error"] == "truncated"

    # a later run retried b and was killed before compacting: its record wins over the Parquet row
    m2 = Manifest(store)
    m2.write(_rec("b.bag", "done", 2.0, scans=1))
    (tmp_path / RECORDS / ".x.json.tmp-1-abc").write_text("{half")  # a killed writer's temp: ignored
    loaded = Manifest(store).load()
    assert loaded["b.bag"].status == "done" and loaded["a.mcap"].review == [[0.5, "/p", 7]]
    assert json.loads((tmp_path / record_key("b.bag")).read_text())["finished_at"] == 2.0


def test_resume_key():
    log = LogInput("/logs/a.mcap", "a.mcap", 10, "mtime_ns=1")
    rec = _rec("a.mcap", "done", 1.0)
    assert rec.matches(log, "w", "s")
    assert not rec.matches(LogInput("/logs/a.mcap", "a.mcap", 10, "mtime_ns=2"), "w", "s")  # changed log
    assert not rec.matches(log, "other weights", "s") and not rec.matches(log, "w", "other settings")
    base = LabelOptions(input=None, output=None)
    same = LabelOptions(input=None, output=None, device="cuda", batch_size=16)  # no effect on bytes
    other = LabelOptions(input=None, output=None, compression="lz4")
    h = settings_hash(output_settings(base, "mcap"))
    assert h == settings_hash(output_settings(same, "mcap"))
    assert h != settings_hash(output_settings(other, "mcap"))
    assert h != settings_hash(output_settings(base, "parquet"))
    leveled = LabelOptions(input=None, output=None, compression_level=5)
    assert h != settings_hash(output_settings(leveled, "mcap"))
    assert "compression_level" not in output_settings(base, "mcap")  # fleets from before it still resume


def test_resume_key_names_the_decoder_and_offline_settings_only_when_set():
    base = settings_hash(output_settings(LabelOptions(input=None, output=None), "mcap"))
    for changed in (
        {"tta": 4},
        {"temporal": 2},
        {"sensor_model": "VLP16"},
        {"calibration": Path("VLS128.yaml")},
        {"row_fill": "off"},
    ):
        key = output_settings(LabelOptions(input=None, output=None, **changed), "mcap")
        assert settings_hash(key) != base, changed
    plain = output_settings(LabelOptions(input=None, output=None), "mcap")
    assert not {"tta", "temporal", "sensor_model", "calibration", "row_fill"} & set(
        plain
    )  # older fleets resume


def test_manifest_streams_in_rel_order_and_compaction_feeds_the_report(tmp_path):
    from pipeline.fleet.manifest import BATCH, Standing
    from pipeline.fleet.report import ReportBuilder
    from pipeline.fleet.resume import ResumeKey, ResumeRules, plan

    store = Store(tmp_path)
    m = Manifest(store)
    n = BATCH + 5  # more than one Parquet batch
    for i in range(n):
        m.write(_rec(f"r{i:05d}.mcap", "done", 1.0, scans=2, class_counts=[1] * 256))
    m.compact()
    m.write(_rec("r00003.mcap", "failed", 2.0, error="OSError: gone"))  # a later run's, not yet compacted
    m.write(_rec("new.bag", "done", 2.0, scans=1))
    index = Manifest(store).index()
    assert len(index) == n + 1 and isinstance(index["r00003.mcap"], Standing)
    assert index["r00003.mcap"].status == "failed" and index["r00004.mcap"].status == "done"

    rows: list[dict] = []
    report = ReportBuilder(("a",), 0, rows.append, rels={"r00003.mcap", "r00004.mcap", "new.bag"})
    Manifest(store).compact(report.add)
    assert [r["input"] for r in rows] == ["/logs/new.bag", "/logs/r00003.mcap", "/logs/r00004.mcap"]
    assert (report.inputs, report.scans, [r.rel for r in report.not_done]) == (3, 3, ["r00003.mcap"])
    assert store.list(RECORDS) == [] and pq.read_metadata(tmp_path / MANIFEST).num_rows == n + 1

    logs = [LogInput(f"/logs/r{i:05d}.mcap", f"r{i:05d}.mcap", 10, "mtime_ns=1") for i in (3, 4, 5)]
    (tmp_path / "r00004.mcap").touch()  # r00005's output is missing: labelled again
    work = plan(logs, Manifest(store).index(), ResumeRules(ResumeKey("w", "s"), "mcap"), store)
    assert work.kept == {"failed": 1, "done": 1} and [x.rel for x in work.todo] == ["r00005.mcap"]
