import os
import subprocess
import sys

import pytest

# a child process frees a 200 MB array and allocates another: with freed memory kept, the second
# one reuses the pages (few page faults); with glibc's defaults it is mapped and faulted in afresh
CHILD = """
import resource, sys
import numpy as np
from lumimvs.allocator import keep_freed_memory
applied = keep_freed_memory()
a = np.ones(50_000_000, np.float32); del a
f0 = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
b = np.ones(50_000_000, np.float32)
print(int(applied), resource.getrusage(resource.RUSAGE_SELF).ru_minflt - f0)
"""


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="glibc's mallopt")
def test_freed_memory_is_reused_unless_disabled():
    def faults(env):
        out = subprocess.run([sys.executable, "-c", CHILD], capture_output=True, text=True, check=True, env=env)
        applied, n = map(int, out.stdout.split())
        return applied, n

    kept = faults({**os.environ, "LUMIMVS_KEEP_FREED_MEMORY": "1"})
    if not kept[0]:
        pytest.skip("not glibc")
    default = faults({**os.environ, "LUMIMVS_KEEP_FREED_MEMORY": "0"})
    assert default[0] == 0
    # 200 MB are >= 100 faults in 2 MB huge pages, 48,800 in 4 KB pages
    assert default[1] >= 90 and kept[1] < default[1] / 5, (kept, default)
