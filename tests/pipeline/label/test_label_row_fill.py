"""``harpnext label --row-fill`` on a simulated VLP-16 log (16 beams on the nuScenes weights' 32
rows): every message kept, no virtual point written, the setting recorded, the labels changed."""

import pyarrow.parquet as pq
import pytest
from mcap.reader import make_reader

from pipeline.label import LabelOptions, run_label
from pipeline.synth import Drive, write_drive_mcap
from tests.helpers.synth import cloud_array, read_log


@pytest.fixture(scope="module")
def log(tmp_path_factory):
    path = tmp_path_factory.mktemp("vlp16") / "drive.mcap"
    write_drive_mcap(path, Drive(0, 2, "vlp16"))
    return path


def _labelled(path):
    return {t: cloud_array(m) for topic, _, t, m in read_log(path) if topic == "/lidar/points/labelled"}


def _record(path):
    with open(path, "rb") as f:
        return {r.name: r.metadata for r in make_reader(f).iter_metadata()}["harpnext"]


def test_row_fill_changes_a_sparse_sensors_labels_and_writes_only_its_points(tmp_path, log):
    outs = {m: tmp_path / f"{m}.mcap" for m in ("auto", "off")}
    for mode, out in outs.items():
        run_label(LabelOptions(log, out, precision="fp32", quiet=True, row_fill=mode))
    inputs = {t: cloud_array(m) for topic, _, t, m in read_log(log) if topic == "/lidar/points"}
    filled, plain = _labelled(outs["auto"]), _labelled(outs["off"])
    assert filled.keys() == plain.keys() == inputs.keys()
    changed = 0
    for t, cloud in inputs.items():
        assert len(filled[t]) == len(plain[t]) == len(cloud)  # no virtual point written
        assert (filled[t]["x"] == cloud["x"]).all()
        changed += int((filled[t]["label"] != plain[t]["label"]).sum())
    assert changed > 0.01 * sum(len(c) for c in inputs.values())
    with open(log, "rb") as f:
        original = {(c.topic, m.log_time, bytes(m.data)) for _, c, m in make_reader(f).iter_messages()}
    with open(outs["auto"], "rb") as f:
        assert original <= {
            (c.topic, m.log_time, bytes(m.data)) for _, c, m in make_reader(f).iter_messages()
        }
    assert _record(outs["auto"])["row_fill"] == "auto" and _record(outs["off"])["row_fill"] == "off"


def test_parquet_output_records_the_row_fill(tmp_path, log):
    out = tmp_path / "out.parquet"
    run_label(LabelOptions(log, out, precision="fp32", quiet=True, row_fill="off"))
    assert pq.read_metadata(out).metadata[b"harpnext.row_fill"] == b"off"


def test_an_unknown_row_fill_is_a_usage_error_and_writes_nothing(tmp_path, log, capsys):
    from pipeline.cli import main

    out = tmp_path / "out.mcap"
    code = main(["label", str(log), "-o", str(out), "--device", "cpu", "-q", "--row-fill", "always"])
    err = capsys.readouterr().err
    assert code == 2 and "--row-fill" in err and "auto, on, off" in err
    assert not out.exists()
