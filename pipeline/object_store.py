"""Object-store URLs (``s3://bucket/key``, any fsspec URL) as streams: ranged reads in, multipart out.

A log on an object store is read through a seekable fsspec file (:func:`open_read`): each read
beyond what is buffered fetches one ranged GET of the read plus ``READ_BLOCK`` bytes ahead, so a
log is never held whole in memory nor copied to a local file. An output goes out through
:class:`ObjectWriter`: a multipart upload of ``PART_SIZE`` parts, completed by ``commit`` only,
so nothing is visible at its key until it is whole; ``abort`` aborts the upload (no object, no
pending parts). Credentials and endpoints come from the usual AWS configuration (profile,
environment, ``AWS_ENDPOINT_URL``), fsspec's (``FSSPEC_S3_*``), or the storage options a command
was given (``--storage-options``: :func:`storage_options`), which every filesystem opened here
receives; their values are never shown, an error names their keys only.
"""

from __future__ import annotations

import contextlib
from collections.abc import Iterator, Mapping
from typing import Any, BinaryIO, cast

from harpnext.errors import InputError

#: bytes fetched ahead of each read of an object-store input (one ranged GET per block). Each GET
#: costs a round trip, and some servers (moto) copy the whole object for each; 32 MiB keeps a 1 GB
#: log to 32 GETs and one block in memory (s3fs's own default is 50 MiB)
READ_BLOCK = 32 * 1024 * 1024
#: the part size of streamed uploads (S3 allows 10,000 parts: outputs up to 160 GiB)
PART_SIZE = 16 * 1024 * 1024

S3_HINT = 'install the object-store extra: pip install "harpnext[s3]" (fsspec, s3fs)'

#: the storage options of what this process runs now (see :func:`storage_options`)
_OPTIONS: dict[str, Any] = {}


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
    """A seekable binary file over the object at ``uri``, read in ranged GETs (read-ahead cache)."""
    fs, path = filesystem(uri)
    return cast(BinaryIO, fs.open(path, "rb", block_size=READ_BLOCK, cache_type="readahead"))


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
