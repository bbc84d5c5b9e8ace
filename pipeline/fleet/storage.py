"""Local folders and object stores (``s3://``, any fsspec URL) behind one small interface.

Inputs on an object store are streamed to a local temporary file in chunks (never held whole in
memory); outputs are written locally, then uploaded. An upload goes through one fsspec file object:
a small file is one PUT, a large one a multipart upload that becomes visible only when it
completes; on any failure the upload is discarded (multipart aborted), so nothing partial is ever
visible at the output key. Records are written whole (one PUT, or an atomic rename locally).
"""

from __future__ import annotations

import os
import shutil
from collections.abc import Iterator
from pathlib import Path
from typing import Any

from harpnext.atomic import write_text_atomic
from harpnext.errors import InputError

CHUNK = 8 * 1024 * 1024  # streaming copy size, and the multipart part size of uploads

S3_HINT = 'install the object-store extra: pip install "harpnext[s3]" (fsspec, s3fs)'


def is_remote(uri: str | Path) -> bool:
    """True for a URL with a scheme other than ``file://`` (``s3://bucket/key``, ``gs://``, ...)."""
    text = str(uri)
    return "://" in text and not text.startswith("file://")


def filesystem(uri: str) -> tuple[Any, str]:
    """(fsspec filesystem, path inside it) for a remote URL; a one-line error when fsspec is missing."""
    try:
        import fsspec
    except ImportError:
        raise InputError(f"{uri}: object stores need fsspec", hint=S3_HINT) from None
    try:
        fs, path = fsspec.core.url_to_fs(uri)
    except ImportError as exc:
        raise InputError(f"{uri}: {exc}", hint=S3_HINT) from None
    return fs, path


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

    def upload(self, local: Path, key: str) -> None:
        """Copy a finished local file to ``key``; nothing appears there unless the whole copy succeeds."""
        if not self.remote:
            raise ValueError("upload() is for remote stores; local outputs are written in place")
        upload_file(self.fs, local, self._path(key))


def upload_file(fs: Any, local: Path, path: str) -> None:
    """Stream ``local`` into ``path`` on ``fs``; on failure discard the upload and re-raise."""
    with open(local, "rb") as src:
        dst = fs.open(path, "wb", block_size=max(CHUNK, 5 * 1024 * 1024))
        try:
            for chunk in iter(lambda: src.read(CHUNK), b""):
                dst.write(chunk)
            dst.close()  # the object appears here, whole (one PUT, or the multipart completion)
        except BaseException:
            discard = getattr(dst, "discard", None)
            if discard is not None:
                discard()  # s3fs: abort the multipart upload; nothing becomes visible
            dst.closed = True  # the upload is given up: closing it later must not try again
            raise


def download(uri: str, dest: Path) -> None:
    """Stream a remote file to ``dest`` in chunks (never whole in memory)."""
    fs, path = filesystem(uri)
    dest.parent.mkdir(parents=True, exist_ok=True)
    with fs.open(path, "rb", block_size=CHUNK) as src, open(dest, "wb") as out:
        shutil.copyfileobj(src, out, CHUNK)


def walk_remote(uri: str) -> Iterator[tuple[str, dict]]:
    """(full URL, info) of every file under a remote prefix (or the one file it names)."""
    fs, path = filesystem(uri)
    protocol = uri.split("://", 1)[0]
    if fs.isfile(path):
        yield uri, fs.info(path)
        return
    for p, info in sorted(fs.find(path.rstrip("/"), detail=True).items()):
        if info.get("type", "file") == "file":
            yield f"{protocol}://{p}", info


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
