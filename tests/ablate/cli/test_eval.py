"""Rollout videos of a study's run and `ablate eval`, through the command line, on a finished
tiny study (tests/ablate/cli/conftest.py): the video is an MLflow artifact that decodes to
frames and is linked from reports/<study>/rollouts.md; `ablate eval` by run key prefix
reproduces the run's final evaluation episode for episode, by run id or checkpoint file
evaluates other episodes (recorded), is stored as a tagged child run the report leaves out
unless --include-extra-evals, and refuses a bad target with exit code 2."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from mlflow.tracking import MlflowClient
from typer.testing import CliRunner

from ablate import vocab
from ablate.cli import app
from tests.ablate.cli.conftest import RECORDED_TASK

pytestmark = [pytest.mark.ray, pytest.mark.sim]


@pytest.fixture(scope="module")
def trained(recorded_study):
    wd, spec_path = recorded_study
    client = MlflowClient(wd.tracking_uri)
    exp = client.get_experiment_by_name("recstudy")
    (run,) = client.search_runs(
        [exp.experiment_id], f"tags.`{vocab.TAG_KIND}` = '{vocab.KIND_RUN}'"
    )
    return wd, spec_path, client, run


def _cli(*args: str) -> tuple[int, str]:
    result = CliRunner().invoke(app, list(args))
    return result.exit_code, result.output


def _rows(client: MlflowClient, run_id: str, tmp: Path) -> list[dict]:
    from ablate.tracking.results import read_episode_rows

    return list(read_episode_rows(client, run_id, tmp))


def test_the_run_logged_its_rollout_video_and_it_decodes(trained, tmp_path: Path) -> None:
    from ablate.tracking.rollouts import rollout_artifacts
    from tests._video import decode_video

    _, _, client, run = trained
    media = rollout_artifacts(client, run.info.run_id)
    video = f"rollouts/{RECORDED_TASK}/epoch2-seed100000.mp4"
    assert media == [video, video.replace(".mp4", "_cloud.png")]
    local = client.download_artifacts(run.info.run_id, video, str(tmp_path))
    frames = decode_video(Path(local))
    assert len(frames) >= 2 and frames[0].shape == (128, 128, 3)


def test_eval_by_key_prefix_reproduces_the_final_evaluation(trained, tmp_path: Path) -> None:
    wd, _, client, run = trained
    key = run.data.tags[vocab.TAG_RUN_KEY]
    code, out = _cli("eval", key[:10], "--workdir", str(wd.root))
    assert code == 0, out
    assert "checkpoint epoch 2" in out and "95% Jeffreys" in out
    assert f"{RECORDED_TASK}  " in out and "/1 " in out and "% [" in out
    (extra,) = client.search_runs(
        [run.info.experiment_id], f"tags.`{vocab.TAG_KIND}` = '{vocab.KIND_EXTRA_EVAL}'"
    )
    tags = extra.data.tags
    assert tags["mlflow.parentRunId"] == tags[vocab.TAG_EVAL_OF] == run.info.run_id
    assert tags[vocab.TAG_RUN_KEY] == key and tags[vocab.TAG_EVAL_SEED] == "100000"
    # same checkpoint, episodes and seeded noise as the run's last evaluation: same outcomes
    assert _rows(client, extra.info.run_id, tmp_path) == _rows(client, run.info.run_id, tmp_path)


def test_eval_other_episodes_recorded_then_reported_only_when_asked(trained, tmp_path) -> None:
    wd, _, _, run = trained
    args = ["--episodes", "2", "--eval-seed", "7000", "--record", "1", "--workdir", str(wd.root)]
    code, out = _cli("eval", run.info.run_id, *args)
    assert code == 0, out
    assert "/2 " in out and "seed 7000" in out and "video: rollouts/" in out
    checkpoint = wd.run_dir(run.data.tags[vocab.TAG_RUN_KEY]) / "latest.ckpt"
    code, out = _cli("eval", str(checkpoint), "--episodes", "1", "--workdir", str(wd.root))
    assert code == 0, out

    plain, extra = tmp_path / "plain", tmp_path / "extra"
    for out_dir, flags in ((plain, []), (extra, ["--include-extra-evals"])):
        code, out = _cli("report", "recstudy", "--workdir", str(wd.root), "--out", str(out_dir),
                         "--format", "csv", *flags)  # fmt: skip
        assert code == 0, out
    assert (plain / "per_task.csv").read_text() == (extra / "per_task.csv").read_text()
    assert not (plain / "extra_evals.md").exists()
    listed = (extra / "extra_evals.md").read_text()
    assert listed.count("| ours/drawer-open-v3/s0 |") == 3 and "| 7000 |" in listed
    rollouts = (plain / "rollouts.md").read_text()
    assert f"rollouts/{RECORDED_TASK}/epoch2-seed100000.mp4" in rollouts
    assert f"| {RECORDED_TASK} | ours | 0 | epoch2-seed100000 | video |" in rollouts
    provenance = json.loads((plain / "provenance.json").read_text())
    assert provenance  # the report itself is unchanged by either file


@pytest.mark.parametrize(
    ("target", "message"),
    [("zzzz-not-a-run", "neither a checkpoint file"), ("0" * 32, "neither a checkpoint file")],
)
def test_eval_of_no_finished_run_is_exit_2(trained, target: str, message: str) -> None:
    wd = trained[0]
    code, out = _cli("eval", target, "--workdir", str(wd.root))
    assert code == 2 and message in out and "Traceback" not in out


def test_eval_of_an_unknown_task_is_exit_2(trained) -> None:
    wd, _, _, run = trained
    code, out = _cli("eval", run.info.run_id, "--tasks", "nope-v3", "--workdir", str(wd.root))
    assert code == 2 and "--tasks" in out and "nope-v3" in out
