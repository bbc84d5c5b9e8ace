"""``open_sink``: the sink each output format gets, and the options that reach it."""

from __future__ import annotations

from pathlib import Path

import pyarrow.parquet as pq
import pytest

from harpnext import __version__
from harpnext.errors import InputError
from pipeline.sinks import McapSink, ParquetSink, open_sink
from pipeline.sinks.factory import copies_chunks
from pipeline.sources import open_source
from tests.helpers.logs import make_cloud, read_mcap, write_ros2_mcap


class _ScanFolder:
    """A source that is not an MCAP: nothing of it is read by the sinks built here."""

    path = Path("/data/drive_07.bin")
    container = "scan-files"
    profile = ""
    library = ""


def _log(path: Path) -> Path:
    write_ros2_mcap(path, {"/points": [make_cloud("plain", 16)]}, chatter=1)
    return path


def test_only_an_mcap_from_an_mcap_copies_chunks(tmp_path):
    with open_source(_log(tmp_path / "in.mcap")) as src:
        assert copies_chunks("mcap", src)
        assert not copies_chunks("parquet", src) and not copies_chunks("semantickitti", src)
    assert not copies_chunks("mcap", _ScanFolder())


@pytest.mark.parametrize("color", [True, False])
def test_mcap_sink_gets_the_options(tmp_path, color):
    reads: list[int] = []

    def read_tf() -> None:  # only the Parquet sink reads the TF
        reads.append(1)

    with open_source(_log(tmp_path / "in.mcap")) as src:
        sink = open_sink(
            tmp_path / "out.mcap",
            format="mcap",
            source=src,
            labelset="nuscenes16",
            class_names=("a", "b"),
            compression="lz4",
            labelled_topic_suffix="/seg",
            color=color,
            read_tf=read_tf,
        )
        assert isinstance(sink, McapSink)
        assert sink.topic_name("/points") == "/points/seg" and (sink.color_table is not None) == color
        assert sink._schemas.keep and sink._channels.keep  # the input's chunks are copied, ids kept
        sink.commit({"preset": "nuscenes"})
    assert reads == []
    out = read_mcap(tmp_path / "out.mcap")
    assert out["library"] == f"harpnext {__version__}" and out["profile"] == "ros2"


def test_parquet_sink_reads_the_tf_once_and_names_the_dataset(tmp_path):
    reads: list[int] = []

    def read_tf() -> None:
        reads.append(1)

    def parquet(name: str, **options) -> ParquetSink:
        sink = open_sink(
            tmp_path / name, format="parquet", source=_ScanFolder(), labelset="nuscenes16", **options
        )
        assert isinstance(sink, ParquetSink)
        return sink

    sink = parquet("a.parquet", class_names=("a", "b"), extra_metadata={"k": "v"}, read_tf=read_tf)
    assert sink.dataset == "drive_07" and reads == [1]
    sink.commit({})
    assert pq.read_schema(tmp_path / "a.parquet").metadata[b"k"] == b"v"
    named = parquet("b.parquet", class_names=("a", "b"), dataset="seq")
    assert named.dataset == "seq"
    named.abort()


def test_a_folder_layout_checks_the_labelset_before_writing(tmp_path):
    with pytest.raises(InputError):
        open_sink(
            tmp_path / "sub",
            format="semantickitti",
            source=_ScanFolder(),
            labelset="nuscenes16",
            class_names=("a",),
        )
    assert list(tmp_path.iterdir()) == []
