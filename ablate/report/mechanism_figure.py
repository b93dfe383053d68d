"""mechanism.png: the mechanism probe's values against the epoch, one panel per quantity.

Per variant the mean over its seeds at each evaluated epoch (band: +-1 sample std across seeds
from two seeds on), measured runs only, colours as in the checkpoint curve (baseline grey,
method red).
"""

from __future__ import annotations

import statistics
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
from matplotlib.figure import Figure
from matplotlib.ticker import MaxNLocator

from ablate.report.figures import HEIGHT_IN, SMALL, WIDTH_IN, _style, save, shared_legend
from ablate.report.mechanism import COLUMNS, CURVES

if TYPE_CHECKING:
    from ablate.report.model import StudyReport
    from ablate.tracking.reader import StudyReader

_PALETTE = ("tab:blue", "tab:orange", "tab:green", "tab:purple", "tab:brown", "tab:pink",
            "tab:olive", "tab:cyan")  # fmt: skip


def _curves(reader: StudyReader, report: StudyReport) -> dict[str, dict[str, dict[int, list]]]:
    """metric -> variant -> epoch -> one value per seed."""
    out: dict[str, dict[str, dict[int, list]]] = {m: {} for m in CURVES}
    for rec in report.records:
        if rec.imported:
            continue
        for p in reader.metric_history(rec):
            if p.key in out:
                out[p.key].setdefault(rec.variant, {}).setdefault(p.step, []).append(p.value)
    return out


def mechanism_figure(reader: StudyReader, report: StudyReport, path: Path) -> Path:
    curves = _curves(reader, report)
    titles = {name: title for name, title, _ in COLUMNS}
    summary = report.summary
    order = [label for label in report.columns if not report.columns[label].imported]
    others = iter(_PALETTE * 4)
    colors = {
        label: "0.35"
        if label == summary.baseline
        else "tab:red"
        if label == summary.method
        else next(others)
        for label in order
    }
    fig = Figure(figsize=(WIDTH_IN, HEIGHT_IN), layout="constrained")
    axes = np.atleast_1d(fig.subplots(1, len(CURVES)))
    handles: dict[str, object] = {}
    for ax, metric in zip(axes, CURVES, strict=True):
        for label in order:
            variant = report.columns[label].variant
            by_epoch = curves[metric].get(variant)
            if not by_epoch:
                continue
            epochs = sorted(by_epoch)
            mean = [statistics.fmean(by_epoch[e]) for e in epochs]
            (line,) = ax.plot(epochs, mean, marker=".", markersize=3, color=colors[label])
            handles.setdefault(label, line)
            spread = [statistics.stdev(by_epoch[e]) if len(by_epoch[e]) > 1 else 0 for e in epochs]
            if any(spread):
                low = [m - s for m, s in zip(mean, spread, strict=True)]
                high = [m + s for m, s in zip(mean, spread, strict=True)]
                ax.fill_between(epochs, low, high, alpha=0.2, color=colors[label])
        ax.set_title(titles[metric])
        ax.set_xlabel("epoch")
        ax.xaxis.set_major_locator(MaxNLocator(integer=True))
        _style(ax)
    shared_legend(fig, handles)
    fig.suptitle(
        f"{report.study}: what each part does, mean over seeds (band: ±1 sample std)",
        fontsize=SMALL + 1,
    )
    return save(fig, path.with_suffix(""), ("png",), description=summary.caption)[0]
