"""An MCAP log on an object store, read in place: one streamed GET (``pipeline.object_store.open_read``).

The other containers are read by libraries that want a local path (rosbags, the pcap and scan
file readers): a fleet copies those to a local temporary folder first (``pipeline.fleet.job``).
"""

from __future__ import annotations

from harpnext.errors import InputError
from pipeline.object_store import open_read
from pipeline.sources.base import Source


def streams(url: str, salvage: bool = False) -> bool:
    """Whether the log at ``url`` is read in place (an MCAP file, not salvaged) rather than copied."""
    return url.rstrip("/").endswith(".mcap") and not salvage


def open_remote_source(url: str, salvage: bool = False) -> Source:
    """The MCAP source over the object at ``url``; InputError for what is only read from a local copy."""
    from pipeline.sources.mcap_source import McapSource

    if not streams(url, salvage):
        what = "--salvage" if salvage else "this container"
        raise InputError(f"{url}: {what} is read from a local copy, not from an object store in place")
    f = open_read(url)
    try:
        return McapSource(url, file=f)
    except BaseException:
        f.close()
        raise
