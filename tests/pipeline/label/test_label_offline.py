"""``harpnext label --tta N --temporal K`` on a simulated MCAP log with /tf: lossless, recorded, fused."""

import json

import pytest
from mcap.reader import make_reader

from pipeline.label import LabelOptions, run_label
from pipeline.synth import Drive, write_drive_mcap
from tests.helpers.logs import make_weights
from tests.helpers.training import MICRO_PRESET


@pytest.fixture(scope="module")
def weights(tmp_path_factory):
    """A random MICRO network (8 x 32 image): the fusion's plumbing, not the demo network's quality."""
    return make_weights(tmp_path_factory.mktemp("w") / "micro.safetensors", MICRO_PRESET)


def _read(path):
    with open(path, "rb") as f:
        reader = make_reader(f)
        messages = [(c.topic, m.log_time, bytes(m.data)) for _, c, m in reader.iter_messages()]
        meta = {r.name: r.metadata for r in reader.iter_metadata()}
    return messages, meta


def test_tta_and_temporal_keep_every_message_and_record_their_settings(tmp_path, weights):
    log = tmp_path / "drive.mcap"
    write_drive_mcap(log, Drive(0, 6, "vlp16"))
    fused_out, plain_out = tmp_path / "fused.mcap", tmp_path / "plain.mcap"
    fp32 = {"precision": "fp32", "quiet": True, "weights": weights}
    run_label(LabelOptions(log, fused_out, tta=2, temporal=1, **fp32))
    run_label(LabelOptions(log, plain_out, **fp32))
    original, _ = _read(log)
    fused, meta = _read(fused_out)
    plain, plain_meta = _read(plain_out)
    assert set(original) <= set(fused) and set(original) <= set(plain)  # every input message, byte for byte
    record = meta["harpnext"]
    assert record["tta_views"] == "2" and record["temporal_neighbours"] == "1"
    assert json.loads(record["pose_source"]) == {"/lidar/points": "tf"}
    assert json.loads(record["temporal_offsets"]) == {"/lidar/points": [5]}
    assert "tta_views" not in plain_meta["harpnext"]
    labelled = [m for m in fused if m[0] == "/lidar/points/labelled"]
    assert len(labelled) == 6
    assert labelled != [m for m in plain if m[0] == "/lidar/points/labelled"]  # the fusion changed labels


def test_counts_out_of_range_are_one_line_errors(tmp_path, capsys):
    from pipeline.cli import main

    log = tmp_path / "drive.mcap"
    write_drive_mcap(log, Drive(0, 1, "vlp16"))
    for flag, value, message in (
        ("--tta", "9", "--tta takes 1 to 8"),
        ("--temporal", "9", "--temporal takes 1 to 8"),
    ):
        code = main(
            ["label", str(log), "-o", str(tmp_path / "out.mcap"), "--device", "cpu", "-q", flag, value]
        )
        err = capsys.readouterr().err.strip().splitlines()
        assert code != 0 and len(err) == 1 and message in err[0]
        assert not (tmp_path / "out.mcap").exists()


def test_parquet_output_records_the_settings(tmp_path, weights):
    import pyarrow.parquet as pq

    log = tmp_path / "drive.mcap"
    write_drive_mcap(log, Drive(0, 2, "vlp16"))
    out = tmp_path / "out.parquet"
    run_label(LabelOptions(log, out, precision="fp32", quiet=True, tta=2, temporal=1, weights=weights))
    meta = pq.read_metadata(out).metadata
    assert meta[b"harpnext.tta_views"] == b"2" and meta[b"harpnext.temporal_neighbours"] == b"1"
