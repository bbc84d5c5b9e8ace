"""Write a large file of a fleet's output root (the manifest, the report) as a stream, whole or not at all.

Locally the bytes go to a temporary file beside the target, renamed into place when the block ends
(``harpnext.atomic.AtomicFile``); on an object store they go out in a multipart upload that is
completed only then (``pipeline.object_store.ObjectWriter``). Nothing is held in memory whole.
"""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import BinaryIO

from harpnext.atomic import AtomicFile
from pipeline.fleet.storage import Store


@contextmanager
def streamed_write(store: Store, key: str) -> Iterator[BinaryIO]:
    """An open binary file whose bytes become ``key`` of ``store`` when the block ends without error."""
    if store.remote:
        from pipeline.object_store import ObjectWriter

        out: AtomicFile | ObjectWriter = ObjectWriter(store.url(key))
    else:
        target = Path(store.url(key))
        target.parent.mkdir(parents=True, exist_ok=True)
        out = AtomicFile(target)
    try:
        yield out.file
        out.commit()
    except BaseException:
        out.abort()
        raise
