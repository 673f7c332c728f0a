"""Loader fuzz (issue 17): 1,000 mutated documents per loader; only ``LumimvsError`` may escape."""

import pytest
from fuzz import LOADERS, fuzz

pytestmark = pytest.mark.slow  # a thousand generated documents per loader


@pytest.mark.parametrize("loader", LOADERS)
def test_only_lumimvs_errors_escape(loader):
    res = fuzz(loader, 1000)
    assert res["cases"] >= 1000
    assert res["lumimvs_errors"] > res["cases"] // 2  # the mutations do break documents
    assert not res["escapes"], "\n".join(f"{k}\n    from {v!r}" for k, v in res["escapes"].items())
