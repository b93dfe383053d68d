"""`--address`: a real Ray cluster started on loopback (a head and a second node, `ray start`),
joined by the driver; the study finishes with the run keys it has locally."""

from __future__ import annotations

import shutil

import pytest
from mlflow.tracking import MlflowClient

from ablate import vocab
from ablate.plan.runs import plan
from ablate.spec.loading import load_spec
from tests.ablate._cluster import (
    free_port,
    short_tmp,
    start_head,
    start_node,
    stop_node,
    wait_nodes,
)
from tests.ablate.cli.test_cli import _ablate
from tests.ablate.conftest import tiny_study

pytestmark = [pytest.mark.ray, pytest.mark.sim, pytest.mark.subprocess]


@pytest.mark.slow
def test_study_on_a_two_node_loopback_cluster(write_yaml, workdir) -> None:
    tmp_path = short_tmp("rc")  # Ray's sockets need a short path
    port = free_port()
    address = f"127.0.0.1:{port}"
    nodes = [start_head(port, cpus=1, tmp=tmp_path)]
    try:
        wait_nodes(address, 1)
        nodes.append(start_node("--address", address, cpus=1, tmp=tmp_path))
        wait_nodes(address, 2)
        spec_path = write_yaml("c.yaml", tiny_study(name="cluster", seeds=[0]))
        args = ["run", str(spec_path), "--workdir", str(workdir.root), "--address", address]
        driver = _ablate(*args, "--no-progress")
        out = driver.communicate(timeout=420)[0]
        assert driver.returncode == 0, out
        assert "2 trained, 0 cached, 0 failed" in out
    finally:
        for node in reversed(nodes):
            stop_node(node, tmp_path)
        shutil.rmtree(tmp_path, ignore_errors=True)
    client = MlflowClient(workdir.tracking_uri)
    exp = client.get_experiment_by_name("cluster")
    children = client.search_runs(
        [exp.experiment_id], f"tags.`{vocab.TAG_KIND}` = '{vocab.KIND_RUN}'"
    )
    keys = {c.data.tags[vocab.TAG_RUN_KEY] for c in children}
    assert keys == {r.run_key for r in plan(load_spec(spec_path))}  # same keys as locally
    assert {c.info.status for c in children} == {"FINISHED"}
