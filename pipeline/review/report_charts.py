"""Small inline SVG charts for the HTML report: no scripts, no fonts to fetch, no network."""

from __future__ import annotations

from html import escape

import numpy as np

AXIS = "#8a8f98"
GRID = "#e3e5e8"


def _svg(width: int, height: int, body: list[str], label: str) -> str:
    return (
        f'<svg width="{width}" height="{height}" '
        f'viewBox="0 0 {width} {height}" role="img" aria-label="{escape(label)}">' + "".join(body) + "</svg>"
    )


def share_bars(names: list[str], shares: list[float], colors: list[str], width: int = 520) -> str:
    """Horizontal bars, one per class, with the share written next to each."""
    row, left = 18, 170
    height = row * len(names) + 6
    body = []
    top = max(max(shares, default=0.0), 1e-9)
    for i, (n, s, c) in enumerate(zip(names, shares, colors, strict=True)):
        y = 3 + i * row
        w = (width - left - 60) * s / top
        body.append(f'<text x="{left - 6}" y="{y + 12}" font-size="12" text-anchor="end">{escape(n)}</text>')
        body.append(f'<rect x="{left}" y="{y + 2}" width="{w:.1f}" height="{row - 5}" fill="{c}"/>')
        body.append(f'<text x="{left + w + 4:.1f}" y="{y + 12}" font-size="11">{100 * s:.1f} %</text>')
    return _svg(width, height, body, "class shares")


def stacked_shares(times_s: np.ndarray, shares: np.ndarray, colors: list[str], width: int = 720) -> str:
    """Stacked areas of class shares over time: ``shares`` is (T, K) rows summing to 1."""
    height, pad = 180, 30
    body = [f'<rect x="{pad}" y="4" width="{width - pad - 6}" height="{height - pad - 4}" fill="#fafafa"/>']
    t = np.asarray(times_s, dtype=np.float64)
    if len(t) == 1:
        t = np.array([t[0], t[0] + 1.0])
        shares = np.repeat(shares, 2, axis=0)
    span = max(float(t[-1] - t[0]), 1e-9)
    xs = pad + (t - t[0]) / span * (width - pad - 6)
    ys = lambda v: 4 + (1.0 - v) * (height - pad - 4)  # noqa: E731 - a local scale
    cum = np.zeros(len(t))
    for k in range(shares.shape[1]):
        lo, hi = cum.copy(), cum + shares[:, k]
        cum = hi
        if not shares[:, k].any():
            continue
        pts = [f"{x:.1f},{ys(v):.1f}" for x, v in zip(xs, hi, strict=True)]
        pts += [f"{x:.1f},{ys(v):.1f}" for x, v in zip(xs[::-1], lo[::-1], strict=True)]
        body.append(f'<polygon points="{" ".join(pts)}" fill="{colors[k]}"/>')
    body.append(_axis_x(pad, width, height, float(t[0]), float(t[-1])))
    return _svg(width, height, body, "class shares over time")


def _axis_x(pad: int, width: int, height: int, t0: float, t1: float) -> str:
    y = height - pad + 14
    return (
        f'<text x="{pad}" y="{y}" font-size="11" fill="{AXIS}">{t0:.1f} s</text>'
        f'<text x="{width - 6}" y="{y}" font-size="11" fill="{AXIS}" text-anchor="end">{t1:.1f} s '
        "(log time)</text>"
    )


def line_chart(series: dict[str, tuple[np.ndarray, np.ndarray]], width: int = 720, lo: float = 0.0) -> str:
    """Lines of y in lo..1 over time (s), one per named series; a point per sample."""
    height, pad = 180, 34
    palette = ["#1f77b4", "#d62728", "#2ca02c", "#9467bd", "#8c564b", "#e377c2"]
    body = [f'<rect x="{pad}" y="4" width="{width - pad - 6}" height="{height - pad - 4}" fill="#fafafa"/>']
    allt = np.concatenate([np.asarray(t, np.float64) for t, _ in series.values()]) if series else np.zeros(1)
    t0, t1 = float(allt.min()), float(allt.max())
    span = max(t1 - t0, 1e-9)
    for level in (0.25, 0.5, 0.75, 1.0):
        y = 4 + (1.0 - (level - lo) / (1 - lo)) * (height - pad - 4)
        body.append(f'<line x1="{pad}" x2="{width - 6}" y1="{y:.1f}" y2="{y:.1f}" stroke="{GRID}"/>')
        body.append(
            f'<text x="{pad - 4}" y="{y + 4:.1f}" font-size="10" text-anchor="end">{level:.2f}</text>'
        )
    for i, (name, (t, v)) in enumerate(series.items()):
        c = palette[i % len(palette)]
        xs = pad + (np.asarray(t, np.float64) - t0) / span * (width - pad - 6)
        ys = 4 + (1.0 - (np.clip(v, lo, 1.0) - lo) / (1 - lo)) * (height - pad - 4)
        pts = " ".join(f"{x:.1f},{y:.1f}" for x, y in zip(xs, ys, strict=True))
        body.append(f'<polyline points="{pts}" fill="none" stroke="{c}" stroke-width="1.5"/>')
        body.extend(
            f'<circle cx="{x:.1f}" cy="{y:.1f}" r="2" fill="{c}"/>' for x, y in zip(xs, ys, strict=True)
        )
        body.append(f'<text x="{pad + 6}" y="{18 + 14 * i}" font-size="11" fill="{c}">{escape(name)}</text>')
    body.append(_axis_x(pad, width, height, t0, t1))
    return _svg(width, height, body, "mean score per scan")


def histogram(counts: np.ndarray, color: str, title: str, width: int = 170, height: int = 90) -> str:
    """One small score histogram (bins over 0..1)."""
    n = len(counts)
    top = max(int(counts.max()), 1)
    plot_h = height - 28
    bw = (width - 8) / n
    body = [f'<text x="4" y="12" font-size="11">{escape(title)}</text>']
    for i, c in enumerate(counts):
        h = plot_h * c / top
        body.append(
            f'<rect x="{4 + i * bw:.1f}" y="{16 + plot_h - h:.1f}" width="{max(bw - 1, 1):.1f}" '
            f'height="{h:.1f}" fill="{color}"/>'
        )
    body.append(f'<text x="4" y="{height - 2}" font-size="9" fill="{AXIS}">0</text>')
    body.append(
        f'<text x="{width - 4}" y="{height - 2}" font-size="9" fill="{AXIS}" text-anchor="end">1</text>'
    )
    return _svg(width, height, body, f"score histogram {title}")
