"""How rollout media travel from a worker to MLflow (ablate.execution.rollouts, then
ablate.tracking.rollouts): which evaluations record, local run directories, and an object
store (moto's S3 on loopback) that the driver reads them back from; a file storage no longer
holds is skipped, not an error."""

from __future__ import annotations

from pathlib import Path

import pytest
from mlflow.tracking import MlflowClient

from ablate.execution.rollouts import publish, records_at
from ablate.tracking.rollouts import log_rollouts, rollout_artifacts
from core_policy.config import RecordConfig

pytestmark = [pytest.mark.s3]


def test_which_evaluations_record() -> None:
    last, every, off = (
        RecordConfig(),
        RecordConfig(episodes=1, when="every"),
        RecordConfig(episodes=0),
    )
    assert [records_at(last, e, 6) for e in (2, 4, 6)] == [False, False, True]
    assert [records_at(every, e, 6) for e in (2, 4, 6)] == [True, True, True]
    assert not records_at(off, 6, 6)


def _media(run_dir: Path) -> list[str]:
    folder = run_dir / "rollouts" / "reach-v3"
    folder.mkdir(parents=True)
    (folder / "epoch2-seed7.mp4").write_bytes(b"\x00video")
    (folder / "epoch2-seed7_cloud.png").write_bytes(b"\x89PNG")
    return ["reach-v3/epoch2-seed7.mp4", "reach-v3/epoch2-seed7_cloud.png"]


@pytest.fixture(scope="module")
def client(tmp_path_factory: pytest.TempPathFactory) -> MlflowClient:
    """One sqlite store for the module (creating one costs seconds)."""
    root = tmp_path_factory.mktemp("store")
    mlflow = MlflowClient(f"sqlite:///{root / 'mlflow.db'}")
    mlflow.create_experiment("e", artifact_location=(root / "art").as_uri())
    return mlflow


@pytest.mark.parametrize("remote", [False, True])
def test_media_reach_the_run_as_artifacts(client, tmp_path: Path, remote: bool, request) -> None:
    run_dir = tmp_path / "scratch"
    written = _media(run_dir)
    location = request.getfixturevalue("s3_server").uri("runs", "k") if remote else str(run_dir)
    media = publish(location, run_dir, written, remote)
    assert sorted(media) == [f"rollouts/{w}" for w in written]
    assert all(url.startswith("s3://") == remote for url in media.values())
    if remote:  # the driver reads storage, not the worker's scratch directory
        for p in run_dir.rglob("*.*"):
            p.unlink()
    run_id = client.create_run(client.get_experiment_by_name("e").experiment_id).info.run_id
    missing = {"rollouts/reach-v3/gone.mp4": str(run_dir / "rollouts/reach-v3/gone.mp4")}
    assert log_rollouts(client, run_id, {**media, **missing}) == sorted(media)
    assert rollout_artifacts(client, run_id) == sorted(media)
    local = client.download_artifacts(run_id, "rollouts/reach-v3/epoch2-seed7.mp4", str(tmp_path))
    assert Path(local).read_bytes() == b"\x00video"
