"""Figures of a tuning study (`ablate tune`): optimisation history and parameter importance.

Drawn with Optuna's own matplotlib helpers from the work directory's Optuna storage, next to
the study's tables; a study that was never tuned simply gets none.
"""

from __future__ import annotations

import warnings
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import optuna
from optuna.trial import TrialState

HISTORY, IMPORTANCE = "tuning_history.png", "tuning_importance.png"


def tuning_figures(storage: str | None, study: str, out_dir: Path) -> list[Path]:
    """Write the tuning figures of ``study`` if ``storage`` holds it; returns the paths."""
    if storage is None:
        return []
    optuna.logging.set_verbosity(optuna.logging.WARNING)
    try:
        tuned = optuna.load_study(study_name=study, storage=storage)
    except KeyError:
        return []
    complete = tuned.get_trials(deepcopy=False, states=(TrialState.COMPLETE,))
    if not complete:
        return []
    out_dir.mkdir(parents=True, exist_ok=True)
    paths: list[Path] = []
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # Optuna marks its matplotlib helpers experimental
        ax = optuna.visualization.matplotlib.plot_optimization_history(tuned)
        ax.set_title(f"{study}: optimisation history ({len(complete)} complete trials)")
        paths.append(_save(ax.figure, out_dir / HISTORY))
        if len(complete) >= 2 and len({tuple(sorted(t.params.items())) for t in complete}) >= 2:
            ax = optuna.visualization.matplotlib.plot_param_importances(tuned)
            ax.set_title(f"{study}: parameter importance (fANOVA, {len(complete)} trials)")
            paths.append(_save(ax.figure, out_dir / IMPORTANCE))
    return paths


def _save(fig: plt.Figure, path: Path) -> Path:
    fig.set_size_inches(7, 3.5)
    fig.tight_layout()
    fig.savefig(path, dpi=150)
    plt.close(fig)
    return path
