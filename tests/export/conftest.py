"""Fixtures of the export and mesh tests (their capture, ``small_rec``, is in ``tests/conftest.py``)."""

import numpy as np
import pytest


@pytest.fixture
def rng():
    return np.random.default_rng(0)
