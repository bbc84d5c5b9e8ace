"""The MCAP sink record by record, read back with the mcap library: ids, channels, schemas, labelled
messages (times, fields, colours, entropy), topic clashes, compression, chunking and the header."""

from __future__ import annotations

import numpy as np
import pytest
from mcap.reader import make_reader

from harpnext.errors import InputError
from pipeline.errors import LogError, OutputExistsError
from pipeline.pointcloud import codec_for
from pipeline.records import AttachmentRecord, ChannelInfo, MessageRecord, MetadataRecord, SchemaInfo
from pipeline.sinks.mcap_sink import DEFAULT_TOPIC_NAME, McapSink, labelled_suffix
from pipeline.sinks.mcap_writer import LEVELS
from tests.helpers.scans import labelled_scan

STRING = SchemaInfo(7, "std_msgs/msg/String", "ros2msg", b"string data")


def _read(path):
    """Header, summary, [(topic, schema id, log, publish, sequence, bytes)], metadata, attachments."""
    with open(path, "rb") as f:
        r = make_reader(f)
        header, summary = r.get_header(), r.get_summary()
        msgs = [
            (ch.topic, ch.schema_id, m.log_time, m.publish_time, m.sequence, bytes(m.data))
            for _, ch, m in r.iter_messages(log_time_order=False)
        ]
        metadata = [(m.name, dict(m.metadata)) for m in r.iter_metadata()]
        attachments = [
            (a.log_time, a.create_time, a.name, a.media_type, bytes(a.data)) for a in r.iter_attachments()
        ]
    return header, summary, msgs, metadata, attachments


def _sink(path, **kw):
    return McapSink(path, profile=kw.pop("profile", "ros2"), library=kw.pop("library", "lib"), **kw)


def _decode(summary, topic, data):
    ch = next(c for c in summary.channels.values() if c.topic == topic)
    sch = summary.schemas[ch.schema_id]
    return codec_for(sch.name, sch.encoding, sch.data, ch.message_encoding).decode(data)


def test_labelled_suffix_names_topics():
    assert labelled_suffix("/labelled")("/points") == "/points/labelled"
    assert labelled_suffix("_seg")("/lidar/top/") == "/lidar/top_seg"
    assert labelled_suffix("/labelled")("/lidar/X") == "/lidar/X/labelled"  # only slashes are stripped
    assert DEFAULT_TOPIC_NAME("/a//") == "/a/labelled"


def test_an_unknown_compression_is_refused_before_the_file_is_made(tmp_path):
    with pytest.raises(InputError, match=r"^unknown compression 'gzip'; choose zstd, lz4 or none$"):
        _sink(tmp_path / "o.mcap", compression="gzip")
    assert list(tmp_path.iterdir()) == []
    assert sorted(LEVELS) == ["lz4", "none", "zstd"]
    with pytest.raises(InputError, match=r"^zstd compression level must be within -7\.\.22, not 23$"):
        _sink(tmp_path / "o.mcap", compression_level=23)
    with pytest.raises(InputError, match=r"^--compression-level needs --compression zstd or lz4$"):
        _sink(tmp_path / "o.mcap", compression="none", compression_level=1)
    assert list(tmp_path.iterdir()) == []


def test_the_output_is_checked(tmp_path):
    (tmp_path / "o.mcap").write_bytes(b"old")
    with pytest.raises(OutputExistsError):
        _sink(tmp_path / "o.mcap")
    sink = _sink(str(tmp_path / "o.mcap"), overwrite=True)
    assert sink.path == tmp_path / "o.mcap"
    sink.commit({})
    assert _read(tmp_path / "o.mcap")[0].library == "lib"


def test_records_are_copied_with_their_ids_renumbered_and_shared_schemas_written_once(tmp_path):
    scan = labelled_scan([1, 2, 3], topic="/points", channel_id=40, sequence=9, log_time=50, publish_time=57)
    qos = {"offered_qos_profiles": "- depth: 0\n"}
    chatter = ChannelInfo(12, "/chatter", "cdr", STRING, {"note": "kept"})
    other = ChannelInfo(13, "/other", "cdr", STRING)  # same input schema as /chatter
    raw = ChannelInfo(14, "/raw", "json", None, qos)  # schemaless
    records = [
        MetadataRecord("recording", {"car": "x"}),
        MessageRecord(chatter, 10, 13, 1, b"a"),
        AttachmentRecord(20, 5, "calib.yaml", "text/yaml", memoryview(b"lidar: 1\n")),
        MessageRecord(other, 30, 31, 2, b"b"),
        MessageRecord(raw, 40, 41, 3, b"{}"),
        scan.record,
        MessageRecord(chatter, 60, 61, 4, b"c"),
    ]
    out = tmp_path / "o.mcap"
    sink = _sink(out, profile="ros2", library="harpnext-test")
    for rec in records:
        sink.copy(rec)
        if rec is scan.record:
            sink.add_scan(scan)
    assert sink.messages == 6 and sink.labelled_topics == {"/points": "/points/labelled"}
    sink.commit({"preset": "nuscenes", "weights": "w"})
    header, summary, msgs, metadata, attachments = _read(out)
    assert (header.profile, header.library) == ("ros2", "harpnext-test")
    # schemas in order of first appearance: String once for both channels, then PointCloud2
    assert {i: (s.name, s.encoding, bytes(s.data)) for i, s in summary.schemas.items()} == {
        1: ("std_msgs/msg/String", "ros2msg", b"string data"),
        2: (scan.record.channel.schema.name, "ros2msg", scan.record.channel.schema.data),
    }
    channels = {
        c.id: (c.topic, c.message_encoding, c.schema_id, dict(c.metadata)) for c in summary.channels.values()
    }
    assert channels == {
        1: ("/chatter", "cdr", 1, {"note": "kept"}),
        2: ("/other", "cdr", 1, {}),
        3: ("/raw", "json", 0, qos),
        4: ("/points", "cdr", 2, {}),
        5: ("/points/labelled", "cdr", 2, {}),
    }
    assert [m[:5] for m in msgs] == [
        ("/chatter", 1, 10, 13, 1),
        ("/other", 1, 30, 31, 2),
        ("/raw", 0, 40, 41, 3),
        ("/points", 2, 50, 57, 9),
        ("/points/labelled", 2, 50, 57, 9),  # the labelled message keeps its source's times
        ("/chatter", 1, 60, 61, 4),
    ]
    assert [m[5] for m in msgs[:3]] == [b"a", b"b", b"{}"] and msgs[3][5] == bytes(scan.record.data)
    assert metadata == [("recording", {"car": "x"}), ("harpnext", {"preset": "nuscenes", "weights": "w"})]
    assert attachments == [(20, 5, "calib.yaml", "text/yaml", b"lidar: 1\n")]
    cloud = _decode(summary, "/points/labelled", msgs[4][5])
    assert cloud.field_names == ("x", "y", "z", "intensity", "label", "score")
    np.testing.assert_array_equal(cloud.column("label"), [1, 2, 3])
    np.testing.assert_array_equal(cloud.column("score"), scan.scores)


def test_with_keep_ids_input_ids_stay_and_ours_go_above_the_reserved_ones(tmp_path):
    scan = labelled_scan([1, 2], topic="/points", channel_id=40, log_time=50)  # its schema has id 1
    chatter = ChannelInfo(12, "/chatter", "cdr", STRING)
    raw = ChannelInfo(14, "/raw", "json", None)
    late = ChannelInfo(41, "/late", "cdr", STRING)  # not in the summary; the labelled channel took 41
    synthetic = SchemaInfo(-2, "sensor_msgs/msg/PointCloud2", "ros2msg", b"assembled")
    assembled = ChannelInfo(-8, "/packets", "cdr", synthetic)  # a cloud made from packets
    out = tmp_path / "o.mcap"
    sink = _sink(out, keep_ids=True, reserved_ids=(frozenset({1, 7}), frozenset({12, 14, 40})))
    sink.copy(MessageRecord(chatter, 10, 10, 1, b"a"))
    sink.copy(scan.record)
    sink.add_scan(scan)
    sink.copy(MessageRecord(raw, 60, 60, 2, b"{}"))
    sink.copy(MessageRecord(late, 70, 70, 3, b"b"))
    sink.add_scan(labelled_scan([3], topic="/packets", log_time=80))  # its channel id 1: kept
    sink.copy(MessageRecord(assembled, 90, 90, 4, b"c"))
    sink.commit({})
    _, summary, msgs, _, _ = _read(out)
    assert {i: c.topic for i, c in summary.channels.items()} == {
        12: "/chatter",
        40: "/points",
        41: "/points/labelled",  # above every reserved id
        14: "/raw",
        42: "/late",  # 41 was taken: renumbered
        43: "/packets/labelled",
        44: "/packets",
    }
    assert {i: bytes(s.data) for i, s in summary.schemas.items() if i != 1} == {
        7: b"string data",
        8: b"assembled",
    }
    assert [(m[0], m[1]) for m in msgs] == [
        ("/chatter", 7),
        ("/points", 1),
        ("/points/labelled", 1),
        ("/raw", 0),
        ("/late", 7),
        ("/packets/labelled", 1),
        ("/packets", 8),
    ]


def test_the_labelled_channel_keeps_the_source_channel_metadata(tmp_path):
    scan = labelled_scan([4, 5])
    meta = {"offered_qos_profiles": "- depth: 0\n"}
    ch = ChannelInfo(3, "/points", "cdr", scan.record.channel.schema, meta)
    scan.record = MessageRecord(ch, 1, 2, 3, scan.record.data)
    sink = _sink(tmp_path / "o.mcap")
    sink.copy(scan.record)
    sink.add_scan(scan)
    sink.commit({})
    _, summary, *_ = _read(tmp_path / "o.mcap")
    assert {c.topic: dict(c.metadata) for c in summary.channels.values()} == {
        "/points": meta,
        "/points/labelled": meta,
    }
    assert len(summary.schemas) == 1


def test_each_lidar_topic_gets_one_labelled_channel(tmp_path):
    scans = [
        labelled_scan([1], topic="/a", channel_id=1, sequence=0, log_time=1),
        labelled_scan([2], topic="/b", channel_id=2, sequence=0, log_time=2),
        labelled_scan([3], topic="/a", channel_id=1, sequence=1, log_time=3),
    ]
    sink = _sink(tmp_path / "o.mcap", topic_name=labelled_suffix("_seg"))
    for s in scans:
        sink.copy(s.record)
        sink.add_scan(s)
    assert sink.messages == 6 and sink.labelled_topics == {"/a": "/a_seg", "/b": "/b_seg"}
    sink.commit({})
    _, summary, msgs, _, _ = _read(tmp_path / "o.mcap")
    assert sorted(c.topic for c in summary.channels.values()) == ["/a", "/a_seg", "/b", "/b_seg"]
    assert [(m[0], m[2], m[4]) for m in msgs] == [
        ("/a", 1, 0),
        ("/a_seg", 1, 0),
        ("/b", 2, 0),
        ("/b_seg", 2, 0),
        ("/a", 3, 1),
        ("/a_seg", 3, 1),
    ]
    assert len(summary.schemas) == 1
    labels = [int(_decode(summary, m[0], m[5]).column("label")[0]) for m in msgs if m[0].endswith("_seg")]
    assert labels == [1, 2, 3]


def test_colours_and_entropy_travel_as_extra_fields(tmp_path):
    table = np.zeros((256, 3), np.uint8)
    table[1] = (255, 0, 16)
    table[2] = (1, 2, 3)
    entropy = np.array([0.5, 0.25, 1.0], np.float64)
    scan = labelled_scan([1, 2, 1], entropy=entropy)
    sink = _sink(tmp_path / "o.mcap", color_table=table)
    sink.add_scan(scan)
    sink.commit({})
    _, summary, msgs, _, _ = _read(tmp_path / "o.mcap")
    cloud = _decode(summary, "/points/labelled", msgs[0][5])
    assert cloud.field_names == ("x", "y", "z", "intensity", "label", "score", "rgb", "entropy")
    assert cloud.column("entropy").dtype == np.float32
    np.testing.assert_array_equal(cloud.column("entropy"), entropy.astype(np.float32))
    words = cloud.column("rgb").astype(np.float32).view(np.uint32)
    np.testing.assert_array_equal(words, [0xFF0010, 0x010203, 0xFF0010])


def test_without_colours_or_entropy_only_label_and_score_are_added(tmp_path):
    sink = _sink(tmp_path / "o.mcap")
    sink.add_scan(labelled_scan([1, 2]))
    sink.commit({})
    _, summary, msgs, _, _ = _read(tmp_path / "o.mcap")
    assert _decode(summary, "/points/labelled", msgs[0][5]).field_names[-2:] == ("label", "score")
    assert len(_decode(summary, "/points/labelled", msgs[0][5]).field_names) == 6


def test_an_input_topic_named_like_a_labelled_topic_is_refused(tmp_path):
    scan = labelled_scan([1])
    sink = _sink(tmp_path / "a.mcap")
    sink.copy(scan.record)
    sink.add_scan(scan)
    late = ChannelInfo(9, "/points/labelled", "cdr", STRING)
    with pytest.raises(LogError) as info:
        sink.copy(MessageRecord(late, 5, 5, 0, b"x"))
    assert str(info.value) == (
        "input topic /points/labelled has the name of a labelled output topic; "
        "choose another --labelled-suffix"
    )
    sink.abort()
    sink = _sink(tmp_path / "b.mcap")
    sink.copy(MessageRecord(late, 5, 5, 0, b"x"))
    with pytest.raises(LogError) as info:
        sink.add_scan(scan)
    assert str(info.value) == (
        "labelled topic /points/labelled already exists in the input; choose another --labelled-suffix"
    )
    sink.abort()
    assert list(tmp_path.iterdir()) == []


def _chunks(path):
    with open(path, "rb") as f:
        summary = make_reader(f).get_summary()
    return [(ci.compression, ci.compressed_size, ci.uncompressed_size) for ci in summary.chunk_indexes]


@pytest.mark.parametrize(("compression", "name"), [("zstd", "zstd"), ("lz4", "lz4"), ("none", "")])
def test_compression_and_chunk_size(tmp_path, compression, name):
    payload = bytes(2000)  # compresses well
    ch = ChannelInfo(1, "/blob", "raw", None)
    for size, expected_chunks in ((4096, 4), (None, 1)):  # 3 messages fill a 4 KiB chunk
        out = tmp_path / f"{size}.mcap"
        kw = {} if size is None else {"chunk_size": size}
        sink = _sink(out, compression=compression, **kw)
        for i in range(10):
            sink.copy(MessageRecord(ch, i, i, i, payload))
        sink.commit({})
        chunks = _chunks(out)
        assert len(chunks) == expected_chunks
        assert {c[0] for c in chunks} == {name}
        if compression == "none":
            assert all(c[1] == c[2] for c in chunks)
        else:
            assert all(c[1] < c[2] / 10 for c in chunks)
        assert [m[5] for m in _read(out)[2]] == [payload] * 10


def test_the_default_compression_is_zstd(tmp_path):
    sink = McapSink(tmp_path / "o.mcap", profile="", library="l")
    sink.copy(MessageRecord(ChannelInfo(1, "/t", "raw", None), 1, 1, 1, b"x" * 100))
    sink.commit({})
    assert {c[0] for c in _chunks(tmp_path / "o.mcap")} == {"zstd"}


def test_abort_after_writing_leaves_nothing(tmp_path):
    (tmp_path / "o.mcap").write_bytes(b"old")
    sink = _sink(tmp_path / "o.mcap", overwrite=True)
    scan = labelled_scan([1])
    sink.copy(scan.record)
    sink.add_scan(scan)
    sink.abort()
    assert [p.name for p in tmp_path.iterdir()] == ["o.mcap"] and (tmp_path / "o.mcap").read_bytes() == b"old"


def test_a_ctrl_c_while_the_sink_starts_leaves_nothing(tmp_path, monkeypatch):
    from pipeline.sinks.mcap_writer import ChunkedWriter

    def interrupted(self, **kw):
        raise KeyboardInterrupt

    closed = []
    monkeypatch.setattr(ChunkedWriter, "start", interrupted)
    monkeypatch.setattr(ChunkedWriter, "close", lambda self: closed.append(self))
    with pytest.raises(KeyboardInterrupt):
        _sink(tmp_path / "o.mcap")
    assert list(tmp_path.iterdir()) == []
    assert len(closed) == 1  # the writer's compression threads are stopped too
