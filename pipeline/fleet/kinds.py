"""What a file or folder found under a fleet source is: a log, part of one, or skipped (and why).

The fleet takes every input ``harpnext label`` takes: MCAP files, ROS 1 bags, ROS 2 bag folders
(``metadata.yaml``), LiDAR pcaps (an Ouster pcap's ``<name>.json`` metadata beside it travels with
it), scan-schema Parquet files, dataset folders (``manifest.json``) and folders of scan files (a
folder that holds scan files is one log of its scans, read as ``harpnext label FOLDER`` reads it).
Anything else found while searching a folder is skipped with a one-line reason the run reports.

One output naming rule for every input (:func:`output_rel`): a file's output is its path with its
suffix replaced by the format's (``a.bag`` -> ``a.mcap``, ``x.pcap`` -> ``x.mcap``,
``s.pcd.bin`` -> ``s.mcap``); a folder gains the suffix (``day2/b`` -> ``day2/b.mcap``).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from pipeline.scanfiles import SCAN_SUFFIXES, format_of

LOG_SUFFIXES = (".mcap", ".bag", ".pcap")  # files that are logs by their name alone
PCAP_SIDECAR = ".json"  # an Ouster pcap's metadata: <name>.json beside <name>.pcap
BAG_MARKER = "metadata.yaml"  # a ROS 2 bag folder
DATASET_MARKER = "manifest.json"  # a converted dataset folder
#: every suffix a file input can have, longest first (``.pcd.bin`` before ``.bin``)
FILE_SUFFIXES = tuple(sorted({*LOG_SUFFIXES, ".parquet", *SCAN_SUFFIXES}, key=len, reverse=True))
SKIP_REASONS = {
    ".pcapng": "a pcapng capture: convert it to pcap first (editcap -F pcap)",
    ".db3": "a ROS 2 bag file outside a bag folder with its metadata.yaml",
    ".parquet": "a Parquet file that is not in the scan schema",
}
NOT_A_LOG = "not a log (looked for *.mcap, *.bag, *.pcap, ROS 2 bag folders, scan files, datasets)"
SHOWN_SKIPPED = 100  # skipped files kept by name (the rest are counted): a listing may hold millions


@dataclass(frozen=True)
class Skipped:
    """A file found under a source that is not labelled, and why."""

    path: str
    reason: str


def output_rel(rel: str, fmt: str) -> str:
    """The output key of a log: a file's path with its suffix replaced, a folder's path with one added."""
    name = rel.rsplit("/", 1)[-1].lower()
    for suffix in FILE_SUFFIXES:
        if name.endswith(suffix) and len(name) > len(suffix):
            return f"{rel[: -len(suffix)]}.{fmt}"
    return f"{rel}.{fmt}"


def is_log_file(name: str) -> bool:
    """A file that is a log by its name (hidden files, such as a writer's temporaries, never are)."""
    return not name.startswith(".") and name.lower().endswith(LOG_SUFFIXES)


def is_scan_file(name: str) -> bool:
    """A point file one of the scan readers takes (``.bin``, ``.pcd``, ``.ply``, ``.las``, ``.npy`` ...)."""
    return not name.startswith(".") and format_of(Path(name)) is not None


def is_pcap_sidecar(name: str, names: set[str]) -> bool:
    """``name`` is the metadata JSON of a pcap among ``names`` (the files of the same folder)."""
    return name.endswith(PCAP_SIDECAR) and name[: -len(PCAP_SIDECAR)] + ".pcap" in names


def skip_reason(name: str) -> str:
    """Why a file found while searching is not labelled."""
    lower = name.lower()
    for suffix, reason in SKIP_REASONS.items():
        if lower.endswith(suffix):
            return reason
    return NOT_A_LOG
