"""`harpnext evaluate` on a simulated drive: the MCAP log (scored against its ground-truth topic) and
the same scans as a dataset give the same figures."""

import json

import pytest
import torch

from harpnext.inference.weights_file import save_weights
from harpnext.model.network import HARPNeXt
from pipeline.cli import main
from tests.helpers.training import MICRO_PRESET


@pytest.fixture(scope="module")
def drive(tmp_path_factory):
    torch.set_num_threads(2)
    root = tmp_path_factory.mktemp("eval")
    log, ds = root / "drive.mcap", root / "ds"
    assert (
        main(
            [
                "synth",
                "--scans",
                "2",
                "-o",
                str(log),
                "--dataset",
                str(ds),
                "--split",
                "val",
                "--seed",
                "5",
                "-q",
            ]
        )
        == 0
    )
    torch.manual_seed(0)
    # scoring is the same code for any network: the MICRO one (8 x 32 image, narrow) runs in milliseconds
    weights = save_weights(HARPNeXt(MICRO_PRESET).eval(), root / "w.safetensors", MICRO_PRESET)
    return log, ds, weights


def _json(capsys, args):
    capsys.readouterr()
    code = main(args)
    captured = capsys.readouterr()
    assert code == 0, captured.err
    return json.loads(captured.out)


def test_log_and_dataset_scores_agree(drive, capsys):
    log, ds, weights = drive
    from_log = _json(capsys, ["evaluate", str(log), "-w", str(weights), "--json", "-q", "--batch-size", "2"])
    from_ds = _json(capsys, ["evaluate", str(ds), "-w", str(weights), "--json", "-q", "--split", "val"])
    assert from_log["scans"] == from_ds["scans"] == 2
    assert from_log["topics"] == {"/lidar/points": 2} and from_log["unpaired_scans"] == 0
    assert from_log["points"] == from_ds["points"] > 10_000
    assert from_log["miou"] == pytest.approx(from_ds["miou"], abs=1e-9)
    for name, value in from_ds["iou"].items():
        assert (from_log["iou"][name] is None) == (value is None)
        assert value is None or from_log["iou"][name] == pytest.approx(value, abs=1e-9)
    assert set(from_log["iou"]) == {
        "barrier",
        "bicycle",
        "bus",
        "car",
        "construction_vehicle",
        "motorcycle",
        "pedestrian",
        "traffic_cone",
        "trailer",
        "truck",
        "driveable_surface",
        "other_flat",
        "sidewalk",
        "terrain",
        "manmade",
        "vegetation",
    }
    assert all(v is None or 0.0 <= v <= 1.0 for v in from_log["iou"].values())


def test_topic_option_and_errors(drive, tmp_path, capsys):
    log, ds, weights = drive
    one = _json(
        capsys,
        [
            "evaluate",
            str(log),
            "-w",
            str(weights),
            "--json",
            "-q",
            "--topic",
            "/lidar/points",
            "--max-scans",
            "1",
        ],
    )
    assert one["scans"] == 1
    assert main(["evaluate", str(log), "-w", str(weights), "--topic", "/imu/data"]) == 1
    err = capsys.readouterr().err
    assert "/imu/data" in err and "point cloud" in err
    assert main(["evaluate", str(ds), "-w", str(weights), "--split", "nope"]) == 1
    junk = tmp_path / "junk.mcap"
    junk.write_bytes(b"not a log at all")
    assert main(["evaluate", str(junk), "-w", str(weights)]) == 1
    err = capsys.readouterr().err
    assert "Traceback" not in err and err.count("error:") == 2


def test_labelled_log_scores_like_labelling_on_the_fly(drive, tmp_path, capsys):
    log, _, weights = drive
    labelled = tmp_path / "labelled.mcap"
    # the same precision on both sides (label's default is auto, which is bf16 on AMX CPUs)
    args = ["-w", str(weights), "--precision", "fp32"]
    assert main(["label", str(log), "-o", str(labelled), *args, "-q"]) == 0
    on_the_fly = _json(capsys, ["evaluate", str(log), *args, "--json", "-q"])
    stored = _json(capsys, ["evaluate", str(labelled), "--labels", "--json", "-q"])
    assert stored["scans"] == 2 and stored["points"] == on_the_fly["points"]
    assert stored["miou"] == pytest.approx(on_the_fly["miou"], abs=1e-9)
    assert stored["oacc"] == pytest.approx(on_the_fly["oacc"], abs=1e-9)
    assert main(["evaluate", str(log), "--labels"]) == 1  # nothing labelled in the original drive
    assert "harpnext label" in capsys.readouterr().err


def test_evaluate_scores_at_labels_default_precision_and_says_which(drive, capsys):
    from harpnext.inference.precision import resolve_precision

    log, _, weights = drive
    one = ["--max-scans", "1"]  # the precision is the report's, whatever the number of scans
    report = _json(
        capsys, ["evaluate", str(log), "-w", str(weights), "--json", "-q", "--device", "cpu", *one]
    )
    assert report["precision"] == resolve_precision("auto", torch.device("cpu"))
    assert main(["evaluate", str(log), "-w", str(weights), "-q", "--device", "cpu", *one]) == 0
    assert f"in {report['precision']}" in capsys.readouterr().out.splitlines()[0]


def test_evaluate_says_which_points_it_scored(drive, capsys):
    log, _, weights = drive
    one = ["--max-scans", "1"]  # one scan of the drive: the accounting is per point, not per scan
    r = _json(capsys, ["evaluate", str(log), "-w", str(weights), "--json", "-q", *one])
    assert r["scans"] == 1
    assert r["total_points"] == r["points"] + r["no_truth_points"] + r["unscored_points"]
    assert r["no_truth_points"] > 0  # the simulated drive has ignored points
    assert main(["evaluate", str(log), "-w", str(weights), "-q", *one]) == 0
    head = capsys.readouterr().out.splitlines()[0]
    assert f"{r['points']:,} of {r['total_points']:,} points scored (those with a truth class)" in head
    assert f"{r['no_truth_points']:,} without one (ignored)" in head
