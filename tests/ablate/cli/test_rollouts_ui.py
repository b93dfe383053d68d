"""A recorded rollout as a person finds it: `ablate ui` over the finished tiny study
(tests/ablate/cli/conftest.py), the run's artifacts view in headless Chromium showing the
video element of rollouts/<task>/<episode>.mp4; the page is saved as a screenshot under
$ABLATE_SCREENSHOT_DIR (default bench/results/). Helpers and skip rule: tests/ablate/tracking/
test_ui.py (Debian's chromium, skipped where missing unless ABLATE_REQUIRE_BROWSER=1)."""

from __future__ import annotations

import os
from pathlib import Path

import pytest
from mlflow.tracking import MlflowClient

from ablate import vocab
from tests.ablate._ui_server import served_ui
from tests.ablate.cli.conftest import RECORDED_TASK
from tests.ablate.tracking.test_ui import CHROMIUM, CHROMIUM_ARGS

pytestmark = [pytest.mark.ray, pytest.mark.sim, pytest.mark.subprocess, pytest.mark.browser]

SCREENSHOT = "rollout_video_mlflow_ui.png"


def test_artifacts_view_shows_the_rollout_video(recorded_study) -> None:
    from playwright.sync_api import sync_playwright

    wd, _ = recorded_study
    client = MlflowClient(wd.tracking_uri)
    exp = client.get_experiment_by_name("recstudy")
    (run,) = client.search_runs(
        [exp.experiment_id], f"tags.`{vocab.TAG_KIND}` = '{vocab.KIND_RUN}'"
    )
    video = f"rollouts/{RECORDED_TASK}/epoch2-seed100000.mp4"
    shots = Path(
        os.environ.get("ABLATE_SCREENSHOT_DIR") or Path(__file__).parents[3] / "bench/results"
    )
    shots.mkdir(parents=True, exist_ok=True)
    with served_ui(["recstudy", "--workdir", str(wd.root)], wd.root.parent / "ui.log") as ui:
        ui.wait_until_serving()
        url = (
            f"http://127.0.0.1:{ui.port}/#/experiments/{exp.experiment_id}/runs/"
            f"{run.info.run_id}/artifacts/{video}"
        )
        with sync_playwright() as p:
            browser = p.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS)
            page = browser.new_page(viewport={"width": 1280, "height": 800})
            page.goto(url, wait_until="domcontentloaded", timeout=60_000)
            element = page.locator("video").first
            element.wait_for(state="visible", timeout=90_000)
            src = element.get_attribute("src") or ""
            page.get_by_text(Path(video).name[:20]).first.wait_for(timeout=30_000)
            page.screenshot(path=str(shots / SCREENSHOT))
            browser.close()
    assert src.startswith("blob:")  # the UI fetched the artifact and handed it to <video>
    assert (shots / SCREENSHOT).stat().st_size > 10_000
