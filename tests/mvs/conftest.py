"""Fixtures of the MVS tests (the scene helpers are in ``mvs_scenes.py``)."""

import numpy as np
import pytest
import torch
from mvs_scenes import Texture, look_at, render, sphere_intersector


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
    from lumimvs.rig import Turntable, get_preset

    rig = get_preset("lightstage-paper", scale=0.125)
    cam = rig.camera.scaled(0.25)
    tt = Turntable.uniform(24)
    cams = [cam.cam_from_world @ tt.world_from_object(i) for i in range(24)]
    tex = Texture(np.random.default_rng(0), 4, period=(15, 40))
    center, radius = np.array([0.0, 0.0, 45.0]), 50.0
    views = [render(cam.K, T, cam.width, cam.height, sphere_intersector(center, radius), tex) for T in cams]
    return {"K": cam.K, "cams": cams, "views": views, "center": center, "radius": radius, "width": cam.width,
            "height": cam.height}
