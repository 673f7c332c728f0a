"""Fixtures of the network tests."""

import pytest
import torch


@pytest.fixture(autouse=True)
def _one_torch_thread():
    """Small networks and batches: one torch thread is fastest on a shared machine. Set per test and
    restored, so that the tests of other packages keep their own thread count."""
    n = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(n)
