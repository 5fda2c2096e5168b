"""The cluster engine against a real Dask cluster: a scheduler and two workers, separate processes on loopback."""

from __future__ import annotations

import json

import pytest
from test_campaign import small

from bench.campaign import folder
from bench.campaign.engines import get_engine
from bench.campaign.errors import EngineError

pytest.importorskip("distributed", reason="the cluster extra is not installed: pip install -e '.[dev,cluster]'")

pytestmark = [pytest.mark.slow, pytest.mark.cluster]


@pytest.fixture(scope="module")
def cluster(tmp_path_factory):
    from bench.campaign.engines.loopback import LoopbackCluster

    with LoopbackCluster(tmp_path_factory.mktemp("dask"), workers=2) as c:
        yield c


@pytest.mark.timeout(300)
def test_cluster_rows_equal_the_local_pool(cluster, tmp_path):
    assert cluster.address.startswith("tcp://127.0.0.1:")
    c = small()
    folder.execute(c, tmp_path / "local", get_engine("local", workers=2), progress=False)
    doc = folder.execute(c, tmp_path / "dask", get_engine("dask", address=cluster.address), progress=False)
    assert (tmp_path / "dask" / "runs.csv").read_text() == (tmp_path / "local" / "runs.csv").read_text()
    assert doc["engine"] == "dask" and doc["workers"] == 2 and doc["address"] == cluster.address
    local = json.loads((tmp_path / "local" / "campaign.json").read_text())
    assert doc["metrics"] == local["metrics"] and doc["worst"] == local["worst"]
    # the workers are other processes: the scheduler saw them run tasks
    from distributed import Client

    with Client(cluster.address, set_as_default=False) as client:
        pids = client.run(lambda: __import__("os").getpid())
    assert len(pids) == 2 and __import__("os").getpid() not in pids.values()


def test_no_scheduler_is_a_clear_error(tmp_path):
    import socket

    with socket.socket() as s:  # a loopback port nobody listens on
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    engine = get_engine("dask", address=f"tcp://127.0.0.1:{port}")
    engine_timeout = pytest.MonkeyPatch()
    engine_timeout.setattr("bench.campaign.engines.dask_cluster.CONNECT_TIMEOUT_S", 2.0)
    try:
        with pytest.raises(EngineError, match="expected a Dask scheduler"):
            folder.execute(small(), tmp_path / "x", engine, progress=False)
    finally:
        engine_timeout.undo()
