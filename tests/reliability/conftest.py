"""Session fixtures of the reliability suite: small valid inputs, built once (``cases.build_fixtures``)."""

import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).parent))


@pytest.fixture(scope="session")
def reliability_fixtures(tmp_path_factory):
    from cases import build_fixtures

    return build_fixtures(tmp_path_factory.mktemp("reliability"))
