"""``harpnext label`` end to end: real logs in every input form, outputs read back with the real readers.

The network is a fresh random one saved as a valid weights file: these tests check structure and
bytes, never label quality.
"""

from __future__ import annotations

import base64
import hashlib
import json
import sys

import numpy as np
import pyarrow.parquet as pq
import pytest
from rosbags.typesys import Stores, get_typestore

from harpnext.data.scan_schema import scan_schema
from harpnext.inference.weights_file import file_sha256
from pipeline.cli import main
from tests.helpers.logs import (
    Layout,
    foxglove_classes,
    make_cloud,
    make_weights,
    read_mcap,
    write_foxglove_json_mcap,
    write_foxglove_protobuf_mcap,
    write_ros1_bag,
    write_ros1_mcap,
    write_ros2_bag,
    write_ros2_mcap,
)
from tests.helpers.shared import NUSCENES_SWEEP, VLP16_BAG, shared_path
from tests.helpers.training import MICRO_PRESET

TS1, TS2 = get_typestore(Stores.ROS1_NOETIC), get_typestore(Stores.ROS2_HUMBLE)
PC2 = "sensor_msgs/msg/PointCloud2"
N = 600  # points per test scan: small, the network's cost is per range image anyway


pytestmark = pytest.mark.usefixtures("one_torch_thread")


@pytest.fixture(scope="module")
def weights(tmp_path_factory):
    return make_weights(tmp_path_factory.mktemp("weights") / "random.safetensors", MICRO_PRESET)


def _sha(path):
    if path.is_dir():
        return {p.name: _sha(p) for p in sorted(path.iterdir())}
    return hashlib.sha256(path.read_bytes()).hexdigest()


def _label(inp, out, weights, *extra):
    return main(
        [
            "label",
            str(inp),
            "-o",
            str(out),
            "--weights",
            str(weights),
            "--device",
            "cpu",
            "-q",
            *extra,
        ]
    )


def _no_leftovers(folder, keep):
    left = sorted(p.name for p in folder.iterdir() if p.name not in keep)
    assert left == [], left


def _decode_labelled(kind, data):
    """(field names, point_step, raw point bytes (N, step)) through the independent libraries."""
    if kind in ("ros2", "ros1"):
        msg = TS2.deserialize_cdr(data, PC2) if kind == "ros2" else TS1.deserialize_ros1(data, PC2)
        fields = [(f.name, f.offset) for f in msg.fields]
        return (
            fields,
            msg.point_step,
            np.asarray(msg.data, np.uint8).reshape(-1, msg.point_step),
            msg.width,
        )
    if kind == "protobuf":
        PointCloud, _ = foxglove_classes()
        msg = PointCloud.FromString(data)
        raw = np.frombuffer(msg.data, np.uint8).reshape(-1, msg.point_stride)
        return [(f.name, f.offset) for f in msg.fields], msg.point_stride, raw, raw.shape[0]
    msg = json.loads(data)
    raw = np.frombuffer(base64.b64decode(msg["data"]), np.uint8).reshape(-1, msg["point_stride"])
    return [(f["name"], f["offset"]) for f in msg["fields"]], msg["point_stride"], raw, raw.shape[0]


def _check_output(inp_msgs, out, clouds, kind, weights):
    """Untouched records identical and in order; one labelled message right after each cloud in log
    time order (in the file, after the chunk its cloud was read from)."""
    res = read_mcap(out, log_time_order=True)
    msgs = res["messages"]
    originals = [m for m in msgs if not m[0].endswith("/labelled")]
    assert originals == inp_msgs
    labelled = [(i, m) for i, m in enumerate(msgs) if m[0].endswith("/labelled")]
    assert len(labelled) == sum(len(v) for v in clouds.values())
    seen = dict.fromkeys(clouds, 0)
    for i, m in labelled:
        src = msgs[i - 1]
        assert m[0] == src[0] + "/labelled" and m[1:6] == src[1:6]  # schema, encoding, log/publish time, seq
        c = clouds[src[0]][seen[src[0]]]
        seen[src[0]] += 1
        fields, _step, raw, width = _decode_labelled(kind, m[6])
        assert width == c.width and raw.shape[0] == c.n
        colour = ["rgb"] if kind in ("ros2", "ros1") else ["red", "green", "blue", "alpha"]  # class colours
        assert [f for f, _ in fields] == [f[0] for f in c.layout.fields] + ["label", "score", *colour]
        label_off, score_off = dict(fields)["label"], dict(fields)["score"]
        if c.n:
            src_bytes = np.frombuffer(c.data, np.uint8).reshape(c.height, c.row_step)[
                :, : c.width * c.layout.point_step
            ]
            np.testing.assert_array_equal(raw[:, : c.layout.point_step], src_bytes.reshape(c.n, -1))
        labels = raw[:, label_off]
        order = ">" if c.layout.bigendian else "<"
        scores = raw[:, score_off : score_off + 4].copy().view(order + "f4").ravel()
        bad = ~np.isfinite(c.xyz).all(1)
        assert (labels[bad] == 255).all() and (scores[bad] == 0).all()
        assert (labels[~bad] < 16).all() and ((scores[~bad] > 0) & (scores[~bad] <= 1)).all()
    meta = res["metadata"]["harpnext"]
    assert meta["preset"] == "nuscenes" and meta["weights_sha256"] == file_sha256(weights)
    assert len(json.loads(meta["class_names"])) == 16 and len(json.loads(meta["class_colors"])) == 16
    assert meta["version"] and json.loads(meta["topics"]) == {t: t + "/labelled" for t in clouds}
    return res


def _input_messages(path):
    return read_mcap(path)["messages"]


WRITERS = {
    "ros2": write_ros2_mcap,
    "ros1": write_ros1_mcap,
    "protobuf": write_foxglove_protobuf_mcap,
    "json": write_foxglove_json_mcap,
}


@pytest.mark.parametrize("kind", ["ros2", "ros1", "protobuf", "json"])
def test_label_mcap_in_every_encoding(tmp_path, weights, kind):
    if kind == "ros2":
        clouds = {
            "/points": [make_cloud("padded", N, seed=1)],
            "/org": [make_cloud("organised", N // 2, seed=2)],
            "/be": [make_cloud("reordered_be", N // 3, seed=3)],
        }
    elif kind == "ros1":
        clouds = {
            "/org": [make_cloud("organised", N // 2, seed=2)],
            "/be": [make_cloud("reordered_be", N // 3, seed=3)],
        }
    elif kind == "protobuf":
        clouds = {"/fox": [make_cloud("plain", N, seed=4), make_cloud("padded", N // 2, seed=5)]}
    else:
        clouds = {"/fox": [make_cloud("padded", N // 2, seed=5)]}
    inp = tmp_path / "drive.mcap"
    WRITERS[kind](inp, clouds)
    before = _sha(inp)
    out = tmp_path / "out.mcap"
    assert _label(inp, out, weights, "--batch-size", "2") == 0
    res = _check_output(_input_messages(inp), out, clouds, kind, weights)
    assert res["profile"] == read_mcap(inp)["profile"]
    if kind == "ros2":
        assert res["metadata"]["recording"] == {"vehicle": "test-car", "driver": "pytest"}
        assert res["attachments"] == read_mcap(inp)["attachments"]
    assert _sha(inp) == before
    _no_leftovers(tmp_path, {"drive.mcap", "out.mcap"})


@pytest.mark.parametrize("form", ["ros1", "ros2-sqlite3", "ros2-mcap"])
def test_label_bags_into_mcap_in_the_ros_profile(tmp_path, weights, form):
    clouds = {"/org": [make_cloud("organised", N // 2, seed=7)]}
    if form == "ros1":
        clouds["/points"] = [make_cloud("padded", N, seed=6)]
    inp = tmp_path / ("drive.bag" if form == "ros1" else "drive")
    written = (
        write_ros1_bag(inp, clouds) if form == "ros1" else write_ros2_bag(inp, clouds, form.split("-")[1])
    )
    before = _sha(inp)
    out = tmp_path / "out.mcap"
    assert _label(inp, out, weights, "--compression", "lz4") == 0
    res = read_mcap(out)
    ros1 = form == "ros1"
    assert res["profile"] == ("ros1" if ros1 else "ros2")
    msgs = res["messages"]
    assert len([m for m in msgs if not m[0].endswith("/labelled")]) == len(written["lidar"]) + len(
        written["chatter"]
    )
    chatter = [m for m in msgs if m[0] == "/chatter"]
    assert [m[3] for m in chatter] == written["chatter"]
    assert chatter[0][1] == ("std_msgs/String" if ros1 else "std_msgs/msg/String")
    assert chatter[0][2] == ("ros1" if ros1 else "cdr")
    # the copied bytes are the bag's own bytes: rosbags reads them back
    first = (TS1.deserialize_ros1 if ros1 else TS2.deserialize_cdr)(chatter[0][6], "std_msgs/msg/String")
    assert first.data == "hello 0"
    _check_output(
        [m for m in msgs if not m[0].endswith("/labelled")],
        out,
        clouds,
        "ros1" if ros1 else "ros2",
        weights,
    )
    assert _sha(inp) == before


def test_parquet_output_follows_the_scan_schema(tmp_path, weights):
    clouds = {
        "/points": [make_cloud("padded", N, seed=8), make_cloud("padded", N, seed=9)],
        "/be": [make_cloud("reordered_be", N // 2, seed=10)],
    }
    inp = tmp_path / "drive.mcap"
    write_ros2_mcap(inp, clouds)
    out = tmp_path / "scans.parquet"
    assert _label(inp, out, weights, "-b", "3") == 0
    f = pq.ParquetFile(out)
    assert f.metadata.num_row_groups == 1 and f.metadata.num_rows == 3  # one row per scan, grouped
    schema = scan_schema("nuscenes16")
    assert f.schema_arrow.names == schema.names
    assert [fl.type for fl in f.schema_arrow] == [fl.type for fl in schema]
    assert json.loads(f.schema_arrow.field("label").metadata[b"class_names"])[0] == "barrier"
    assert f.schema_arrow.metadata[b"harpnext.weights_sha256"].decode() == file_sha256(weights)
    table = f.read()
    rows = table.to_pylist()
    assert [r["topic"] for r in rows] == ["/points", "/be", "/points"]
    assert [r["frame_index"] for r in rows] == [0, 0, 1]
    written = write_ros2_mcap(tmp_path / "again.mcap", clouds)
    assert [r["log_time_ns"] for r in rows] == [t for _, t in written["lidar"]]
    for r, c in zip(rows, [clouds["/points"][0], clouds["/be"][0], clouds["/points"][1]], strict=False):
        assert r["timestamp_ns"] == c.stamp_ns and r["frame_id"] == "lidar" and r["dataset"] == "drive"
        xyz = np.stack([np.array(r[k], np.float32) for k in "xyz"], 1)
        np.testing.assert_array_equal(xyz, c.xyz.astype(np.float32))
        labels = np.array(r["label"])
        bad = ~np.isfinite(c.xyz).all(1)
        assert (labels[bad] == 255).all() and (labels[~bad] < 16).all()
        assert len(r["score"]) == c.n and r["ring"] is not None and len(r["ring"]) == c.n
        inten = np.array(r["intensity"], np.float32)
        if c.layout.fields[0][1] == "u1":  # uint8 intensity: already 0..255
            np.testing.assert_array_equal(inten, c.intensity.astype(np.float32))
        else:  # 0..1 floats: scaled to nuScenes' 0..255
            np.testing.assert_allclose(inten, c.intensity * 255, rtol=1e-5)
    assert rows[0]["time"] is not None and rows[1]["time"] is None
    # random access to one scan reads the row group holding it
    one = f.read_row_group(0).slice(2, 1).to_pylist()[0]
    assert one["frame_index"] == 1 and one["topic"] == "/points"


def test_labels_do_not_depend_on_the_batch(tmp_path, weights):
    clouds = {"/points": [make_cloud("plain", N, seed=s) for s in (11, 12)]}
    inp = tmp_path / "drive.mcap"
    write_ros2_mcap(inp, clouds, chatter=0, metadata=False, attachment=False)
    outs = []
    for b in ("1", "2"):
        out = tmp_path / f"b{b}.mcap"
        assert _label(inp, out, weights, "--batch-size", b) == 0
        outs.append([m for m in read_mcap(out)["messages"] if m[0].endswith("/labelled")])
    for a, b in zip(*outs, strict=False):
        fa, _step, ra, _ = _decode_labelled("ros2", a[6])
        _, _, rb, _ = _decode_labelled("ros2", b[6])
        np.testing.assert_array_equal(ra[:, : fa[-2][1] + 1], rb[:, : fa[-2][1] + 1])  # points and labels
        np.testing.assert_allclose(ra[:, -4:].copy().view("<f4"), rb[:, -4:].copy().view("<f4"), atol=1e-5)


def test_truncated_log_fails_cleanly_then_salvages(tmp_path, weights, capsys):
    clouds = {"/points": [make_cloud("plain", N, seed=s) for s in (14, 15, 16)]}
    full = tmp_path / "full.mcap"
    write_ros2_mcap(full, clouds, chatter=3, chunk_size=512)  # small chunks: each cloud in its own
    data = full.read_bytes()
    inp = tmp_path / "cut.mcap"
    inp.write_bytes(data[: int(len(data) * 0.75)])
    out = tmp_path / "out.mcap"
    capsys.readouterr()
    assert _label(inp, out, weights) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("error:") and "byte" in err[0] and "--salvage" in err[0]
    assert "Traceback" not in err[0]
    _no_leftovers(tmp_path, {"full.mcap", "cut.mcap"})
    assert _label(inp, out, weights, "--salvage") == 0
    res = read_mcap(out)  # a valid, indexed MCAP
    ref = list(read_mcap(full)["messages"])
    got = [m for m in res["messages"] if not m[0].endswith("/labelled")]
    assert 0 < len(got) < len(ref) and got == ref[: len(got)]
    n_clouds = sum(1 for m in got if m[0] == "/points")
    assert len([m for m in res["messages"] if m[0] == "/points/labelled"]) == n_clouds >= 1
    assert res["metadata"]["harpnext"]["salvaged_at"].startswith("byte")


def test_empty_and_all_nan_scans(tmp_path, weights):
    empty = make_cloud("plain", 0, seed=1)
    empty.width, empty.data, empty.xyz = 0, b"", np.zeros((0, 3))
    nan = make_cloud("plain", 50, seed=2, nan_every=1)
    clouds = {"/points": [empty, nan]}
    inp = tmp_path / "drive.mcap"
    write_ros2_mcap(inp, clouds, chatter=1)
    out = tmp_path / "out.mcap"
    assert _label(inp, out, weights) == 0
    _check_output(_input_messages(inp), out, clouds, "ros2", weights)


def test_ground_truth_topics_are_skipped_unless_named(tmp_path, weights, capsys):
    gt = Layout(
        [
            ("x", "f4", 0, 1),
            ("y", "f4", 4, 1),
            ("z", "f4", 8, 1),
            ("intensity", "f4", 12, 1),
            ("label", "u1", 16, 1),
        ],
        20,
    )
    clouds = {
        "/lidar": [make_cloud("plain", N, seed=17)],
        "/lidar/ground_truth": [make_cloud(gt, N, seed=17)],
    }
    inp = tmp_path / "sim.mcap"
    write_ros2_mcap(inp, clouds, chatter=0)
    out = tmp_path / "out.mcap"
    assert main(["label", str(inp), "-o", str(out), "--weights", str(weights), "--device", "cpu"]) == 0
    assert "skipping /lidar/ground_truth" in capsys.readouterr().err
    topics = [m[0] for m in read_mcap(out)["messages"]]  # the input's chunk, then its labelled cloud
    assert topics == ["/lidar", "/lidar/ground_truth", "/lidar/labelled"]
    assert _label(inp, out, weights, "--topic", "/lidar/ground_truth", "--overwrite") == 0
    msgs = read_mcap(out)["messages"]
    assert [m[0] for m in msgs] == ["/lidar", "/lidar/ground_truth", "/lidar/ground_truth/labelled"]
    fields, _, _, _ = _decode_labelled("ros2", msgs[-1][6])
    assert [f for f, _ in fields][-4:] == ["label", "label_pred", "score_pred", "rgb"]


def _chatter_only(path):
    write_ros2_mcap(path, {}, chatter=2)


@pytest.mark.parametrize(
    "case",
    [
        "empty",
        "text",
        "no_lidar",
        "topic_not_cloud",
        "topic_missing",
        "exists",
        "bad_weights",
        "missing_input",
        "corrupt_bag",
        "topic_collision",
    ],
)
def test_bad_input_exits_1_with_one_line_and_no_output(tmp_path, weights, capsys, case):
    inp = tmp_path / "in.mcap"
    out = tmp_path / "out.mcap"
    extra: list[str] = []
    w = weights
    if case == "empty":
        inp.write_bytes(b"")
    elif case == "text":
        inp.write_text("this is not a log\n")
    elif case == "no_lidar":
        _chatter_only(inp)
    elif case in ("topic_not_cloud", "topic_missing", "exists", "bad_weights"):
        write_ros2_mcap(inp, {"/points": [make_cloud("plain", 50, seed=1)]}, chatter=1)
        if case == "topic_not_cloud":
            extra = ["--topic", "/chatter"]
        elif case == "topic_missing":
            extra = ["--topic", "/nope"]
        elif case == "exists":
            out.write_bytes(b"precious")
        else:
            w = tmp_path / "bad.safetensors"
            w.write_bytes(b"\x00" * 64)
    elif case == "topic_collision":  # the input already has a /points/labelled topic
        gt = Layout([("x", "f4", 0, 1), ("y", "f4", 4, 1), ("z", "f4", 8, 1), ("label", "u1", 12, 1)], 16)
        write_ros2_mcap(
            inp,
            {
                "/points/labelled": [make_cloud(gt, 20, seed=2)],
                "/points": [make_cloud("plain", 50, seed=1)],
            },
            chatter=0,
        )
    elif case == "missing_input":
        inp = tmp_path / "missing.mcap"
    elif case == "corrupt_bag":
        inp = tmp_path / "in.bag"
        write_ros1_bag(inp, {"/points": [make_cloud("plain", 50, seed=1)]})
        inp.write_bytes(inp.read_bytes()[:300])
    keep = {p.name for p in tmp_path.iterdir()}
    capsys.readouterr()
    assert _label(inp, out, w, *extra) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("error: "), err
    if case == "exists":
        assert out.read_bytes() == b"precious" and "--overwrite" in err[0]
    _no_leftovers(tmp_path, keep)


@pytest.mark.parametrize(
    "args",
    [
        ["-o", "out.txt"],
        ["-o", "o.mcap", "--batch-size", "0"],
        ["-o", "o.mcap", "--compression", "brotli"],
        ["-o", "o.mcap", "--compression-level", "23"],
        ["-o", "o.mcap", "--compression", "none", "--compression-level", "1"],
        ["-o", "o.mcap", "--device", "tpu"],
        [],
    ],
)
def test_usage_errors_exit_2(tmp_path, args):
    inp = tmp_path / "in.mcap"
    _chatter_only(inp)
    assert (
        main(
            [
                "label",
                str(inp),
                *[str(tmp_path / a) if a.startswith("o") and "." in a else a for a in args],
            ]
        )
        == 2
    )


def test_a_compression_level_changes_the_bytes_not_the_records(tmp_path, weights):
    inp = tmp_path / "in.mcap"
    write_ros2_mcap(inp, {"/points": [make_cloud("padded", N, seed=s) for s in range(3)]})
    outs = {}
    for level in ("-7", "19"):
        outs[level] = tmp_path / f"{level}.mcap"
        assert _label(inp, outs[level], weights, "--compression-level", level) == 0
    fast, small = read_mcap(outs["-7"]), read_mcap(outs["19"])
    assert fast["messages"] == small["messages"] and len(fast["messages"]) == 3 + 3 + 3
    assert fast["metadata"]["harpnext"] == small["metadata"]["harpnext"]
    assert outs["19"].stat().st_size < outs["-7"].stat().st_size
    parquet = tmp_path / "o.parquet"
    assert _label(inp, parquet, weights, "--compression-level", "9") == 0
    assert pq.read_table(parquet).num_rows == 3


def test_real_nuscenes_sweep_through_the_pipeline(tmp_path, weights):
    sweep = shared_path(NUSCENES_SWEEP)
    pts = np.fromfile(sweep, dtype=np.float32).reshape(-1, 5)
    from tests.helpers.logs import SampleCloud

    lay = Layout(
        [
            ("x", "f4", 0, 1),
            ("y", "f4", 4, 1),
            ("z", "f4", 8, 1),
            ("intensity", "f4", 12, 1),
            ("ring", "f4", 16, 1),
        ],
        20,
    )
    c = SampleCloud(
        lay,
        pts.tobytes(),
        pts.shape[0],
        pts[:, :3].astype(np.float64),
        pts[:, 3].astype(np.float64),
        1_532_402_927_647_951_000,
        "LIDAR_TOP",
    )
    inp = tmp_path / "nuscenes.mcap"
    write_ros2_mcap(inp, {"/LIDAR_TOP": [c]}, chatter=0)
    out = tmp_path / "out.mcap"
    assert _label(inp, out, weights) == 0
    _check_output(_input_messages(inp), out, {"/LIDAR_TOP": [c]}, "ros2", weights)
    res = read_mcap(out)
    fields, _, raw, width = _decode_labelled("ros2", res["messages"][-1][6])
    assert width == 34_688
    assert (raw[:, dict(fields)["label"]] < 16).mean() > 0.99  # every real return is labelled
    assert json.loads(res["metadata"]["harpnext"]["intensity"]) == {
        "/LIDAR_TOP": "intensity 0..255 x 1 -> 0..255"
    }


def test_truncated_ros1_bag_salvages_into_a_valid_mcap(tmp_path, weights):
    clouds = {"/points": [make_cloud("plain", N, seed=s) for s in (18, 19)]}
    full = tmp_path / "full.bag"
    write_ros1_bag(full, clouds, chatter=2, chunk_threshold=2000)  # one cloud per chunk
    data = full.read_bytes()
    inp = tmp_path / "cut.bag"
    inp.write_bytes(data[: int(len(data) * 0.6)])
    out = tmp_path / "out.mcap"
    assert _label(inp, out, weights) == 1 and not out.exists()
    assert _label(inp, out, weights, "--salvage") == 0
    res = read_mcap(out)
    assert res["profile"] == "ros1"
    topics = [m[0] for m in res["messages"]]
    assert topics[:2] == ["/points", "/points/labelled"] and "/points/labelled" in topics
    assert res["metadata"]["harpnext"]["salvaged_at"].startswith("byte")


def test_real_packet_bag_without_the_extra_names_it(tmp_path, weights, capsys, monkeypatch):
    """Without velodyne-decoder a VelodyneScan bag is refused in one line naming the extra
    (with it, tests/pipeline/packets/ label such bags)."""
    bag = shared_path(VLP16_BAG)
    monkeypatch.setitem(sys.modules, "velodyne_decoder", None)  # an install without the extra
    out = tmp_path / "out.mcap"
    capsys.readouterr()
    assert _label(bag, out, weights) == 1
    err = capsys.readouterr().err
    assert "decoding Velodyne packets needs the optional library velodyne_decoder" in err
    assert "pip install 'harpnext[velodyne]'" in err and "Traceback" not in err
    assert not out.exists()


def test_cloud_without_z_is_refused_cleanly(tmp_path, weights, capsys):
    import dataclasses

    from tests.helpers.logs import Layout

    plain = make_cloud("plain", N, seed=21)
    no_z = Layout(
        [
            ("x", "f4", 0, 1),
            ("y", "f4", 4, 1),
            ("elevation", "f4", 8, 1),
            ("intensity", "f4", 12, 1),
        ],
        16,
    )
    inp = tmp_path / "noz.mcap"
    write_ros2_mcap(inp, {"/points": [dataclasses.replace(plain, layout=no_z)]}, chatter=1)
    before = inp.read_bytes()
    capsys.readouterr()
    assert _label(inp, tmp_path / "out.mcap", weights) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("error:") and "'z'" in err[0], err
    _no_leftovers(tmp_path, {"noz.mcap"})
    assert inp.read_bytes() == before


_IMPORT_PROBE = """
import sys
from pipeline.cli import main
seen = []
for out in sys.argv[3:]:
    code = main(["label", sys.argv[1], "-o", out, "--weights", sys.argv[2], "--device", "cpu", "-q"])
    seen.append(f"{code}:{'pyarrow' in sys.modules}")
print(" ".join(seen))
"""


def test_an_mcap_job_never_loads_pyarrow(tmp_path, weights):
    """pyarrow (~29 MiB resident) loads only for Parquet: a fresh interpreter labels an MCAP into
    an MCAP without it, then into a Parquet file with it."""
    import subprocess
    from pathlib import Path

    inp = tmp_path / "drive.mcap"
    write_ros2_mcap(inp, {"/points": [make_cloud("padded", N, seed=1)]})
    res = subprocess.run(
        [
            sys.executable,
            "-c",
            _IMPORT_PROBE,
            str(inp),
            str(weights),
            str(tmp_path / "a.mcap"),
            str(tmp_path / "b.parquet"),
        ],
        capture_output=True,
        text=True,
        cwd=Path(__file__).resolve().parents[3],
        timeout=120,
        check=False,
    )
    assert res.returncode == 0, res.stderr
    assert res.stdout.split() == ["0:False", "0:True"]
