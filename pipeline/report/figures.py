"""The pictures of ``report.html``: matplotlib figures as small palette PNGs.

    offsets_figure(marker_offsets)                       per marker: distance from the dataset
                                                         median across subjects, flagged in red
    heatmap_figure(values (R, N), rows, columns, ...)    markers x trials (IK residual, missing
                                                         data), wrapped into panels of <= 120
    angle_panels(ranges) -> [(title, right, left)]       which coordinates a session figure shows
    AnglesFigure(panels).render(angles, curves=None)     one session: curves over time, or per
                                                         gait cycle mean +- SD when cycles exist

Figures are built with :class:`matplotlib.figure.Figure` and the Agg canvas (no pyplot,
no global state, no display), saved without metadata and quantised to a palette, so the
same data give the same bytes (``mocap qc`` rewrites an identical page) and a session's
picture stays ~10-25 kB: the page remains one file for hundreds of sessions.
"""

from __future__ import annotations

import io
import math
from collections.abc import Sequence
from typing import Any

import numpy as np
import pandas as pd
from matplotlib import colormaps, rc_context
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from matplotlib.ticker import MaxNLocator
from matplotlib.typing import RcKeyType
from PIL import Image

__all__ = [
    "png_bytes",
    "offsets_figure",
    "heatmap_figure",
    "angle_panels",
    "AnglesFigure",
    "MAX_HEATMAP_COLUMNS",
]

#: columns per heat-map panel (more columns wrap into further panels: no column is dropped)
MAX_HEATMAP_COLUMNS = 120
_DPI = 80
_PALETTE = 96
_RIGHT, _LEFT = "#c0392b", "#2471a3"
_BAD = "#d62728"
#: small fonts; labels are user data (marker, session names): never parsed as mathtext ($...$)
_FONT: dict[RcKeyType, Any] = {
    "font.size": 7,
    "axes.titlesize": 8,
    "axes.labelsize": 7,
    "text.parse_math": False,
}


def png_bytes(fig: Figure, dpi: int = _DPI) -> bytes:
    """``fig`` as PNG: no metadata, quantised to a fixed palette (deterministic bytes)."""
    FigureCanvasAgg(fig)
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=dpi, metadata={"Software": None})
    buf.seek(0)
    img = Image.open(buf).convert("RGB")
    q = img.quantize(colors=_PALETTE, method=Image.Quantize.MEDIANCUT, dither=Image.Dither.NONE)
    out = io.BytesIO()
    q.save(out, format="PNG", optimize=True)
    return out.getvalue()


def _figure(w: float, h: float) -> Figure:
    fig = Figure(figsize=(w, h), layout="constrained")
    return fig


# ------------------------------------------------------------------ marker offsets
def offsets_figure(per: pd.DataFrame, *, min_offset_mm: float | None = None) -> bytes | None:
    """Per marker (rows): each subject's distance from the dataset median (mm, the QC's
    ``marker_offsets.distance_mm``); flagged subjects red and named.  None without data."""
    if per is None or not len(per):
        return None
    df = per[np.isfinite(per["distance_mm"].to_numpy(float))]
    if not len(df):
        return None
    markers = sorted(df["marker"].astype(str).unique())
    row = {m: i for i, m in enumerate(markers)}
    y = df["marker"].astype(str).map(row).to_numpy(float)
    # deterministic jitter: the same subject always gets the same vertical offset
    jit = np.array([(hash_str(s) % 1000) / 1000.0 - 0.5 for s in df["session"].astype(str)]) * 0.5
    x = df["distance_mm"].to_numpy(float)
    flagged = df["flagged"].astype(bool).to_numpy()
    with rc_context(_FONT):
        fig = _figure(7.5, 0.9 + 0.17 * len(markers))
        ax = fig.add_subplot()
        ax.scatter(x[~flagged], (y + jit)[~flagged], s=9, c="#555555", alpha=0.55, linewidths=0)
        ax.scatter(x[flagged], (y + jit)[flagged], s=22, c=_BAD, linewidths=0, zorder=3)
        for xi, yi, s in zip(x[flagged], (y + jit)[flagged], df["session"].astype(str)[flagged]):
            ax.annotate(
                s, (xi, yi), xytext=(4, 0), textcoords="offset points", fontsize=6, color=_BAD, va="center"
            )
        if min_offset_mm is not None:
            ax.axvline(min_offset_mm, color="#999999", lw=0.8, ls=":")
        ax.set_yticks(range(len(markers)), markers, fontsize=6)
        ax.set_ylim(len(markers) - 0.5, -0.5)
        ax.set_xlim(left=0)
        ax.set_xlabel(
            "distance from the dataset median placement (mm, offset / segment scale, in the subject's size)"
        )
        ax.grid(axis="x", lw=0.4, alpha=0.5)
        n = int(df["session"].nunique())
        ax.set_title(f"Marker offsets across {n} subject(s): flagged in red")
        return png_bytes(fig)


def hash_str(s: str) -> int:
    """A stable (not per-process salted) hash of a string: FNV-1a, 32 bits."""
    h = 2166136261
    for b in s.encode("utf-8"):
        h = ((h ^ b) * 16777619) & 0xFFFFFFFF
    return h


# ------------------------------------------------------------------ heat maps
def heatmap_figure(
    values: np.ndarray,
    rows: Sequence[str],
    columns: Sequence[str],
    *,
    title: str,
    label: str,
    vmax: float,
    cmap: str = "viridis",
    highlight: float | None = None,
    groups: Sequence[str] | None = None,
) -> bytes | None:
    """``values (R, N)`` as a heat map, rows = markers, columns = trials (NaN: grey).

    More than :data:`MAX_HEATMAP_COLUMNS` columns wrap into several panels, so every
    trial keeps a column.  ``highlight``: cells at or above it get a red outline.
    ``groups (N,)``: column group names (sessions), shown as ticks when the columns
    themselves are too many to label.
    """
    values = np.asarray(values, dtype=float)
    R, N = values.shape
    if R == 0 or N == 0:
        return None
    chunks = [range(i, min(N, i + MAX_HEATMAP_COLUMNS)) for i in range(0, N, MAX_HEATMAP_COLUMNS)]
    width = min(N, MAX_HEATMAP_COLUMNS)
    label_cols = width <= 60
    cell_h = 0.13
    # wide cells for a few trials, narrower ones for many (a panel stays <= ~12 in wide)
    cell_w = min(0.22, max(0.085, 10.0 / width))
    panel_h = R * cell_h + (1.5 if label_cols else 0.7)
    with rc_context(_FONT):
        fig = _figure(max(4.5, 1.8 + cell_w * width), 0.5 + panel_h * len(chunks))
        axes = fig.subplots(len(chunks), 1, squeeze=False)[:, 0]
        cm = _cmap(cmap)
        im = None
        for ax, ch in zip(axes, chunks):
            v = values[:, ch.start : ch.stop]
            if v.shape[1] < width:  # keep the cell size of the full panels
                v = np.concatenate([v, np.full((R, width - v.shape[1]), np.nan)], axis=1)
            im = ax.imshow(
                np.ma.masked_invalid(v), aspect="auto", cmap=cm, vmin=0.0, vmax=vmax, interpolation="nearest"
            )
            if highlight is not None:
                rr, cc = np.nonzero(np.nan_to_num(v, nan=-np.inf) >= highlight)
                ax.scatter(cc, rr, s=6, marker="s", facecolors="none", edgecolors=_BAD, linewidths=0.6)
            ax.set_yticks(range(R), list(rows), fontsize=6)
            cols = [columns[k] for k in ch]
            if label_cols:
                ax.set_xticks(range(len(cols)), cols, rotation=90, fontsize=6)
            elif groups is not None:
                g = [groups[k] for k in ch]
                starts = [i for i in range(len(g)) if i == 0 or g[i] != g[i - 1]]
                step = max(1, math.ceil(len(starts) / 30))
                ax.set_xticks(starts[::step], [g[i] for i in starts[::step]], rotation=90, fontsize=6)
            else:
                ax.set_xticks([])
            ax.tick_params(length=1.5, pad=1)
        axes[0].set_title(title)
        if im is not None:
            cb = fig.colorbar(im, ax=list(axes), shrink=0.8, pad=0.01, aspect=30)
            cb.set_label(label)
            cb.ax.tick_params(labelsize=6)
        return png_bytes(fig, dpi=90)


def _cmap(name: str):
    return colormaps[name].with_extremes(bad="#dddddd")  # NaN: marker not in that trial


# ------------------------------------------------------------------ joint angles
def _side(name: str) -> tuple[str, str | None]:
    """``knee_flexion_r`` -> (``knee_flexion``, ``r``); unsided names -> (name, None)."""
    for suf, side in (("_r", "r"), ("_l", "l")):
        if name.endswith(suf):
            return name[: -len(suf)], side
    return name, None


def angle_panels(ranges: dict[str, float], n: int = 6) -> list[tuple[str, str | None, str | None]]:
    """The ``n`` panels of a session figure: ``(title, right column, left column)``.

    ``ranges``: coordinate -> typical range of motion (deg) over the dataset (rotational
    coordinates only).  Right/left pairs (``*_r`` / ``*_l``) share a panel; panels are
    ordered by the larger range, so on any model the joints that move most are shown.
    """
    groups: dict[str, dict[str | None, str]] = {}
    for c in ranges:
        base, side = _side(c)
        groups.setdefault(base, {})[side] = c
    score = {b: max(ranges[c] for c in g.values()) for b, g in groups.items()}
    order = sorted(
        (b for b in groups if np.isfinite(score[b]) and score[b] > 0), key=lambda b: (-score[b], b)
    )
    out: list[tuple[str, str | None, str | None]] = []
    for b in order[:n]:
        g = groups[b]
        if None in g and len(g) == 1:
            out.append((b, g[None], None))
        else:
            out.append((b, g.get("r"), g.get("l")))
    return out


class AnglesFigure:
    """One session's joint angles (deg), a panel per :func:`angle_panels` entry.

    The figure and its axes are built once and reused for every session (building axes is
    most of matplotlib's cost: reuse makes a session's picture ~3x cheaper), so one
    instance draws all the sessions of a report::

        fig = AnglesFigure(panels)
        png = fig.render(angles, curves=None)     # bytes, or None without data

    With ``curves`` (the gait stage's per-cycle table: ``side, used, percent,
    <joint>_deg``), each panel shows the mean +- SD over the used cycles per side against
    % of the gait cycle; otherwise every trial over time (right solid red, left dashed blue).
    """

    def __init__(self, panels: Sequence[tuple[str, str | None, str | None]]) -> None:
        self.panels = list(panels)
        self._xlabel: list[bool] = []
        cols = max(1, min(3, len(self.panels)))
        nrow = max(1, math.ceil(len(self.panels) / cols))
        h = 0.35 + 1.45 * nrow
        with rc_context(_FONT):
            self.fig = Figure(figsize=(7.5, h))
            self.axes = self.fig.subplots(nrow, cols, squeeze=False).ravel()
            self.fig.subplots_adjust(
                left=0.06, right=0.99, bottom=0.3 / h + 0.02, top=1 - 0.25 / h, wspace=0.22, hspace=0.55
            )
            bottom = set(range(max(0, len(self.panels) - cols), len(self.panels)))
            for k, (ax, (name, _, _)) in enumerate(zip(self.axes, self.panels)):
                ax.set_title(name.replace("_", " "), pad=2)
                ax.tick_params(labelsize=6, length=2, pad=1)
                # few ticks: tick labels are most of the drawing time
                ax.xaxis.set_major_locator(MaxNLocator(4))
                ax.yaxis.set_major_locator(MaxNLocator(4))
                ax.grid(lw=0.3, alpha=0.5)
                self._xlabel.append(k in bottom)
            for ax in self.axes[len(self.panels) :]:
                ax.set_visible(False)
            self.axes[0].set_ylabel("deg", labelpad=1)

    def render(self, angles: pd.DataFrame | None, *, curves: pd.DataFrame | None = None) -> bytes | None:
        if not self.panels or angles is None or not len(angles):
            return None
        use_cycles = curves is not None and len(curves) > 0
        with rc_context(_FONT):
            for ax, (name, right, left), xlabel in zip(self.axes, self.panels, self._xlabel):
                for artist in list(ax.lines) + list(ax.collections):
                    artist.remove()
                if use_cycles:
                    _cycle_panel(ax, curves, name)
                    ax.set_xlabel("% gait cycle" if xlabel else "", labelpad=1)
                else:
                    for col, color, ls in ((right, _RIGHT, "-"), (left, _LEFT, "--")):
                        if col is None or col not in angles.columns:
                            continue
                        for _, g in angles.groupby("trial", sort=True):
                            ax.plot(
                                g["time"].to_numpy(float), g[col].to_numpy(float), color=color, ls=ls, lw=0.8
                            )
                    ax.set_xlabel("time (s)" if xlabel else "", labelpad=1)
                ax.relim()
                ax.autoscale_view()
            return png_bytes(self.fig)


def _cycle_panel(ax, curves: pd.DataFrame, name: str) -> None:
    col = next((c for c in (f"{name}_deg", name) if c in curves.columns), None)
    if col is None:
        return
    used = curves[curves["used"].astype(bool)] if "used" in curves.columns else curves
    for side, color in (("right", _RIGHT), ("left", _LEFT)):
        g = used[used["side"].astype(str).str.lower().isin([side, side[0]])]
        if not len(g):
            continue
        st = g.groupby("percent", sort=True)[col].agg(["mean", "std"])
        p = st.index.to_numpy(float)
        m, sd = st["mean"].to_numpy(float), np.nan_to_num(st["std"].to_numpy(float))
        ax.fill_between(p, m - sd, m + sd, color=color, alpha=0.2, lw=0)
        ax.plot(p, m, color=color, lw=0.9)
