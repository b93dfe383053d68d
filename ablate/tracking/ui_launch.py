"""What `ablate ui` serves and prints: the MLflow UI command for a work directory's store, and
the lines that point at a study's pages (ablate.tracking.ui builds those pages).

The store's URI travels in the environment (`mlflow ui` reads MLFLOW_BACKEND_STORE_URI): a
database password in argv is readable by every user of the machine (ps, /proc). The UI is
local and single-user: one worker and no server-side job runner (MLflow's GenAI jobs, which
ablate never submits); MLflow's defaults start 4 workers plus a job runner, each importing
MLflow: seconds of a laptop's CPU at every start, and slow to stop on SIGTERM.
"""

from __future__ import annotations

import os
import sys
from dataclasses import dataclass

from ablate.redact import redact
from ablate.tracking_server import is_server_uri
from ablate.workdir import Workdir


@dataclass(frozen=True)
class UiLaunch:
    base: str  # the UI's address
    server: str | None  # a tracking server's own UI (nothing to start), else None
    cmd: list[str]
    env: dict[str, str]


def ui_launch(workdir: Workdir, port: int) -> UiLaunch:
    """The UI of the work directory's store on 127.0.0.1:port, or the tracking server's."""
    uri = workdir.tracking_uri
    server = uri.rstrip("/") if is_server_uri(uri) else None
    base = server or f"http://127.0.0.1:{port}"
    env = {**os.environ, "MLFLOW_BACKEND_STORE_URI": uri}
    env.setdefault("MLFLOW_SERVER_ENABLE_JOB_EXECUTION", "false")
    cmd = [sys.executable, "-m", "mlflow", "ui"]
    cmd += ["--host", "127.0.0.1", "--port", str(port), "--workers", "1"]
    if workdir.tracking_uri_override is None:
        cmd += ["--default-artifact-root", workdir.artifact_root.as_uri()]
    return UiLaunch(base, server, cmd, env)


def page_lines(
    base: str, study: str | None, comparison: str | None, experiment: str | None
) -> list[str]:
    """The lines `ablate ui` prints: the experiments page, or a study's two pages."""
    from ablate.tracking.store import home_url

    lines = [f"experiments: {redact(home_url(base))}"]
    if study is not None and comparison is not None:
        lines = [f"compare the runs of {study}: {comparison}", f"the runs of {study}: {experiment}"]
    lines.append("(these open MLflow's Model training view; its toggle at the top left switches)")
    return lines
