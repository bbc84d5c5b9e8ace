"""Helpers for the simulator tests: read simulated MCAP logs back with the mcap packages."""

from __future__ import annotations

from pathlib import Path

import numpy as np
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory

_NP = {2: "u1", 4: "<u2", 7: "<f4"}


def cloud_array(msg) -> np.ndarray:
    """A decoded PointCloud2 as a structured array, built only from the message's own field table."""
    dt = np.dtype(
        {
            "names": [f.name for f in msg.fields],
            "formats": [_NP[f.datatype] for f in msg.fields],
            "offsets": [f.offset for f in msg.fields],
            "itemsize": msg.point_step,
        }
    )
    return np.frombuffer(bytes(msg.data), dtype=dt, count=msg.width * msg.height)


def read_log(path: Path, topics: list[str] | None = None) -> list[tuple[str, str, int, object]]:
    """(topic, schema name, log_time, decoded message) for every message, in file order."""
    with open(path, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        return [
            (ch.topic, sch.name, m.log_time, dec)
            for sch, ch, m, dec in reader.iter_decoded_messages(topics=topics, log_time_order=False)
        ]
