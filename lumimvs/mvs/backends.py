"""PatchMatch cost backends by name: who computes the matching cost of plane hypotheses.

A backend is a ``CostBackend`` subclass, made once per reference view for its ``PatchContext``;
``PatchMatchConfig.backend`` names one, or ``"auto"``: the first of ``AUTO_ORDER`` that runs on
the images' device. The built-in ones are loaded on first use from ``BUILTIN``; another is added
by ``register_backend`` (one module with its class, plus that call).
"""

from __future__ import annotations

import importlib
from typing import ClassVar

from lumimvs.errors import LumimvsError

BUILTIN = {"torch": "lumimvs.mvs.cost_torch:TorchBackend", "numba": "lumimvs.mvs.cost_numba:NumbaBackend"}
"""name -> ``module:class`` of the built-in backends (imported when first chosen)."""

AUTO_ORDER = ("numba", "torch")
"""``backend="auto"``: the first of these that runs on the device (numba on the CPU, else torch)."""

_EXTRA: dict[str, type] = {}


class CostBackend:
    """The cost of hypotheses for one reference view (``ctx``: its ``PatchContext``)."""

    name: ClassVar[str]
    devices: ClassVar[tuple[str, ...] | None] = None
    """Device types the backend runs on (``None``: any)."""

    def __init__(self, ctx):
        self.ctx = ctx

    @classmethod
    def supports(cls, device) -> bool:
        return cls.devices is None or device.type in cls.devices

    def hypothesis_costs(self, y, x, depth, normal, active=None):
        """Multi-view costs ``(M, P)`` (``(P,)`` for ``depth (P,)``) of hypotheses at pixels ``(y, x)``."""
        raise NotImplementedError

    def source_details(self, y, x, depth, normal):
        """Per-source ``(costs, cos_tri, fb)``, each ``(S, P)``, of one hypothesis per pixel (the filter's input)."""
        raise NotImplementedError

    def filter_chunk(self, n: int) -> int:
        """Pixels per ``source_details`` call when the filter checks ``n`` pixels."""
        return max(1, n)


def register_backend(cls: type[CostBackend]) -> type[CostBackend]:
    """Class decorator: make ``cls`` available as ``PatchMatchConfig(backend=cls.name)``."""
    _EXTRA[cls.name] = cls
    return cls


def backend_names() -> tuple[str, ...]:
    return tuple(BUILTIN) + tuple(n for n in _EXTRA if n not in BUILTIN)


def backend_class(name: str) -> type[CostBackend]:
    if name in _EXTRA:
        return _EXTRA[name]
    if name not in BUILTIN:
        raise LumimvsError(f"PatchMatch: unknown backend {name!r}; use 'auto' or one of {', '.join(backend_names())}")
    module, cls = BUILTIN[name].split(":")
    return getattr(importlib.import_module(module), cls)


def select_backend(name: str, device) -> type[CostBackend]:
    """The backend class for ``PatchMatchConfig.backend`` on ``device`` (``"auto"``: see ``AUTO_ORDER``)."""
    if name == "auto":
        for n in AUTO_ORDER:
            cls = backend_class(n)
            if cls.supports(device):
                return cls
        raise LumimvsError(f"PatchMatch: no cost backend runs on {device}")
    cls = backend_class(name)
    if not cls.supports(device):
        where = "CPU tensors" if cls.devices == ("cpu",) else f"tensors on {', '.join(cls.devices)}"
        raise LumimvsError(f"PatchMatch: backend {name!r} needs {where}, the images are on {device}")
    return cls
