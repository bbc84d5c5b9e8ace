"""``harpnext report``: one self-contained HTML page about a labelled log or a fleet output.

For a labelled log (MCAP or Parquet): the run's facts (from the ``harpnext`` metadata record),
class shares overall and over time per topic, a score histogram per class, the mean score per scan
over time, the scans to review first (lowest mean score) with their pictures, and the paper's
Table II row (per-class IoU, mIoU) when the log carries ``<topic>/ground_truth``. For a fleet output
folder (``OUT/_harpnext/report.json``): the per-log table and the failures.

Everything is inline (CSS, SVG charts, PNGs as ``data:`` URIs): the page opens offline, from a
mail attachment or a CI artefact. The log is read once; only the scans to review are kept.
"""

from __future__ import annotations

import base64
import heapq
import json
from dataclasses import dataclass, field
from html import escape
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from harpnext.data.labelsets import IGNORE_INDEX
from harpnext.errors import InputError
from pipeline.fleet.layout import REPORT
from pipeline.label.uncertainty import scan_uncertainty
from pipeline.pointcloud.colors import IGNORE_COLOR, hex_color
from pipeline.review import report_charts as charts
from pipeline.review.labelled_log import LabelledFrame, LabelledLog, iter_frames, open_labelled
from pipeline.review.render import RenderOptions
from pipeline.review.render_job import frame_png

if TYPE_CHECKING:
    from harpnext.evaluation.evaluate import EvaluationReport

BINS = 20
MAX_POINTS = 300  # samples per time chart
FLEET_REPORT = Path(REPORT)
CSS = """
body{font:14px/1.45 system-ui,-apple-system,"Segoe UI",sans-serif;margin:24px auto;max-width:1200px;
color:#1d2026;padding:0 16px}
h1{font-size:22px;margin:0 0 4px}h2{font-size:17px;margin:28px 0 8px;border-bottom:1px solid #ddd}
h3{font-size:14px;margin:14px 0 6px}table{border-collapse:collapse;margin:6px 0}
td,th{border:1px solid #dde;padding:3px 8px;text-align:left;vertical-align:top}th{background:#f3f4f6}
td.num{text-align:right;font-variant-numeric:tabular-nums}code{font-size:12px}
.grid{display:flex;flex-wrap:wrap;gap:6px}.muted{color:#6b7280}.bad{color:#b91c1c}
img{max-width:100%;height:auto;border:1px solid #ccc;display:block;margin:4px 0 14px}
.wide{overflow-x:auto}.wide table{font-size:12px}
.sw{display:inline-block;width:10px;height:10px;margin-right:4px;vertical-align:middle}
"""


@dataclass
class _TopicStats:
    times_ns: list[int] = field(default_factory=list)
    counts: list[np.ndarray] = field(default_factory=list)  # (C + 1,) int32 per scan: classes, then ignored
    mean_scores: list[float] = field(default_factory=list)
    low_shares: list[float] = field(default_factory=list)


@dataclass
class LogStats:
    """What one pass over a labelled log gathers for its report."""

    log: LabelledLog
    topics: dict[str, _TopicStats] = field(default_factory=dict)
    hist: np.ndarray = field(default_factory=lambda: np.zeros((256, BINS), dtype=np.int64))
    review: list[tuple[float, float, LabelledFrame]] = field(default_factory=list)  # lowest mean first
    evaluation: EvaluationReport | None = None  # when the log carries ground truth
    scans: int = 0
    points: int = 0


def collect(log: LabelledLog, review: int = 5, threshold: float = 0.5) -> LogStats:
    """One pass: per-scan class counts and scores, histograms, the truth's confusion, review heap."""
    from harpnext.evaluation.evaluate import ScoreAccumulator

    stats = LogStats(log)
    acc = ScoreAccumulator(len(log.class_names), log.class_names, IGNORE_INDEX)
    heap: list[tuple[float, int, float, LabelledFrame]] = []  # (-mean, -seq, low, frame), a max-heap
    for seq, f in enumerate(iter_frames(log)):
        t = stats.topics.setdefault(f.topic, _TopicStats())
        full = np.bincount(f.labels, minlength=256)
        counts = np.append(full[: len(log.class_names)], full[IGNORE_INDEX]).astype(np.int32)
        mean, low = scan_uncertainty(f.labels, f.scores, threshold)
        t.times_ns.append(f.log_time_ns)
        t.counts.append(counts)
        t.mean_scores.append(mean)
        t.low_shares.append(low)
        bins = np.clip((np.nan_to_num(f.scores) * BINS).astype(np.int64), 0, BINS - 1)
        stats.hist += np.bincount(f.labels.astype(np.int64) * BINS + bins, minlength=256 * BINS).reshape(
            256, BINS
        )
        if f.truth is not None:
            acc.add(f.truth, f.labels)
        stats.scans += 1
        stats.points += len(f.labels)
        if review > 0:
            item = (-mean, -seq, low, f)
            if len(heap) < review:
                heapq.heappush(heap, item)
            elif item[:2] > heap[0][:2]:
                heapq.heapreplace(heap, item)
    stats.review = [(-m, low, f) for m, _, low, f in sorted(heap, key=lambda i: (-i[0], -i[1]))]
    if acc.scans:
        stats.evaluation = acc.report(str(log.path), 0.0)
    return stats


def _img(png: bytes, alt: str) -> str:
    data = base64.b64encode(png).decode("ascii")
    return f'<img alt="{escape(alt)}" src="data:image/png;base64,{data}">'


def _table(headers: list[str] | None, rows: list[list], num: set[int] | None = None) -> str:
    num = num or set()
    head = "<tr>" + "".join(f"<th>{escape(h)}</th>" for h in headers) + "</tr>" if headers else ""
    body = "".join(
        "<tr>"
        + "".join(f'<td class="num">{c}</td>' if i in num else f"<td>{c}</td>" for i, c in enumerate(row))
        + "</tr>"
        for row in rows
    )
    return f"<table>{head}{body}</table>"


def _page(title: str, body: list[str]) -> str:
    return (
        '<!doctype html><html lang="en"><head><meta charset="utf-8">'
        f"<title>{escape(title)}</title><style>{CSS}</style></head><body>"
        + "".join(body)
        + "</body></html>\n"
    )


def _facts(log: LabelledLog, stats: LogStats) -> str:
    f = log.facts
    rows = [
        ("log", log.path.name),
        ("source", f.get("source", "")),
        ("harpnext version", f.get("version", "")),
        ("weights", f.get("weights", "")),
        ("weights sha256", f"<code>{escape(f.get('weights_sha256', ''))}</code>"),
        ("preset", f.get("preset", "")),
        ("label set", f.get("labelset", "")),
        ("device", f.get("device", "") or '<span class="muted">not recorded</span>'),
        ("precision", f.get("precision", "") or '<span class="muted">not recorded</span>'),
        ("scans / points", f"{stats.scans:,} / {stats.points:,}"),
        ("topics", ", ".join(escape(t) for t in stats.topics)),
    ]
    if f.get("salvaged_at"):
        rows.append(("salvaged at", f'<span class="bad">{escape(f["salvaged_at"])}</span>'))
    return _table(None, [[escape(k), v if "<" in str(v) else escape(str(v))] for k, v in rows])


def _class_colors(log: LabelledLog) -> tuple[list[str], list[str]]:
    names = [*log.class_names, "ignored"]
    colors = [hex_color(c) for c in log.colors] + [hex_color(IGNORE_COLOR)]
    return names, colors


def _shares_section(log: LabelledLog, stats: LogStats) -> list[str]:
    names, colors = _class_colors(log)
    out = ["<h2>Class shares</h2>"]
    for topic, t in stats.topics.items():
        counts = np.stack(t.counts).astype(np.float64)  # (scans, C+1)
        total = counts.sum(axis=0)
        shares = total / max(total.sum(), 1.0)
        keep = [i for i in range(len(names)) if total[i] > 0]
        out.append(f"<h3>{escape(topic)}: overall</h3>")
        out.append(
            charts.share_bars(
                [names[i] for i in keep], [float(shares[i]) for i in keep], [colors[i] for i in keep]
            )
        )
        per_scan = counts / np.maximum(counts.sum(axis=1, keepdims=True), 1.0)
        times = (np.asarray(t.times_ns, np.float64) - min(t.times_ns)) / 1e9
        bt, bshares = _binned(times, per_scan)
        out.append(f"<h3>{escape(topic)}: over time</h3>")
        out.append(charts.stacked_shares(bt, bshares, colors))
    return out


def _binned(
    times: np.ndarray, values: np.ndarray, max_bins: int = MAX_POINTS
) -> tuple[np.ndarray, np.ndarray]:
    """Time-sorted (times, rows of values), averaged into at most ``max_bins`` equal-count bins so an
    hour-long log still draws a small chart."""
    order = np.argsort(times, kind="stable")
    times, values = times[order], values[order]
    if len(times) <= max_bins:
        return times, values
    edges = np.linspace(0, len(times), max_bins + 1).astype(np.int64)
    sums = np.add.reduceat(values, edges[:-1], axis=0)
    sizes = np.diff(edges)[:, None]
    return np.add.reduceat(times, edges[:-1]) / sizes[:, 0], sums / sizes


def _scores_section(log: LabelledLog, stats: LogStats) -> list[str]:
    _, colors = _class_colors(log)
    out = ["<h2>Mean score per scan</h2>"]
    t_min = min((min(t.times_ns) for t in stats.topics.values()), default=0)
    series = {
        topic: _binned((np.asarray(t.times_ns, np.float64) - t_min) / 1e9, np.asarray(t.mean_scores)[:, None])
        for topic, t in stats.topics.items()
    }
    series = {k: (t, v[:, 0]) for k, (t, v) in series.items()}
    out.append(charts.line_chart(series))
    out.append('<h2>Score histogram per class</h2><div class="grid">')
    for i, name in enumerate(log.class_names):
        n = int(stats.hist[i].sum())
        if n:
            out.append(charts.histogram(stats.hist[i], colors[i], f"{name} ({n:,})"))
    out.append("</div>")
    return out


def _review_section(log: LabelledLog, stats: LogStats, opts: RenderOptions) -> list[str]:
    out = ["<h2>Scans to review first</h2>"]
    if not stats.review:
        return [*out, '<p class="muted">none</p>']
    out.append(
        '<p class="muted">lowest mean score first; hand them to annotators with '
        "<code>harpnext export LOG --to segments --review K -o DIR</code></p>"
    )
    rows = [
        [
            str(i + 1),
            escape(f.topic),
            str(f.index),
            f"{f.log_time_ns / 1e9:.3f}",
            f"{m:.3f}",
            f"{100 * low:.1f} %",
        ]
        for i, (m, low, f) in enumerate(stats.review)
    ]
    out.append(
        _table(["#", "topic", "scan", "log time (s)", "mean score", "below threshold"], rows, {0, 2, 3, 4, 5})
    )
    for i, (m, _, f) in enumerate(stats.review):
        out.append(f"<h3>{i + 1}. {escape(f.topic)} scan {f.index} (mean score {m:.3f})</h3>")
        out.append(_img(frame_png(log, f, opts), f"{f.topic} scan {f.index}"))
    return out


def _evaluation_section(stats: LogStats) -> list[str]:
    ev = stats.evaluation
    if ev is None:
        return []
    s = ev.scores
    pct = lambda v: "-" if v is None else f"{100 * v:.1f}"  # noqa: E731 - a local formatter
    headers = ["method", "mIoU", *s.class_names]
    row = ["HARP-NeXt (this log)", pct(s.miou), *(pct(v) for v in s.iou)]
    return [
        "<h2>Evaluation against ground truth (Table II row)</h2>",
        f'<p class="muted">{ev.scans} scans, {s.points:,} points scored; IoU in %, '
        f"'-' = class absent from truth and prediction; overall accuracy {pct(s.oacc)} %</p>",
        '<div class="wide">' + _table(headers, [row], set(range(1, len(headers)))) + "</div>",
    ]


def log_report_html(
    path: str | Path, *, review: int = 5, threshold: float = 0.5, render_px: int = 320
) -> str:
    """The report page of one labelled log."""
    log = open_labelled(path)
    stats = collect(log, review, threshold)
    if stats.scans == 0:
        raise InputError(f"{path}: no labelled scans to report on")
    opts = RenderOptions(bev_px=render_px, range_w=640)
    body = [
        f"<h1>harpnext report: {escape(log.path.name)}</h1>",
        f'<p class="muted">{stats.scans:,} labelled scans on {len(stats.topics)} topic(s)</p>',
        "<h2>Run</h2>",
        _facts(log, stats),
        *_evaluation_section(stats),
        *_shares_section(log, stats),
        *_scores_section(log, stats),
        *_review_section(log, stats, opts),
    ]
    return _page(f"harpnext report: {log.path.name}", body)


def read_fleet_report(folder: str | Path) -> dict:
    """``FOLDER/_harpnext/report.json`` as a dict with at least ``inputs`` (a list of dicts)."""
    p = Path(folder) / FLEET_REPORT
    try:
        data = json.loads(p.read_text(encoding="utf-8"))
    except (OSError, ValueError) as exc:
        raise InputError(f"{p}: not a readable fleet report ({exc})") from None
    if not isinstance(data, dict):
        raise InputError(f"{p}: not a fleet report (expected a JSON object)")
    inputs = data.get("inputs")
    data["inputs"] = [r for r in inputs if isinstance(r, dict)] if isinstance(inputs, list) else []
    return data


_OK = {"done", "skipped", "ok", "labelled"}


def number_text(v: float) -> str:
    """A figure rounded for reading: thousands grouped, 2 decimals from 1 up, 3 significant below 1."""
    if v != v or v in (float("inf"), float("-inf")):
        return str(v)
    if abs(v) >= 1000:
        return f"{v:,.0f}"
    if abs(v) >= 1:
        return f"{v:.2f}"
    return f"{v:.3g}"


def cell_html(v: object) -> str:
    """One value of the fleet report as table-cell HTML: a dict as a key/value table, a list of
    dicts as a table, other lists comma-separated, floats rounded (``number_text``), text escaped."""
    if isinstance(v, dict):
        return _table(None, [[escape(str(k)), cell_html(x)] for k, x in v.items()]) if v else ""
    if isinstance(v, list | tuple):
        if v and all(isinstance(x, dict) for x in v):
            keys = list(dict.fromkeys(k for x in v for k in x))
            return _table(keys, [[cell_html(x.get(k)) for k in keys] for x in v])
        return ", ".join(cell_html(x) for x in v)
    if isinstance(v, float):
        return number_text(v)
    return "" if v is None else escape(str(v))


def _failures_section(failed: list[dict]) -> list[str]:
    """The failed inputs with their status and error, or "none"."""
    out = [f"<h2>Failures ({len(failed)})</h2>"]
    if not failed:
        return [*out, '<p class="muted">none</p>']
    rows = [
        [
            cell_html(r.get("input", "")),
            f'<span class="bad">{cell_html(r.get("status", ""))}</span>',
            cell_html(r.get("error") or ""),
        ]
        for r in failed
    ]
    return [*out, _table(["input", "status", "error"], rows)]


def _fleet_summary(data: dict) -> list[str]:
    """The run's facts, the totals and the workers' speeds, as tables."""
    out = []
    run, totals, workers = data.get("run"), data.get("totals"), data.get("workers")
    if isinstance(run, dict) and run:
        out += ["<h2>Run</h2>", cell_html(run)]
    if isinstance(totals, dict) and totals:
        out += ["<h2>Totals</h2>", _table(list(map(str, totals)), [[cell_html(v) for v in totals.values()]])]
    if isinstance(workers, list) and workers and all(isinstance(w, dict) for w in workers):
        out += ["<h2>Workers</h2>", cell_html(workers)]
    return out


def fleet_report_html(folder: str | Path) -> str:
    """The report page of a fleet output folder: totals, per-log table, failures, review list."""
    data = read_fleet_report(folder)
    inputs = data["inputs"]
    cols = ["input", "status", "output", "scans", "points", "seconds", "worker", "device", "attempts"]
    rows = [[cell_html(r.get(c)) for c in cols] for r in inputs]
    failed = [r for r in inputs if str(r.get("status", "")).lower() not in _OK or r.get("error")]
    body = [f"<h1>harpnext fleet report: {escape(Path(folder).resolve().name)}</h1>", *_fleet_summary(data)]
    body += [f"<h2>Logs ({len(inputs)})</h2>", _table(cols, rows, {3, 4, 5, 8}), *_failures_section(failed)]
    shares = data.get("class_shares")
    if isinstance(shares, dict) and shares:
        vals = {str(k): float(v) for k, v in shares.items() if isinstance(v, int | float) and v > 0}
        body += [
            "<h2>Class shares (all logs)</h2>",
            charts.share_bars(list(vals), list(vals.values()), ["#4b7bec"] * len(vals)),
        ]
    review = data.get("review_first")
    if isinstance(review, list) and review:
        keys = ["log", "topic", "log_time_ns", "mean_score"]
        body += [
            "<h2>Scans to review first</h2>",
            _table(keys, [[cell_html(r.get(k, "")) for k in keys] for r in review if isinstance(r, dict)]),
        ]
    return _page(f"harpnext fleet report: {Path(folder).name}", body)


def is_fleet_output(path: str | Path) -> bool:
    return Path(path).is_dir() and (Path(path) / FLEET_REPORT).is_file()


def report_html(path: str | Path, *, review: int = 5, threshold: float = 0.5) -> str:
    """The page for a labelled log or a fleet output folder."""
    p = Path(path)
    if p.is_dir():
        if not is_fleet_output(p):
            raise InputError(f"{p}: a folder but not a fleet output (no {FLEET_REPORT})")
        return fleet_report_html(p)
    return log_report_html(p, review=review, threshold=threshold)
