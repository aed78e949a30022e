"""Under pytest-xdist every worker runs torch on its share of the cores
(tests/conftest.py), not on all of them beside the other workers."""

import os

import pytest
import torch


def test_each_worker_runs_torch_on_the_threads_conftest_gave_it():
    workers = os.environ.get("PYTEST_XDIST_WORKER_COUNT")
    if workers is None:
        pytest.skip("not under pytest-xdist (-n 0)")
    # conftest sets it unless the environment did; torch must have loaded after that
    threads = int(os.environ["OMP_NUM_THREADS"])
    assert torch.get_num_threads() == threads
