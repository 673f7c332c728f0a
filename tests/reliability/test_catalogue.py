"""Every case of the bad-input catalogue (``cases.CASES``): exit 2, the file or option named, no
traceback, no existing file changed."""

import pytest
from cases import CASES, describe, run_case


def test_catalogue_is_large_and_covers_every_command():
    assert len(CASES) >= 60
    assert len({c.id for c in CASES}) == len(CASES)
    commands = {" ".join(a for a in c.argv[:2] if not a.startswith(("-", "{"))) for c in CASES}
    firsts = {c.split()[0] for c in commands}
    for cmd in ("rig", "simulate", "capture", "patterns", "train", "evaluate-model", "features", "reconstruct",
                "evaluate", "demo", "diligent"):
        assert cmd in firsts, cmd


@pytest.mark.parametrize("case", CASES, ids=[c.id for c in CASES])
def test_case(case, reliability_fixtures, tmp_path):
    out = run_case(case, reliability_fixtures, tmp_path)
    assert out.ok, describe(out)
