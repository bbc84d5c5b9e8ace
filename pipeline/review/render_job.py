"""Pick scans from a labelled log and write their pictures (``harpnext render``)."""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

from harpnext.atomic import atomic_target
from harpnext.errors import InputError
from pipeline.output_guard import check_overwrite
from pipeline.review.labelled_log import LabelledFrame, LabelledLog, iter_frames, open_labelled
from pipeline.review.render import RenderOptions, png_bytes, render_scan


@dataclass
class RenderRequest:
    """What ``harpnext render`` was asked: one scan (by index or time) or every n-th, and the picture."""

    log: Path
    output: Path
    scan: int | None = None
    time_s: float | None = None
    every: int | None = None
    topic: str | None = None
    extent_m: float = 50.0
    bev_px: int = 480
    overwrite: bool = False


def frame_title(log: LabelledLog, frame: LabelledFrame) -> str:
    """``drive.mcap /lidar/points #3 log time 12.300000000 s, mean score 0.81``."""
    mean = float(frame.scores[frame.labels != 255].mean()) if (frame.labels != 255).any() else 0.0
    return (
        f"{log.path.name}  {frame.topic}  scan {frame.index}  log time {frame.log_time_ns / 1e9:.3f} s  "
        f"mean score {mean:.2f}"
    )


def frame_png(log: LabelledLog, frame: LabelledFrame, opts: RenderOptions | None = None) -> bytes:
    """The PNG of one frame."""
    image, panels = render_scan(
        frame.xyz, frame.labels, log.class_names, log.colors, frame.truth, frame_title(log, frame), opts
    )
    return png_bytes(image, panels)


def _write(path: Path, data: bytes, overwrite: bool) -> None:
    check_overwrite(path, overwrite)
    write_bytes_atomic(path, data)


def write_bytes_atomic(path: Path, data: bytes) -> None:
    """Write ``data`` to ``path`` through a temporary file renamed into place."""
    with atomic_target(path) as tmp:
        tmp.write_bytes(data)


def run_render(req: RenderRequest) -> list[Path]:
    """Render the requested scan(s); returns the PNGs written."""
    log = open_labelled(req.log)
    opts = RenderOptions(bev_px=req.bev_px, extent_m=req.extent_m)
    frames = iter_frames(log, req.topic)
    if req.every is not None:
        return _render_every(log, frames, req.every, req, opts)
    chosen, topic = _choose(frames, req)
    if chosen is None:
        what = f"scan {req.scan}" if req.scan is not None else "a labelled scan"
        raise InputError(f"{req.log}: no {what}{f' on {topic}' if topic else ''}")
    out = Path(req.output)
    if out.suffix.lower() != ".png":
        raise InputError(f"{out}: the picture is a .png")
    _write(out, frame_png(log, chosen, opts), req.overwrite)
    return [out]


def _render_every(
    log: LabelledLog, frames: Iterator[LabelledFrame], every: int, req: RenderRequest, opts: RenderOptions
) -> list[Path]:
    """Every ``every``-th scan of the first topic (or of ``req.topic``), one PNG each in the ``-o`` folder."""
    out = Path(req.output)
    if out.exists() and not out.is_dir():
        raise InputError(f"{out}: with --every, -o is a folder")
    out.mkdir(parents=True, exist_ok=True)
    written = []
    first: str | None = None
    for frame in frames:
        first = first or frame.topic
        if frame.topic != first or frame.index % every:
            continue
        path = out / f"{log.name}{frame.topic.replace('/', '_')}_{frame.log_time_ns}.png"
        _write(path, frame_png(log, frame, opts), req.overwrite)
        written.append(path)
    if not written:
        raise InputError(f"{req.log}: no labelled scans{f' on {req.topic}' if req.topic else ''}")
    return written


def _choose(frames: Iterator[LabelledFrame], req: RenderRequest) -> tuple[LabelledFrame | None, str | None]:
    """(the scan asked for, its topic): the one nearest ``req.time_s`` seconds after the topic's first
    scan, else scan ``req.scan`` (0 if unset); the topic is ``req.topic`` or the first one met."""
    topic = req.topic
    chosen: LabelledFrame | None = None
    t0: int | None = None
    best: float | None = None
    for frame in frames:
        if topic is None:
            topic = frame.topic
        if frame.topic != topic:
            continue
        if req.time_s is not None:
            t0 = frame.log_time_ns if t0 is None else t0
            gap = abs((frame.log_time_ns - t0) / 1e9 - req.time_s)
            if best is None or gap < best:
                best, chosen = gap, frame
            continue
        if frame.index == (req.scan or 0):
            return frame, topic
    return chosen, topic
