"""``open_sink``: the sink for an output format, built from the source it copies and the labels it writes.

MCAP (every record copied, labelled clouds beside their source messages), Parquet (one row per
labelled scan) or one of the benchmark folder layouts (:data:`pipeline.sinks.base.FOLDER_FORMATS`).
pyarrow and the folder sinks are imported only when their format is asked for.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from pathlib import Path
from typing import TYPE_CHECKING

from harpnext import __version__
from harpnext.data.labelsets import get_labelset
from pipeline.pointcloud.colors import color_table
from pipeline.sinks.base import FOLDER_FORMATS, Sink
from pipeline.sinks.folder_sinks import open_folder_sink, pose_lookup
from pipeline.sinks.mcap_sink import McapSink, labelled_suffix
from pipeline.sources.base import Source
from pipeline.sources.mcap_source import McapSource

if TYPE_CHECKING:
    from pipeline.tf.messages import TfPoses


def copies_chunks(format: str, source: Source) -> bool:
    """Whether the sink copies the input's chunks whole, ids kept: an MCAP written from an MCAP.

    The source is then read with ``records(chunks=True)``, so that the chunks reach the sink.
    """
    return format == "mcap" and isinstance(source, McapSource)


def open_sink(
    output: str | Path,
    *,
    format: str,
    source: Source,
    labelset: str,
    class_names: Sequence[str],
    overwrite: bool = False,
    compression: str = "zstd",
    compression_level: int | None = None,
    compress_threads: int | None = None,
    labelled_topic_suffix: str = "/labelled",
    color: bool = True,
    dataset: str | None = None,
    extra_metadata: dict[str, str] | None = None,
    read_tf: Callable[[], TfPoses | None] | None = None,
) -> Sink:
    """The sink writing ``format`` (see :data:`pipeline.sinks.base.FORMATS`) at ``output``.

    ``labelset``, ``class_names``: what the labels mean (the folder layouts check the labelset).
    MCAP: ``compress_threads`` (0: compress inline; None: on threads of the writer's own),
    ``labelled_topic_suffix`` names the labelled topics, ``color`` adds class colours to them.
    Parquet: ``dataset`` fills the rows' dataset column (None: the source's file stem),
    ``extra_metadata`` goes into the file's schema metadata; ``read_tf`` reads the log's
    TF into the pose lookup of each row (called only here, before the file is created).
    ``compression``/``compression_level`` apply to MCAP chunks and Parquet pages.
    """
    if format in FOLDER_FORMATS:
        return open_folder_sink(format, Path(output), source=source, labelset=labelset, overwrite=overwrite)
    if format == "mcap":
        whole = copies_chunks(format, source)
        return McapSink(
            output,
            profile=source.profile,
            library=f"harpnext {__version__}",
            compression=compression,
            compression_level=compression_level,
            compress_threads=compress_threads,
            overwrite=overwrite,
            topic_name=labelled_suffix(labelled_topic_suffix),
            color_table=color_table(get_labelset(labelset).colors) if color else None,
            keep_ids=whole,
            reserved_ids=_summary_ids(source) if whole else (frozenset(), frozenset()),
        )
    from pipeline.sinks.parquet_sink import ParquetSink  # pyarrow: only for Parquet output

    return ParquetSink(
        output,
        dataset=Path(source.path).stem if dataset is None else dataset,
        labelset=labelset,
        class_names=tuple(class_names),
        extra_metadata=extra_metadata,
        overwrite=overwrite,
        compression=compression,
        compression_level=compression_level,
        pose_for=pose_lookup(source, read_tf() if read_tf is not None else None),
    )


def _summary_ids(source: Source) -> tuple[frozenset[int], frozenset[int]]:
    """The schema and channel ids of an MCAP source's summary, which the sink keeps free."""
    assert isinstance(source, McapSource)
    return source.summary_ids()
