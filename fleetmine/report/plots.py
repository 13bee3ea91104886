"""Plots for the report, drawn with matplotlib's object API (no pyplot state) into PNG data URIs."""

from __future__ import annotations

import io
from collections.abc import Mapping, Sequence

from fleetmine.report.model import Figure, data_uri

__all__ = ["PALETTE", "bars", "histogram", "lines", "render", "stacked_steps"]

PALETTE = ("#2563eb", "#f97316", "#16a34a", "#dc2626", "#9333ea", "#0891b2", "#ca8a04", "#db2777")
KNOWN_COLOR, UNKNOWN_COLOR = "#2563eb", "#f97316"


def _figure(width: float = 5.4, height: float = 3.1):
    from matplotlib.figure import Figure as MplFigure

    # fixed margins: a layout engine (constrained / tight) would draw every figure twice
    fig = MplFigure(figsize=(width, height), dpi=110)
    fig.subplots_adjust(left=0.12, right=0.98, top=0.96, bottom=0.2)
    ax = fig.add_subplot()
    ax.spines[["top", "right"]].set_visible(False)
    ax.grid(axis="y", color="#e5e7eb", linewidth=0.8)
    ax.set_axisbelow(True)
    return fig, ax


def render(fig, caption: str, alt: str, *, wide: bool = False) -> Figure:
    """The matplotlib figure as an embedded PNG."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg

    FigureCanvasAgg(fig)
    buf = io.BytesIO()
    fig.savefig(buf, format="png", pil_kwargs={"compress_level": 3})
    return Figure(caption=caption, src=data_uri(buf.getvalue(), "image/png"), alt=alt, wide=wide)


def bars(labels: Sequence[str], values: Sequence[float], *, caption: str, ylabel: str,
         colors: Sequence[str] | None = None, annotate: bool = True) -> Figure:
    fig, ax = _figure()
    xs = range(len(labels))
    drawn = ax.bar(xs, values, color=list(colors) if colors else PALETTE[0], width=0.7)
    ax.set_xticks(list(xs), list(labels), rotation=30 if max((len(s) for s in labels), default=0) > 6 else 0,
                  ha="right" if max((len(s) for s in labels), default=0) > 6 else "center")
    ax.set_ylabel(ylabel)
    if annotate:
        ax.bar_label(drawn, fmt="%g", padding=2, fontsize=8)
    return render(fig, caption, f"bar chart: {caption}")


def histogram(values: Sequence[float], *, bins: Sequence[float] | int, caption: str, xlabel: str,
              groups: Mapping[str, Sequence[float]] | None = None) -> Figure:
    """A histogram of ``values`` (or, with ``groups``, stacked per group)."""
    import numpy as np

    fig, ax = _figure()
    # np.histogram + stairs: one filled outline per group (ax.hist draws a patch per bin, ~5x slower)
    named = groups or {"": values}
    base = None
    for i, (name, vals) in enumerate(named.items()):
        counts, edges = np.histogram(np.asarray(list(vals), dtype=float), bins=bins)
        bottom = np.zeros(len(counts)) if base is None else base
        color = KNOWN_COLOR if name == "known" else UNKNOWN_COLOR if name == "unknown" else PALETTE[i % len(PALETTE)]
        ax.stairs(bottom + counts, edges, baseline=bottom, fill=True, color=color, label=name or None)
        base = bottom + counts
    if groups:
        ax.legend(frameon=False)
    ax.set_xlabel(xlabel)
    ax.set_ylabel("tracks")
    return render(fig, caption, f"histogram: {caption}")


def lines(series: Mapping[str, tuple[Sequence[float], Sequence[float]]], *, caption: str, xlabel: str,
          ylabel: str, ylim: tuple[float, float] | None = None, markers: bool = True,
          xticks: Sequence[str] | None = None) -> Figure:
    fig, ax = _figure()
    for i, (name, (xs, ys)) in enumerate(series.items()):
        ax.plot(list(xs), list(ys), marker="o" if markers else None, label=name, color=PALETTE[i % len(PALETTE)],
                linewidth=1.8, markersize=4)
    if xticks is not None:
        ax.set_xticks(range(len(xticks)), list(xticks))
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    if ylim is not None:
        ax.set_ylim(*ylim)
    if len(series) > 1:
        ax.legend(frameon=False, fontsize=8)
    return render(fig, caption, f"line plot: {caption}")


def stacked_steps(times: Sequence[float], layers: Mapping[str, Sequence[float]], *, caption: str,
                  xlabel: str, ylabel: str, colors: Mapping[str, str]) -> Figure:
    fig, ax = _figure(6.0, 3.1)
    ax.stackplot(list(times), *[list(v) for v in layers.values()], labels=list(layers), step="post",
                 colors=[colors.get(k, PALETTE[i]) for i, k in enumerate(layers)], alpha=0.85)
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    ax.legend(frameon=False, fontsize=8, loc="upper left")
    return render(fig, caption, f"stacked area chart: {caption}")
