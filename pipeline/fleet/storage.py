"""Local folders and object stores (``s3://``, any fsspec URL) behind one small interface.

An MCAP input on an object store is read in place from one streamed GET, and every output (MCAP,
Parquet) is streamed out in a multipart upload visible only once complete
(``pipeline.object_store``). The inputs read by libraries that want a local path (ROS bags, pcaps,
scan files) are streamed to a local temporary folder in chunks (never held whole in memory): one
folder per worker process under one parent per run (:func:`run_temp_root`), which the driver and
each worker sweep of what killed workers left. Records are written whole (one PUT, or an atomic
rename locally).
"""

from __future__ import annotations

import contextlib
import hashlib
import os
import shutil
import socket
import tempfile
from collections.abc import Iterator
from pathlib import Path
from typing import Any

from harpnext.atomic import write_text_atomic
from pipeline.object_store import filesystem

CHUNK = 8 * 1024 * 1024  # streaming copy size of the inputs copied to a local temporary folder


def is_remote(uri: str | Path) -> bool:
    """True for a URL with a scheme other than ``file://`` (``s3://bucket/key``, ``gs://``, ...)."""
    text = str(uri)
    return "://" in text and not text.startswith("file://")


def join(root: str, rel: str) -> str:
    """``root/rel`` for a local path or a URL."""
    return root.rstrip("/") + "/" + rel.lstrip("/") if is_remote(root) else str(Path(root) / rel)


class Store:
    """A root folder, local or remote, addressed by relative ``/``-separated keys."""

    def __init__(self, root: str | Path):
        self.root = str(root)
        self.remote = is_remote(self.root)
        if self.remote:
            self.fs, self.base = filesystem(self.root)
            self.base = self.base.rstrip("/")
        else:
            self.fs, self.base = None, str(Path(self.root))

    def url(self, key: str) -> str:
        return join(self.root, key)

    def _path(self, key: str) -> str:
        return f"{self.base}/{key.lstrip('/')}" if self.remote else str(Path(self.base) / key)

    def exists(self, key: str) -> bool:
        return self.fs.exists(self._path(key)) if self.remote else Path(self._path(key)).exists()

    def read_bytes(self, key: str) -> bytes:
        if self.remote:
            return self.fs.cat_file(self._path(key))
        return Path(self._path(key)).read_bytes()

    def write_text(self, key: str, text: str) -> None:
        """Write a whole small object: one PUT remotely, write-fsync-rename locally."""
        if self.remote:
            self.fs.pipe_file(self._path(key), text.encode("utf-8"))
        else:
            write_text_atomic(self._path(key), text)

    def list(self, prefix: str) -> list[str]:
        """Keys (relative to the root) of the files under ``prefix``."""
        if self.remote:
            base = self._path(prefix)
            if not self.fs.exists(base):
                return []
            return sorted(p[len(self.base) + 1 :] for p in self.fs.find(base))
        folder = Path(self._path(prefix))
        if not folder.is_dir():
            return []
        return sorted(p.relative_to(self.base).as_posix() for p in folder.rglob("*") if p.is_file())

    def delete(self, key: str) -> None:
        if self.remote:
            if self.fs.exists(self._path(key)):
                self.fs.rm_file(self._path(key))
        else:
            Path(self._path(key)).unlink(missing_ok=True)


def download(uri: str, dest: Path) -> None:
    """Stream a remote file to ``dest`` in chunks (never whole in memory)."""
    fs, path = filesystem(uri)
    dest.parent.mkdir(parents=True, exist_ok=True)
    with fs.open(path, "rb", block_size=CHUNK) as src, open(dest, "wb") as out:
        shutil.copyfileobj(src, out, CHUNK)


#: keys per page of an S3 listing (ListObjectsV2's largest): one page is all a listing holds at a time
LIST_PAGE = 1000


def walk_remote(uri: str) -> Iterator[tuple[str, dict]]:
    """(full URL, info) of every file under a remote prefix (or the one file it names), in key order.

    On S3 the listing is streamed page by page (ListObjectsV2 returns keys in order), so a prefix
    of millions of objects is never held whole; other stores are listed by ``fs.find``.
    """
    fs, path = filesystem(uri)
    protocol = uri.split("://", 1)[0]
    if fs.isfile(path):
        yield uri, fs.info(path)
        return
    call = getattr(fs, "call_s3", None)
    if call is not None:
        for key, info in _s3_pages(call, path.rstrip("/")):
            yield f"{protocol}://{key}", info
        return
    for p, info in sorted(fs.find(path.rstrip("/"), detail=True).items()):
        if info.get("type", "file") == "file":
            yield f"{protocol}://{p}", info


def _s3_pages(call: Any, path: str) -> Iterator[tuple[str, dict]]:
    """``bucket/key`` and {size, ETag} of each object under ``path``, one ListObjectsV2 page at a time."""
    bucket, _, prefix = path.partition("/")
    kwargs = {"Bucket": bucket, "Prefix": prefix + "/" if prefix else "", "MaxKeys": LIST_PAGE}
    while True:
        page = call("list_objects_v2", **kwargs)
        for obj in page.get("Contents", []):
            if not obj["Key"].endswith("/"):  # a zero-byte "folder" object is no file
                yield f"{bucket}/{obj['Key']}", {"size": obj.get("Size", 0), "ETag": obj.get("ETag", "")}
        if not page.get("IsTruncated"):
            return
        kwargs["ContinuationToken"] = page["NextContinuationToken"]


def remote_identity(info: dict) -> str:
    """An object's identity for resume: its ETag, else its modification time."""
    for key in ("ETag", "etag", "md5Hash", "mtime", "LastModified", "last_modified"):
        if info.get(key):
            return str(info[key]).strip('"')
    return ""


def abort_stale_uploads(store: Store) -> int:
    """Abort the multipart uploads a killed writer left open under an S3 output prefix; how many.

    They are never visible as objects, but they hold storage until aborted. Other object stores
    (no multipart listing) are left as they are: 0.
    """
    call = getattr(store.fs, "call_s3", None) if store.remote else None
    if call is None:
        return 0
    bucket, _, prefix = store.base.partition("/")
    prefix = prefix.rstrip("/") + "/" if prefix else ""
    uploads = call("list_multipart_uploads", Bucket=bucket, Prefix=prefix).get("Uploads", [])
    for up in uploads:
        call("abort_multipart_upload", Bucket=bucket, Key=up["Key"], UploadId=up["UploadId"])
    return len(uploads)


def clean_stale_temps(root: Path) -> list[Path]:
    """Delete the temporary files (``.NAME.tmp-*``) that a killed writer left under ``root``."""
    removed: list[Path] = []
    if not root.is_dir():
        return removed
    for dirpath, _, files in os.walk(root):
        for name in files:
            if name.startswith(".") and ".tmp-" in name:
                p = Path(dirpath) / name
                p.unlink(missing_ok=True)
                removed.append(p)
    return removed


#: the prefix of every fleet's temporary folders (one parent per run: :func:`run_temp_root`)
TEMP_PREFIX = "harpnext-fleet-"


def run_temp_root(out_root: str) -> Path:
    """The parent of the temporary folders of the fleet writing to ``out_root``, on this machine.

    Named after the output root, so that the next run of the same fleet finds what a killed worker
    of the last one left there.
    """
    digest = hashlib.sha256(str(out_root).rstrip("/").encode()).hexdigest()[:12]
    return Path(tempfile.gettempdir()) / f"{TEMP_PREFIX}{digest}"


def worker_temp_dir(out_root: str) -> Path:
    """A new temporary folder of this process (``HOST-PID-xxxx``) under the run's parent."""
    root = run_temp_root(out_root)
    root.mkdir(parents=True, exist_ok=True)
    return Path(tempfile.mkdtemp(prefix=f"{socket.gethostname()}-{os.getpid()}-", dir=root))


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # someone else's process: alive
        return True
    return True


def sweep_run_temps(out_root: str) -> int:
    """Remove the temporary folders of this run's dead processes on this machine; how many.

    The parent goes too once it is empty. A folder of a live process (another worker on this
    machine, mid-log) and one of another machine sharing the folder are left alone.
    """
    root = run_temp_root(out_root)
    if not root.is_dir():
        return 0
    host, removed = socket.gethostname(), 0
    for child in root.iterdir():
        owner, _, rest = child.name.rpartition("-")[0].rpartition("-")
        if owner == host and rest.isdigit() and not _alive(int(rest)):
            shutil.rmtree(child, ignore_errors=True)
            removed += 1
    with contextlib.suppress(OSError):  # not empty: live workers' folders
        root.rmdir()
    return removed
