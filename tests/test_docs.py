"""The code blocks of docs/conventions.md run, in order, in one namespace."""

import re
from pathlib import Path

DOCS = Path(__file__).resolve().parents[1] / "docs"


def test_conventions_asserts_run():
    text = (DOCS / "conventions.md").read_text()
    blocks = re.findall(r"```python\n(.*?)```", text, flags=re.S)
    assert len(blocks) >= 4
    namespace: dict = {}
    for block in blocks:
        exec(compile(block, str(DOCS / "conventions.md"), "exec"), namespace)
