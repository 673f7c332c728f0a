"""Fixtures of the MVS tests (the scene helpers are in ``mvs_scenes.py``)."""

import numpy as np
import pytest
import torch
from mvs_scenes import look_at, turntable_sphere_scene


@pytest.fixture
def rng():
    return np.random.default_rng(1234)


@pytest.fixture
def plane_rig():
    """A reference camera looking down +z at ~500 mm and four source cameras around it."""
    W, H = 64, 48
    K = np.array([[70.0, 0, (W - 1) / 2], [0, 70.0, (H - 1) / 2], [0, 0, 1]])
    target = np.array([0.0, 0.0, 500.0])
    eyes = [(0, 0, 0), (-90, 0, 0), (90, 0, 0), (0, -90, 0), (0, 90, 0)]
    cams = [look_at(np.array(e, float), target) for e in eyes]
    return K, cams, W, H


@pytest.fixture(autouse=True)
def _one_torch_thread():
    """The MVS kernels are many small ops: on a shared 2-core machine one thread is fastest."""
    n = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(n)


@pytest.fixture(scope="session")
def turntable_sphere():
    """A 4-channel textured sphere (r = 50 mm) seen by the 24 turntable views at 128 x 94 pixels."""
    return turntable_sphere_scene(24, period=(15, 40))
