"""The paper's ablation figure and the checkpoint curve (matplotlib, Agg, no pyplot state).

Sized for a two-column paper: the ablation figure spans both columns (figure*, 7 in wide) and
stays legible at that size (8 pt text). Figures are built on ``matplotlib.figure.Figure``
directly, so importing this module never switches the process-wide pyplot backend.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np
import pandas as pd
from matplotlib.figure import Figure
from matplotlib.ticker import MaxNLocator

from ablate.report.summary import Summary

WIDTH_IN = 7.0
HEIGHT_IN = 2.5
FONT, SMALL = 8, 7  # pt: the body text size of a two-column paper, and ticks/legend
BASELINE_STYLE = {"color": "0.35", "linestyle": "--", "linewidth": 1.0}
METHOD_STYLE = {"color": "tab:red", "linestyle": ":", "linewidth": 1.2}


def _style(ax) -> None:
    """Font sizes set per axes, not via rcParams, so a report never changes global state."""
    ax.tick_params(labelsize=SMALL)
    ax.title.set_fontsize(FONT)
    ax.xaxis.label.set_fontsize(FONT)
    ax.yaxis.label.set_fontsize(FONT)
    ax.grid(axis="y", linewidth=0.3, alpha=0.5)


def ablation_figure(summary: Summary, note: str | None = None) -> Figure:
    """Top row, one panel per axis: a point per variant with its 95% interval, horizontal
    lines at the baseline's and the full method's overall success. Bottom row: each variant's
    paired Δ with its interval, filled where the (family-adjusted) verdict is resolved, hollow
    where it is not. An ablation study (variants besides the baseline and the method) shows
    Δ vs the method, with the method at 0 and the baseline's own Δ vs the method as reference
    lines: the question an ablation asks is whether removing a part hurts the full model. A
    study of the baseline and the method alone shows the method's Δ vs the baseline. ``note``
    (an interim study's progress) is printed under the panels."""
    sections = summary.sections()
    panels = []
    for axis, rows in sections:
        points = [r for r in rows if r.role == "variant"] or rows
        panels.append((axis, points))
    ablation = summary.method is not None and any(
        r.role == "variant" for _, rows in sections for r in rows
    )
    which = "delta_method" if ablation else "delta"
    with_delta = any(getattr(r, which) is not None for _, rows in panels for r in rows)
    fig = Figure(figsize=(WIDTH_IN, HEIGHT_IN * (1.8 if with_delta else 1)), layout="constrained")
    ratios = [max(len(p), 2) for _, p in panels]
    grid = fig.subplots(
        2 if with_delta else 1,
        len(panels),
        sharey="row",
        sharex="col",
        squeeze=False,
        gridspec_kw={"width_ratios": ratios},
    )
    refs = {r.role: r for _, rows in sections for r in rows if r.role in ("baseline", "method")}
    for ax, (axis, points) in zip(grid[0], panels, strict=True):
        for role, style in (("baseline", BASELINE_STYLE), ("method", METHOD_STYLE)):
            ref = refs.get(role)
            if ref is not None and ref.success.mean is not None:
                ax.axhline(ref.success.mean, label=ref.info.label, zorder=1, **style)
        for i, row in enumerate(points):
            _point(ax, i, row.mean_ci, row, filled=not row.info.imported)
        ax.set_title(axis)
    grid[0][0].set_ylabel("Success rate (%)")
    if with_delta:
        reference = (summary.method if ablation else summary.baseline) or "baseline"
        base_vs_method = (
            refs.get("baseline").delta_method if ablation and "baseline" in refs else None
        )
        for ax, (_, points) in zip(grid[1], panels, strict=True):
            ax.axhline(0.0, zorder=1, **(METHOD_STYLE if ablation else BASELINE_STYLE))
            if base_vs_method is not None:
                ax.axhline(100 * base_vs_method.interval.point, zorder=1, **BASELINE_STYLE)
            for i, row in enumerate(points):
                delta = getattr(row, which)
                if delta is not None:
                    _point(ax, i, delta.interval, row, filled=delta.verdict != "not resolved")
        grid[1][0].set_ylabel(f"Δ vs {reference} (pp)")
    for ax, (_, points) in zip(grid[-1], panels, strict=True):
        ax.set_xticks(range(len(points)))
        ax.set_xticklabels([r.info.label for r in points], rotation=30, ha="right")
        ax.set_xlim(-0.6, len(points) - 0.4)
    for ax in grid.flat:
        _style(ax)
    handles, labels = grid[0][0].get_legend_handles_labels()
    if handles:  # above the panels, so it never hides a point or an interval
        fig.legend(
            handles,
            labels,
            loc="outside upper center",
            ncols=len(handles),
            frameon=False,
            fontsize=SMALL,
        )
    if note:
        interim = any(getattr(r, "interim", False) for _, rows in panels for r in rows)
        grey = "\ngrey: an unfinished run's latest evaluation (‡ in the tables)" if interim else ""
        fig.supxlabel(note + grey, fontsize=SMALL, color="tab:red")
    return fig


def _point(ax, x: int, ci, row, filled: bool) -> None:
    """A point with its 95% interval (percent); 'missing' where there is no estimate."""
    if not np.isfinite(ci.point):
        ax.annotate(
            "no result",
            (x, 0.03),
            xycoords=("data", "axes fraction"),
            ha="center",
            fontsize=6,
            color="0.5",
        )
        return
    y = 100 * ci.point
    err = [[y - 100 * ci.low], [100 * ci.high - y]] if np.isfinite(ci.low) else None
    # grey: an unfinished run's latest evaluation stands in for the result (‡ in the tables)
    color = (
        "0.6" if getattr(row, "interim", False) else "tab:red" if row.role == "method" else "black"
    )
    ax.errorbar(
        x,
        y,
        yerr=err,
        fmt="D" if row.info.imported else "o",
        markersize=4,
        capsize=2,
        color=color,
        markerfacecolor=None if filled else "white",
        zorder=3,
    )


def checkpoint_figure(
    tidy: pd.DataFrame,
    sections: Sequence[tuple[str, Sequence[str]]],
    title: str = "",
    baseline: str | None = None,
    method: str | None = None,
    note: str | None = None,
) -> Figure:
    """Success vs epoch per variant: per seed the mean over tasks, then the mean over seeds
    with a band of +-1 sample std across seeds (no band with a single seed). Measured runs
    only: published numbers have no training history. A variant keeps its colour in every
    panel (baseline grey, method red) and one shared legend sits below the panels. ``note``
    (an interim study's progress) is printed in red under the title, on the figure itself."""
    measured = tidy[~tidy["imported"].astype(bool)] if not tidy.empty else tidy
    labels = list(dict.fromkeys(lab for _, labs in sections for lab in labs))
    cycle = iter(
        c
        for c in (
            "tab:blue",
            "tab:orange",
            "tab:green",
            "tab:purple",
            "tab:brown",
            "tab:pink",
            "tab:olive",
            "tab:cyan",
        )
        * 4
    )
    colors = {
        lab: "0.35" if lab == baseline else "tab:red" if lab == method else next(cycle)
        for lab in labels
    }
    fig = Figure(figsize=(WIDTH_IN, HEIGHT_IN), layout="constrained")
    axes = np.atleast_1d(fig.subplots(1, max(len(sections), 1), sharey=True))
    handles: dict[str, object] = {}
    for ax, (axis, labs) in zip(axes, sections, strict=False):
        for label in labs:
            runs = measured[measured["label"] == label]
            if runs.empty:
                continue
            per_seed = runs.groupby(["seed", "epoch"])["success"].mean().unstack("seed") * 100
            mean = per_seed.mean(axis=1)
            color = colors[label]
            (line,) = ax.plot(mean.index, mean.values, marker=".", markersize=3, color=color)
            handles.setdefault(label, line)
            if per_seed.shape[1] >= 2:
                std = per_seed.std(axis=1, ddof=1)
                ax.fill_between(mean.index, mean - std, mean + std, alpha=0.2, color=color)
        ax.set_title(axis)
        ax.set_xlabel("epoch")
        ax.xaxis.set_major_locator(MaxNLocator(integer=True))
    axes[0].set_ylabel("Success rate (%)")
    for ax in axes:
        _style(ax)
    shared_legend(fig, handles)
    if title:
        fig.suptitle(title, fontsize=FONT)
    if note:
        axes[0].annotate(
            note,
            (0.0, 1.0),
            xycoords="figure fraction",
            xytext=(4, -4),
            textcoords="offset points",
            va="top",
            fontsize=SMALL,
            color="tab:red",
        )
    return fig


def shared_legend(fig: Figure, handles: dict[str, object]) -> None:
    """One legend for every panel, below them (a variant keeps its colour in each panel)."""
    if handles:
        fig.legend(
            list(handles.values()),
            list(handles),
            loc="outside lower center",
            ncols=min(len(handles), 6),
            frameon=False,
            fontsize=SMALL,
        )


def save(
    fig: Figure, stem: Path, formats: Sequence[str] = ("png", "pdf"), description: str = ""
) -> list[Path]:
    """Write ``stem.<fmt>`` for every format (PNG at 300 dpi). ``description`` (checkpoint
    rule, seeds, interval method) goes into the file's metadata, so a figure separated from
    its report still says how its numbers were selected."""
    paths = []
    for fmt in formats:
        path = stem.with_suffix(f".{fmt}")
        key = "Description" if fmt == "png" else "Subject"
        meta: dict | None = (
            {"Title": stem.name, key: description} if fmt in ("png", "pdf") else None
        )
        if fmt == "pdf" and meta is not None:
            meta["CreationDate"] = None  # the same figure, the same bytes: no diff on a re-make
        fig.savefig(path, dpi=300 if fmt == "png" else None, bbox_inches="tight", metadata=meta)
        paths.append(path)
    return paths
