"""Quirks of real ROS 2 bags' metadata, worked around without touching the input.

Some recorders write ``serialization_format: ""``; the ROS 2 tools read such topics as CDR, but
rosbags refuses them. rosbags reads ``metadata.yaml`` from the bag folder, so the fix is a shadow
folder: a corrected copy of ``metadata.yaml`` beside symlinks to the bag's own storage files. The
input folder is never written to.

The same recorders leave the field empty in the storage file too (the sqlite3 ``topics`` table).
rosbags >= 0.11 pairs each storage connection with a ``metadata.yaml`` connection by topic, type
*and* serialization format, so an empty format there drops the topic's messages without a word;
:func:`read_empty_storage_formats_as_cdr` corrects the open reader's storage connections in memory.
rosbags 0.9 and 0.10 pair them by topic alone and keep no per-storage connections to correct.
"""

from __future__ import annotations

import shutil
import tempfile
from pathlib import Path, PurePath
from typing import Any


def _load(path: Path) -> dict | None:
    from ruamel.yaml import YAML, YAMLError

    try:
        data = YAML(typ="safe").load(path.read_text())
    except (OSError, YAMLError, UnicodeDecodeError, ValueError):
        return None  # rosbags reports an unreadable metadata.yaml itself
    return data if isinstance(data, dict) else None


def shadow_if_quirky(folder: Path) -> tuple[Path | None, list[str]]:
    """(a shadow folder to open instead, notes), or (None, []) when the bag needs no fix.

    The caller removes the shadow folder (``shutil.rmtree``) once the bag is closed.
    """
    from ruamel.yaml import YAML

    meta = _load(folder / "metadata.yaml")
    info = meta.get("rosbag2_bagfile_information") if meta else None
    if not isinstance(info, dict) or not isinstance(info.get("topics_with_message_count"), list):
        return None, []
    empty = []
    for entry in info["topics_with_message_count"]:
        topic = entry.get("topic_metadata") if isinstance(entry, dict) else None
        if isinstance(topic, dict) and topic.get("serialization_format") in ("", None):
            topic["serialization_format"] = "cdr"
            empty.append(str(topic.get("name", "?")))
    if not empty:
        return None, []
    shadow = Path(tempfile.mkdtemp(prefix="harpnext-bag-"))
    try:
        with open(shadow / "metadata.yaml", "w") as fh:
            YAML(typ="safe").dump(meta, fh)
        for name in info.get("relative_file_paths") or []:
            src = folder / PurePath(str(name)).name
            if src.exists():
                (shadow / src.name).symlink_to(src.resolve())
    except BaseException:
        shutil.rmtree(shadow, ignore_errors=True)
        raise
    note = (
        f"{folder}: metadata.yaml gives no serialization_format for {len(empty)} topic(s) "
        f"({', '.join(empty[:4])}{' ...' if len(empty) > 4 else ''}); read as cdr, as the ROS 2 tools do"
    )
    return shadow, [note]


def read_empty_storage_formats_as_cdr(reader: Any) -> list[str]:
    """Topics whose storage connections give no serialization_format, now read as cdr (in memory).

    ``reader``: an open ``rosbags.rosbag2.Reader``. The connections of its folder reader's storages
    (``reader.storage.storages``, rosbags >= 0.11) are replaced with copies whose format is 'cdr', so
    that they pair with the ``metadata.yaml`` connections again; the storage files are not touched.
    """
    topics: list[str] = []
    for storage in getattr(getattr(reader, "storage", None), "storages", None) or []:
        conns = getattr(storage, "connections", None)
        if not isinstance(conns, list):
            continue
        for i, conn in enumerate(conns):
            ext: Any = getattr(conn, "ext", None)
            if getattr(ext, "serialization_format", "cdr") in ("", None) and hasattr(ext, "_replace"):
                conns[i] = conn._replace(ext=ext._replace(serialization_format="cdr"))
                topics.append(str(conn.topic))
    return topics


def storage_note(folder: Path, topics: list[str]) -> str:
    """The note for :func:`read_empty_storage_formats_as_cdr`'s topics."""
    names = ", ".join(sorted(set(topics))[:4]) + (" ..." if len(set(topics)) > 4 else "")
    return (
        f"{folder}: the storage file gives no serialization_format for {len(set(topics))} topic(s) "
        f"({names}); read as cdr, as the ROS 2 tools do"
    )
