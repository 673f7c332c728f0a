import os

import pytest


@pytest.fixture(scope="module")
def mi():
    """Mitsuba 3 in its ``scalar_rgb`` variant, the independent reference (skipped without it)."""
    os.environ.setdefault("DRJIT_LIBLLVM_PATH", "/usr/lib/x86_64-linux-gnu/libLLVM-19.so")
    mitsuba = pytest.importorskip("mitsuba")
    try:
        mitsuba.set_variant("scalar_rgb")
    except (ImportError, AttributeError) as e:
        pytest.skip(f"mitsuba's scalar_rgb variant: {e}")
    return mitsuba
