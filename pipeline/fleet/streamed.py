"""Write a large file of a fleet's output root (the manifest, the report) as a stream, whole or not at all.

Locally the bytes go to a temporary file beside the target, renamed into place when the block ends;
on an object store they go out in a multipart upload that is completed only then: the sinks' own
``pipeline.sinks.atomic.open_output``, overwriting the previous run's file. Nothing is held in memory
whole.
"""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import BinaryIO

from pipeline.fleet.storage import Store
from pipeline.sinks.atomic import open_output


@contextmanager
def streamed_write(store: Store, key: str) -> Iterator[BinaryIO]:
    """An open binary file whose bytes become ``key`` of ``store`` when the block ends without error."""
    target = store.url(key)
    if not store.remote:
        Path(target).parent.mkdir(parents=True, exist_ok=True)
    out = open_output(target, overwrite=True)
    try:
        yield out.file
        out.commit()
    except BaseException:
        out.abort()
        raise
