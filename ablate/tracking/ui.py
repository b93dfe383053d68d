"""`ablate ui STUDY`: where in the MLflow UI a study's runs are compared."""

from __future__ import annotations

from mlflow.tracking import MlflowClient

from ablate.redact import redact
from ablate.tracking.results import UnknownStudyError, list_studies
from ablate.tracking.store import comparison_url
from ablate.tracking.studies import resolve_study
from ablate.tracking.tracker import Tracker
from ablate.types import ReportError
from ablate.workdir import Workdir


def study_page(workdir: Workdir, study_or_spec: str, base_url: str) -> str:
    """The run-comparison URL of a study (name or spec file) in this work directory's store,
    to print: a tracking server's ``user:password@`` comes back redacted (the browser asks)."""
    if not Tracker.store_exists(workdir):
        raise ReportError(f"{workdir.root}: no tracking store yet (run a study first)")
    study, _ = resolve_study(study_or_spec, workdir.tracking_uri)
    client = MlflowClient(workdir.tracking_uri)
    if client.get_experiment_by_name(study) is None:
        raise UnknownStudyError(study, list_studies(workdir.tracking_uri))
    Tracker(workdir).experiment_id(study, create=True)  # tags an older one as model training
    return redact(comparison_url(client, base_url, study))
