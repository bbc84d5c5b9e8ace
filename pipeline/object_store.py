"""Object-store URLs (``s3://bucket/key``, any fsspec URL) as streams: one streamed GET in, multipart out.

A log on an object store is read through a seekable file (:func:`open_read`, :class:`StreamedObject`)
whose reads take the body of one GET as it arrives, ``STREAM_BUFFER`` bytes at a time, so a log is
never held whole in memory nor copied to a local file, and costs one request. A seek away from
where the stream is, or a stream broken mid-way, goes on in ranged GETs of ``READ_BLOCK`` (an
fsspec read-ahead file) from that offset. An output goes out through
:class:`ObjectWriter`: a multipart upload of ``PART_SIZE`` parts, completed by ``commit`` only,
so nothing is visible at its key until it is whole; ``abort`` aborts the upload (no object, no
pending parts). Credentials and endpoints come from the usual AWS configuration (profile,
environment, ``AWS_ENDPOINT_URL``), fsspec's (``FSSPEC_S3_*``), or the storage options a command
was given (``--storage-options``: :func:`storage_options`), which every filesystem opened here
receives; their values are never shown, an error names their keys only.
"""

from __future__ import annotations

import contextlib
import inspect
import io
import logging
from collections.abc import Iterator, Mapping
from typing import Any, BinaryIO, cast

from harpnext.errors import InputError

#: bytes fetched ahead of each ranged read, once an input is read in ranged GETs (after a seek or a
#: broken stream). Each GET costs a round trip, and some servers (moto) copy the whole object for
#: each; 32 MiB keeps a 1 GB log to 32 GETs and one block in memory (s3fs's default is 50 MiB)
READ_BLOCK = 32 * 1024 * 1024
#: bytes taken from a streamed GET's body per read (the buffer in front of :class:`StreamedObject`)
STREAM_BUFFER = 1024 * 1024
#: the part size of streamed uploads (S3 allows 10,000 parts: outputs up to 160 GiB)
PART_SIZE = 16 * 1024 * 1024

S3_HINT = 'install the object-store extra: pip install "harpnext[s3]" (fsspec, s3fs)'

#: the storage options of what this process runs now (see :func:`storage_options`)
_OPTIONS: dict[str, Any] = {}

log = logging.getLogger(__name__)


@contextlib.contextmanager
def storage_options(options: Mapping[str, Any] | None) -> Iterator[None]:
    """Within the block, every filesystem opened here gets ``options`` (fsspec keyword arguments:
    ``key``, ``secret``, ``client_kwargs``, ...); None leaves the current ones.

    Process-wide rather than an argument of each call, so that the sinks, sources and fleet stores
    opened deep inside a job get them; a fleet worker enters it with its template's options.
    """
    global _OPTIONS
    before = _OPTIONS
    if options is not None:
        _OPTIONS = dict(options)
    try:
        yield
    finally:
        _OPTIONS = before


def is_url(uri: object) -> bool:
    """True for a URL string with a scheme other than ``file://`` (``s3://bucket/key``, ``gs://``, ...)."""
    return isinstance(uri, str) and "://" in uri and not uri.startswith("file://")


def filesystem(uri: str) -> tuple[Any, str]:
    """(fsspec filesystem, path inside it) for a URL; a one-line error when fsspec is missing."""
    try:
        import fsspec
    except ImportError:
        raise InputError(f"{uri}: object stores need fsspec", hint=S3_HINT) from None
    try:
        fs, path = fsspec.core.url_to_fs(uri, **_OPTIONS)
    except ImportError as exc:
        raise InputError(f"{uri}: {exc}", hint=S3_HINT) from None
    except (TypeError, ValueError) as exc:  # the message may quote a value: name the keys only
        keys = ", ".join(sorted(_OPTIONS)) or "none"
        raise InputError(
            f"{uri}: the filesystem refused its storage options (keys: {keys}): {type(exc).__name__}"
        ) from None
    return fs, path


#: botocore's errors that mean the store is not reachable as configured (the user's to fix)
_SETUP_ERRORS = {
    "NoCredentialsError": "no credentials found",
    "PartialCredentialsError": "incomplete credentials",
    "NoRegionError": "no region configured",
    "EndpointConnectionError": "the endpoint cannot be reached",
}


def setup_error(exc: BaseException) -> InputError | None:
    """An object store's own 'not configured' error as a one-line :class:`InputError`, else None.

    botocore raises these from the first request, deep inside a job; they are a missing profile,
    region or endpoint, not a bug, so the CLI reports them as bad input (exit 1).
    """
    seen: BaseException | None = exc
    while seen is not None:
        what = _SETUP_ERRORS.get(type(seen).__name__)
        if what is not None and type(seen).__module__.startswith("botocore"):
            return InputError(
                f"object store: {what}",
                hint="set AWS_* variables or a profile, or pass --storage-options (docs/fleet.md)",
            )
        seen = seen.__cause__ or seen.__context__
    return None


def open_read(uri: str) -> BinaryIO:
    """A seekable binary file over the object at ``uri``: one streamed GET, ranged GETs after a seek."""
    fs, path = filesystem(uri)
    return cast(BinaryIO, io.BufferedReader(StreamedObject(fs, path), buffer_size=STREAM_BUFFER))


class StreamedObject(io.RawIOBase):
    """An object read front to back from the body of one GET; reads elsewhere in ranged GETs.

    A log is read once from its start, so one streamed GET serves it, where ranged reads cost one
    request per ``READ_BLOCK`` (and moto copies the whole object for each). Seeking only moves the
    position (the size comes from the store). A read at the stream's position takes the stream's
    next bytes; the stream's last delivery is kept, so a buffered reader that dropped it on a seek
    (the MCAP source reads the summary at the end, then comes back) reads it again; any other read
    (``stream_lost`` says why, once the stream is given up: broken mid-way, or no streamed reads on
    this filesystem) goes through fsspec's read-ahead file, with its retries.
    """

    def __init__(self, fs: Any, path: str) -> None:
        super().__init__()
        self._fs, self._path = fs, path
        self.size = int(fs.size(path))
        self._pos = 0
        self._stream: Any = None  # the filesystem's async streamed file, opened at the first read
        self._streamed = 0  # bytes the stream has delivered
        self._last, self._last_at = memoryview(b""), 0  # its last delivery and where that starts
        self._ranged: Any = None  # fsspec's read-ahead file, opened at the first read elsewhere
        self.stream_lost = ""  # why the stream was given up ("" while it serves)

    def readable(self) -> bool:
        return True

    def seekable(self) -> bool:
        return True

    def tell(self) -> int:
        return self._pos

    def seek(self, offset: int, whence: int = io.SEEK_SET) -> int:
        base = {io.SEEK_SET: 0, io.SEEK_CUR: self._pos, io.SEEK_END: self.size}[whence]
        if base + offset < 0:
            raise ValueError(f"negative seek position {base + offset}")
        self._pos = base + offset
        return self._pos

    def readinto(self, buffer: Any) -> int:
        if self._pos >= self.size or not len(buffer):
            return 0
        n = self._replay_into(buffer) or self._stream_into(buffer) or self._ranged_into(buffer)
        self._pos += n
        return n

    def _replay_into(self, buffer: Any) -> int:
        """The stream's last delivery from the position on, again; 0 if the position is not in it."""
        start = self._pos - self._last_at
        if not 0 <= start < len(self._last) or self._pos == self._streamed:
            return 0
        part = self._last[start : start + len(buffer)]
        buffer[: len(part)] = part
        return len(part)

    def _stream_into(self, buffer: Any) -> int:
        """The stream's next bytes into ``buffer``; 0 away from its position or once it is given up."""
        from fsspec.asyn import sync

        if self.stream_lost or self._pos != self._streamed:
            return 0
        try:
            if self._stream is None:
                self._stream = sync(self._fs.loop, self._fs.open_async, self._path, "rb")
            data = sync(self._fs.loop, self._stream.read, len(buffer))
        except (AttributeError, NotImplementedError):
            data, why = b"", "the filesystem has no streamed reads"
        except Exception as exc:  # noqa: BLE001 - a dropped connection: ranged reads resume it
            data, why = b"", f"the stream broke at byte {self._pos} ({type(exc).__name__})"
        else:
            why = f"the stream ended at byte {self._pos} of {self.size}"
        if not data:
            log.debug("%s: ranged reads from here: %s", self._path, why)
            self.stream_lost = why
            self._close_stream()
            return 0
        buffer[: len(data)] = data
        self._last, self._last_at = memoryview(data), self._streamed
        self._streamed += len(data)
        return len(data)

    def _ranged_into(self, buffer: Any) -> int:
        if self._ranged is None:
            self._ranged = self._fs.open(self._path, "rb", block_size=READ_BLOCK, cache_type="readahead")
        self._ranged.seek(self._pos)
        return int(self._ranged.readinto(buffer))

    def _close_stream(self) -> None:
        body, self._stream = getattr(self._stream, "r", None), None
        self._last = memoryview(b"")
        if body is None:
            return
        from fsspec.asyn import sync

        with contextlib.suppress(Exception):
            done = body.close()
            if inspect.isawaitable(done):
                sync(self._fs.loop, lambda: done)

    def close(self) -> None:
        if not self.closed:
            self._close_stream()
            if self._ranged is not None:
                self._ranged.close()
        super().close()


def exists(uri: str) -> bool:
    """Whether an object exists at ``uri`` (asked of the store, not of a listing cache)."""
    fs, path = filesystem(uri)
    fs.invalidate_cache(path)
    return bool(fs.exists(path))


class ObjectWriter:
    """A binary stream into the object at ``uri`` that appears only after :meth:`commit`.

    The same interface as ``harpnext.atomic.AtomicFile`` (``file``, ``commit``, ``abort``), so a
    sink writes to either. The upload is multipart: at most one part is buffered in memory.
    """

    def __init__(self, uri: str) -> None:
        fs, path = filesystem(uri)
        self.path = uri
        self.file: BinaryIO = fs.open(path, "wb", block_size=PART_SIZE, autocommit=False)
        self.done = False

    def commit(self) -> None:
        """Upload the last part and complete the upload: the object appears whole, at once."""
        self.file.close()
        self.file.commit()  # type: ignore[attr-defined]  # fsspec's buffered files have it
        self.done = True

    def abort(self) -> None:
        """Abort the upload (s3fs: ``abort_multipart_upload``): no object, no parts kept; never raises."""
        if self.done:
            return
        self.done = True
        discard = getattr(self.file, "discard", None)
        try:
            if discard is not None:
                discard()
        except Exception:  # noqa: BLE001 - the store unreachable: the fleet aborts leftovers at its start
            pass
        finally:
            self.file.closed = True  # type: ignore[misc]  # given up: closing it later must not upload
