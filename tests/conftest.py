import os

import pytest

import taichi_leaf


@pytest.fixture(scope="session", autouse=True)
def taichi_backend():
    """All tests run on the CPU in float64 unless TAICHI_LEAF_ARCH says otherwise."""
    taichi_leaf.init(arch=os.environ.get("TAICHI_LEAF_ARCH", "cpu"))


@pytest.fixture(scope="session")
def dask_client():
    """A LocalCluster of 2 processes, 1 thread each, for the sweep tests (started once per session)."""
    from dask.distributed import Client, LocalCluster

    with LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=":0") as cluster, \
            Client(cluster) as client:
        yield client
