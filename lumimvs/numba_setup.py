"""numba's threading layer, chosen once for every lumimvs kernel.

numba picks its threading layer when the first parallel kernel runs, for the whole process; a
setting made after that is ignored. Both kernel modules (``lumimvs.render.kernels`` and
``lumimvs.mvs.kernels``) import this module before defining a kernel, so the choice holds
whichever runs first (the demo renders before it reconstructs).

numba's OpenMP layer next to torch's OpenMP runtime made every later torch op ~20x slower on the
CPU (measured: 3 ms -> 60 ms for a 512 x 375 mask op); the workqueue layer does not. An explicit
``NUMBA_THREADING_LAYER`` in the environment wins.
"""

from __future__ import annotations

import os

import numba

THREADING_LAYER = "workqueue"

if "NUMBA_THREADING_LAYER" not in os.environ:
    numba.config.THREADING_LAYER = THREADING_LAYER
