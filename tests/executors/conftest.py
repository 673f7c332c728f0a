"""Small captures and their serial reconstructions, shared by the executor tests."""

import pytest
import torch
from executor_helpers import pm_config


@pytest.fixture(scope="session")
def egg_captures(tmp_path_factory):
    """Three captures of the painted egg (8, 10, 12 views of 123 x 90 pixels) and their serial
    reconstructions: ``[(capture, rec), ...]``."""
    from lumimvs.capture.simulate import SimulateConfig
    from lumimvs.capture.simulate import run as simulate
    from lumimvs.pipeline import run

    root = tmp_path_factory.mktemp("executors")
    n = torch.get_num_threads()
    torch.set_num_threads(1)
    out = []
    try:
        for views in (8, 10, 12):
            cap, rec = root / f"egg{views}", root / "serial" / f"egg{views}"
            simulate(SimulateConfig(scene="painted-egg", rig="lightstage-lite", scale=0.03, views=views,
                                    patterns=("fullon",), supersample=1, shadows=False, noise=False), cap, progress=False)
            run(pm_config(), cap, rec, progress=False)
            out.append((cap, rec))
    finally:
        torch.set_num_threads(n)
    return out
