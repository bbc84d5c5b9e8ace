"""``harpnext fleet --engine ray`` on a real local Ray (2 CPUs, no dashboard): 3 logs, 2 actors."""

from __future__ import annotations

import json

import pyarrow.parquet as pq
import pytest

from pipeline.cli import main
from tests.helpers.fleet import check_fleet, write_fleet
from tests.helpers.logs import make_weights

ray = pytest.importorskip("ray", reason="the ray extra is not installed")


@pytest.fixture(scope="module")
def local_ray():
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False, configure_logging=False)
    yield ray
    ray.shutdown()


def test_ray_labels_a_fleet_with_two_actors(tmp_path, local_ray):
    weights = make_weights(tmp_path / "random.safetensors")
    src, out = tmp_path / "in", tmp_path / "out"
    logs = write_fleet(src)
    args = ["fleet", str(src), "-o", str(out), "-w", str(weights), "--device", "cpu", "-q"]
    args += ["--engine", "ray", "--workers", "2", "--cpus-per-worker", "1", "--format", "parquet"]
    assert main(args) == 0
    check_fleet(out, logs, fmt="parquet")  # read back with pyarrow
    table = pq.read_table(out / "day1" / "drive0.parquet")
    assert table.schema.metadata[b"harpnext.source"] == b"drive0.mcap"
    report = json.loads((out / "_harpnext" / "report.json").read_text())
    assert report["run"]["engine"] == "ray" and report["totals"]["done"] == 3
    assert sum(w["scans"] for w in report["workers"]) == 3
    assert ray.is_initialized()  # the engine used the Ray it found and left it running

    # resume works the same with Ray: nothing left to do, no actor started
    assert main(args) == 0
    assert json.loads((out / "_harpnext" / "report.json").read_text())["run"]["labelled_this_run"] == 0
