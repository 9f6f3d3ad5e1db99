"""Inline SVG line charts for the HTML report: no JavaScript library, no network.

A chart is a list of :class:`Series` (x, y, an optional band, a colour and a key); each series
is one ``<g class="series" data-key=...>`` so the page can show and hide it by variant.
A chart scales down with its container (it is as wide as the page allows, at most its own
width), has 5 to 10 ticks on each axis, and, without a legend, names each line at its end
(labels pushed apart so they never overlap).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from html import escape

import numpy as np

from bfc.coordinator.results import colours

PALETTE = list(colours.PALETTE)


@dataclass
class Series:
    key: str  #: what the page's toggles match (the variant's name)
    label: str
    x: np.ndarray
    y: np.ndarray
    colour: str
    low: np.ndarray | None = None
    high: np.ndarray | None = None
    width: float = 1.6
    dashed: bool = False


def thin(length: int, points: int = 300) -> np.ndarray:
    """Indices of at most ``points`` evenly spaced samples of ``length`` (always the last)."""
    if length <= points:
        return np.arange(length)
    return np.unique(np.linspace(0, length - 1, points).round().astype(int))


def _ticks(low: float, high: float, count: int = 5) -> list[float]:
    if not math.isfinite(low) or not math.isfinite(high) or high <= low:
        return [low]
    raw = (high - low) / count
    step = 10 ** math.floor(math.log10(raw))
    for factor in (1, 2, 2.5, 5, 10):
        if raw <= step * factor:
            step *= factor
            break
    first = math.ceil(low / step) * step
    return [first + k * step for k in range(int((high - first) / step + 1e-9) + 1)]


def _label(value: float) -> str:
    return f"{value:.4g}" if abs(value) < 1e5 else f"{value:.0e}"


def line_chart(series: list[Series], title: str, xlabel: str, ylabel: str, width: int = 860,
               height: int = 380, chart_id: str = "", log_y: bool = False,
               legend: bool = False, end_labels: bool | None = None) -> str:
    """The chart as an ``<svg>`` element's text; ``legend``: the series' labels on the right;
    ``end_labels`` (by default when there is no legend and 2 to 14 series): each series'
    label beside its last point."""
    if end_labels is None:
        end_labels = not legend and 2 <= len(series) <= 14
    longest = max((len(s.key) for s in series), default=0)
    label_room = min(320, 20 + int(6.2 * longest)) if end_labels else 0
    left, right, top, bottom = 62, 16 + (170 if legend else 0) + label_room, 30, 46
    plot_w, plot_h = width - left - right, height - top - bottom

    def values(s: Series) -> np.ndarray:
        parts = [s.y] + [b for b in (s.low, s.high) if b is not None]
        return np.concatenate(parts)

    every = [v for s in series for v in [values(s)] if v.size]
    data = np.concatenate(every) if every else np.array([0.0, 1.0])
    data = data[np.isfinite(data)]
    if log_y:
        data = np.log10(np.maximum(data, 1e-6))
    y_low, y_high = (float(data.min()), float(data.max())) if data.size else (0.0, 1.0)
    if not log_y:
        y_low = min(y_low, 0.0)
    if y_high <= y_low:
        y_high = y_low + 1.0
    xs = [s.x for s in series if s.x.size]
    x_low = float(min(x.min() for x in xs)) if xs else 0.0
    x_high = float(max(x.max() for x in xs)) if xs else 1.0
    if x_high <= x_low:
        x_high = x_low + 1.0

    def px(x: np.ndarray) -> np.ndarray:
        return left + (x - x_low) / (x_high - x_low) * plot_w

    def py(y: np.ndarray) -> np.ndarray:
        if log_y:
            y = np.log10(np.maximum(y, 1e-6))
        return top + plot_h - (y - y_low) / (y_high - y_low) * plot_h

    out = [f'<svg xmlns="http://www.w3.org/2000/svg" class="chart" id="{escape(chart_id)}" '
           f'viewBox="0 0 {width} {height}" style="width:100%;max-width:{width}px;height:auto" '
           'font-family="sans-serif" font-size="11">',
           f'<text x="{left}" y="18" font-size="13" font-weight="bold">{escape(title)}</text>']
    for tick in _ticks(x_low, x_high, 8):
        x = float(px(np.array(tick)))
        out.append(f'<line x1="{x:.1f}" y1="{top}" x2="{x:.1f}" y2="{top + plot_h}" '
                   f'stroke="#eee"/><text x="{x:.1f}" y="{top + plot_h + 14}" '
                   f'text-anchor="middle">{_label(tick)}</text>')
    for tick in _ticks(y_low, y_high, 8):
        shown = 10 ** tick if log_y else tick
        y = top + plot_h - (tick - y_low) / (y_high - y_low) * plot_h
        out.append(f'<line x1="{left}" y1="{y:.1f}" x2="{left + plot_w}" y2="{y:.1f}" '
                   f'stroke="#eee"/><text x="{left - 6}" y="{y + 4:.1f}" '
                   f'text-anchor="end">{_label(shown)}</text>')
    out.append(f'<rect x="{left}" y="{top}" width="{plot_w}" height="{plot_h}" fill="none" '
               'stroke="#999"/>')
    out.append(f'<text x="{left + plot_w / 2}" y="{height - 8}" text-anchor="middle">'
               f'{escape(xlabel)}</text>')
    out.append(f'<text transform="translate(14 {top + plot_h / 2}) rotate(-90)" '
               f'text-anchor="middle">{escape(ylabel)}</text>')
    for s in series:
        keep = thin(len(s.x))
        x, y = px(s.x[keep]), py(s.y[keep])
        out.append(f'<g class="series" data-key="{escape(s.key)}"><title>{escape(s.label)}'
                   '</title>')
        if s.low is not None and s.high is not None:
            high, low = py(s.high[keep]), py(s.low[keep])
            band = np.isfinite(high) & np.isfinite(low)  # no band where a point has none
            upper = " ".join(f"{a:.1f},{b:.1f}" for a, b in zip(x[band], high[band],
                                                                 strict=True))
            lower = " ".join(f"{a:.1f},{b:.1f}" for a, b in
                             zip(x[band][::-1], low[band][::-1], strict=True))
            out.append(f'<polygon points="{upper} {lower}" fill="{s.colour}" '
                       'fill-opacity="0.15" stroke="none"/>')
        finite = np.isfinite(y)
        points = " ".join(f"{a:.1f},{b:.1f}" for a, b in zip(x[finite], y[finite], strict=True))
        dash = ' stroke-dasharray="5 3"' if s.dashed else ""
        out.append(f'<polyline points="{points}" fill="none" stroke="{s.colour}" '
                   f'stroke-width="{s.width}"{dash}/></g>')
    if end_labels:
        out += _end_labels(series, px, py, left + plot_w + 6)
    if legend:
        for index, s in enumerate(series):
            y = top + 10 + 16 * index
            dash = ' stroke-dasharray="5 3"' if s.dashed else ""
            out.append(f'<g class="legend"><line x1="{left + plot_w + 10}" y1="{y}" '
                       f'x2="{left + plot_w + 30}" y2="{y}" stroke="{s.colour}" '
                       f'stroke-width="2"{dash}/><text x="{left + plot_w + 34}" y="{y + 4}">'
                       f'{escape(s.label[:26])}</text></g>')
    out.append("</svg>")
    return "\n".join(out)


def _end_labels(series: list[Series], px, py, x: float, gap: float = 12.0) -> list[str]:
    """Each series' label at the height of its last finite point, right of the plot, pushed
    apart (in end-height order) so that no two are closer than ``gap``."""
    ends = []
    for s in series:
        finite = np.flatnonzero(np.isfinite(s.y))
        if finite.size:
            ends.append([float(py(s.y[finite[-1:]])[0]), s])
    ends.sort(key=lambda end: end[0])
    for index in range(1, len(ends)):
        ends[index][0] = max(ends[index][0], ends[index - 1][0] + gap)
    return [f'<g class="series end-label" data-key="{escape(s.key)}"><text x="{x:.1f}" '
            f'y="{y + 4:.1f}" fill="{s.colour}">{escape(s.key[:48])}</text></g>'
            for y, s in ends]
