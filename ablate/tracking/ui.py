"""`ablate ui STUDY`: where in the MLflow UI a study's runs are compared."""

from __future__ import annotations

from dataclasses import dataclass

from mlflow.tracking import MlflowClient

from ablate.redact import redact
from ablate.rules import ReportError
from ablate.tracking.results import UnknownStudyError, list_studies
from ablate.tracking.store import comparison_url, experiment_url
from ablate.tracking.studies import resolve_study
from ablate.tracking.tracker import Tracker
from ablate.workdir import Workdir


@dataclass(frozen=True)
class StudyPages:
    comparison: str  # the study's runs side by side
    experiment: str  # its experiment's runs table


def study_page(workdir: Workdir, study_or_spec: str, base_url: str) -> StudyPages:
    """The UI pages of a study (name or spec file) in this work directory's store, to print, in
    the model-training view: a tracking server's ``user:password@`` comes back redacted."""
    if not Tracker.store_exists(workdir):
        raise ReportError(f"{workdir.root}: no tracking store yet (run a study first)")
    study, _ = resolve_study(study_or_spec, workdir.tracking_uri)
    client = MlflowClient(workdir.tracking_uri)
    if client.get_experiment_by_name(study) is None:
        raise UnknownStudyError(study, list_studies(workdir.tracking_uri))
    exp_id = Tracker(workdir).experiment_id(study, create=True)  # tags an older one too
    assert exp_id is not None
    return StudyPages(
        redact(comparison_url(client, base_url, study)), redact(experiment_url(base_url, exp_id))
    )
