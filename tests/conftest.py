import os

import pytest

import taichi_leaf

# the modules whose tests run sweeps on Dask: one xdist group, so they share one session LocalCluster (its
# worker processes compile the kernels once) and do not compile side by side in two clusters
DASK_MODULES = ("test_sensitivity", "test_sweep", "test_uncertainty", "test_study_paired")


def pytest_collection_modifyitems(items):
    """xdist groups for `--dist loadgroup` (the README's test command): a module per group, as loadfile, but
    DASK_MODULES in one."""
    for item in items:
        name = item.module.__name__.rsplit(".", 1)[-1]
        item.add_marker(pytest.mark.xdist_group("dask" if name in DASK_MODULES else name))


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
