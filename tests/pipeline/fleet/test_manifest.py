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
    ):
        key = output_settings(LabelOptions(input=None, output=None, **changed), "mcap")
        assert settings_hash(key) != base, changed
    plain = output_settings(LabelOptions(input=None, output=None), "mcap")
    assert not {"tta", "temporal", "sensor_model", "calibration"} & set(plain)  # older fleets resume
