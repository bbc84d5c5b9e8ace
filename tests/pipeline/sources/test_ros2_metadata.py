"""A ROS 2 bag whose metadata.yaml says ``serialization_format: ""`` is read as CDR, input untouched."""

from __future__ import annotations

import hashlib

import pytest

from pipeline.cli import main
from pipeline.records import MessageRecord
from pipeline.sources.factory import open_source
from tests.helpers.logs import make_cloud, write_ros2_bag


def _tree(folder):
    return {p.name: hashlib.sha256(p.read_bytes()).hexdigest() for p in sorted(folder.iterdir())}


@pytest.mark.parametrize("storage", ["sqlite3", "mcap"])
def test_empty_serialization_format_reads_as_cdr(tmp_path, storage, capsys):
    bag = tmp_path / "bag"
    write_ros2_bag(bag, {"/points": [make_cloud("plain", 50, seed=i) for i in range(2)]}, storage=storage)
    meta = bag / "metadata.yaml"
    text = meta.read_text()
    assert text.count("serialization_format: cdr") == 2
    meta.write_text(text.replace("serialization_format: cdr", 'serialization_format: ""'))
    before = _tree(bag)

    from rosbags.rosbag2 import Reader

    with pytest.raises(Exception, match="Serialization format"):  # rosbags alone refuses it
        Reader(bag).open()

    with open_source(bag) as src:
        msgs = [r for r in src.records() if isinstance(r, MessageRecord)]
        (note,) = src.notes
        shadow = src._shadow
    assert "no serialization_format for 2 topic(s)" in note and "read as cdr" in note
    assert len(msgs) == 4 and {r.channel.message_encoding for r in msgs} == {"cdr"}
    assert shadow is not None and not shadow.exists()  # the shadow folder is gone after close
    assert _tree(bag) == before  # the input is never written to

    capsys.readouterr()
    assert main(["info", str(bag)]) == 0
    out = capsys.readouterr().out
    assert out.count("read as cdr") == 1 and "/points" in out
    assert _tree(bag) == before


def test_empty_serialization_format_in_the_db3_topics_table_too_reads_as_cdr(tmp_path):
    """The VLS-128 sample's quirk: the sqlite3 ``topics`` table is empty as well; rosbags >= 0.11
    then paired no storage topic with the metadata's and read no message at all."""
    import sqlite3

    bag = tmp_path / "bag"
    write_ros2_bag(bag, {"/points": [make_cloud("plain", 50, seed=i) for i in range(3)]}, storage="sqlite3")
    meta = bag / "metadata.yaml"
    meta.write_text(meta.read_text().replace("serialization_format: cdr", 'serialization_format: ""'))
    (db3,) = bag.glob("*.db3")
    with sqlite3.connect(db3) as db:
        db.execute("UPDATE topics SET serialization_format = ''")
    db.close()
    before = _tree(bag)

    with open_source(bag) as src:
        msgs = [r for r in src.records() if isinstance(r, MessageRecord) and r.channel.topic == "/points"]
        notes = list(src.notes)
    assert len(msgs) == 3
    assert "metadata.yaml gives no serialization_format" in notes[0]
    # rosbags >= 0.11 keeps the storage's own connections, corrected and noted; 0.9/0.10 pair by topic
    assert len(notes) <= 2 and all("storage file gives no" in n for n in notes[1:])
    assert _tree(bag) == before
