"""`ablate ui STUDY` checked as a person would: a real MLflow UI over a finished tiny study,
opened in headless Chromium (Debian's package, driven by Playwright without a browser of its
own), showing every variant's run and its eval/success.

Skipped when Chromium is not installed, except where ABLATE_REQUIRE_BROWSER=1 (CI installs it
and sets that, so there the browser check can never be skipped silently).
"""

from __future__ import annotations

import os
import re
import shutil
from pathlib import Path

import pytest
from mlflow.tracking import MlflowClient

from ablate import vocab
from ablate.execution.scheduler import run_study
from ablate.plan.runs import plan
from ablate.spec.loading import load_spec
from ablate.tracking.store import EXPERIMENT_KIND, EXPERIMENT_KIND_TAG, MODEL_TRAINING_VIEW
from tests.ablate._ui_server import served_ui
from tests.ablate.conftest import tiny_study

pytestmark = [pytest.mark.ray, pytest.mark.sim, pytest.mark.subprocess, pytest.mark.browser]

CHROMIUM = shutil.which("chromium") or "/usr/bin/chromium"
if not Path(CHROMIUM).exists() and os.environ.get("ABLATE_REQUIRE_BROWSER") != "1":
    pytest.skip(
        "Debian's chromium is not installed (apt-get install chromium)", allow_module_level=True
    )

CHROMIUM_ARGS = [
    "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
    "--disable-background-networking", "--disable-component-update", "--disable-sync",
]  # fmt: skip


@pytest.fixture(scope="module")
def finished_study(tmp_path_factory, fault_armory):
    from ablate.workdir import Workdir
    from tests.ablate._ray import ensure_ray

    root = tmp_path_factory.mktemp("ui") / "wd"
    root.mkdir()
    spec_path = root.parent / "tiny.yaml"
    import yaml

    spec_path.write_text(yaml.safe_dump(tiny_study(name="uistudy", seeds=[0])))
    spec = load_spec(spec_path)
    wd = Workdir.resolve(root)
    ensure_ray(fault_armory.path)  # the suite's Ray (tests/conftest.py)
    assert run_study(spec, plan(spec), wd, max_parallel=2).ok
    return wd


def test_comparison_page_shows_every_variant_and_its_success(finished_study, tmp_path) -> None:
    """The pages `ablate ui STUDY` prints open in MLflow 3's Model training view (its default
    is the GenAI view, "Send your first trace to MLflow"), and show the study's runs; each is
    checked in the page's text and kept as a screenshot."""
    from playwright.sync_api import sync_playwright

    wd = finished_study
    client = MlflowClient(wd.tracking_uri)
    exp = client.get_experiment_by_name("uistudy")
    assert exp.tags[EXPERIMENT_KIND_TAG] == EXPERIMENT_KIND
    runs = client.search_runs([exp.experiment_id], f"tags.`{vocab.TAG_KIND}` = '{vocab.KIND_RUN}'")
    expected = {r.info.run_name: r.data.metrics[vocab.METRIC_SUCCESS] for r in runs}
    assert len(expected) == 2

    with served_ui(["uistudy", "--workdir", str(wd.root)], tmp_path / "ui.log") as ui:
        port = ui.port
        first = ui.lines(4)
        compare = re.search(r"compare the runs of uistudy: (\S+)", first).group(1)
        table = re.search(r"^the runs of uistudy: (\S+)", first, re.MULTILINE).group(1)
        assert compare.startswith(f"http://127.0.0.1:{port}/#/compare-runs?runs=")
        assert (
            table
            == f"http://127.0.0.1:{port}/#/experiments/{exp.experiment_id}/runs?{MODEL_TRAINING_VIEW}"
        )
        assert compare.endswith(MODEL_TRAINING_VIEW) and "Model training view" in first
        ui.wait_until_serving()
        with sync_playwright() as p:
            browser = p.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS)
            page = browser.new_page(viewport={"width": 1400, "height": 900})
            page.goto(compare, wait_until="domcontentloaded", timeout=60_000)  # the UI polls
            for name in expected:
                page.get_by_text(name).first.wait_for(timeout=90_000)
            page.get_by_text(vocab.METRIC_SUCCESS).first.wait_for(timeout=60_000)
            text = page.inner_text("body")
            page.screenshot(path=str(tmp_path / "compare.png"))
            page.goto(table, wait_until="domcontentloaded", timeout=60_000)
            page.get_by_text("3 matching runs").first.wait_for(timeout=90_000)  # parent + 2
            runs_text = page.inner_text("body")
            page.screenshot(path=str(tmp_path / "runs.png"))
            browser.close()
        for name, success in expected.items():
            assert name in text
            assert f"{success:g}" in text or str(success) in text, (name, success)
        for shown in (text, runs_text):  # the model-training navigation, not the GenAI one
            assert "Send your first trace" not in shown and "AI Gateway" not in shown
            assert "Model registry" in shown
        assert "uistudy" in runs_text and "3 matching runs" in runs_text  # parent + 2 runs
        for shot in ("compare.png", "runs.png"):
            png = (tmp_path / shot).read_bytes()
            assert png[:8] == b"\x89PNG\r\n\x1a\n" and len(png) > 10_000, shot


def test_ui_unknown_study_is_a_clean_error(finished_study) -> None:
    from typer.testing import CliRunner

    from ablate.cli import app

    result = CliRunner().invoke(app, ["ui", "nope", "--workdir", str(finished_study.root)])
    assert result.exit_code == 2
    assert "unknown study 'nope'" in result.output and "uistudy" in result.output
