"""The numba cost backend: the fused CPU kernels of ``lumimvs.mvs.kernels`` behind ``CostBackend``."""

from __future__ import annotations

from lumimvs.mvs import kernels
from lumimvs.mvs.backends import CostBackend


class NumbaBackend(CostBackend):
    """One pass per pixel and hypothesis on CPU tensors (float64 accumulation)."""

    name = "numba"
    devices = ("cpu",)

    def __init__(self, ctx):
        super().__init__(ctx)
        self._inputs = None

    @property
    def inputs(self) -> kernels.KernelInputs:
        """The numpy arrays of the kernels (built on first use)."""
        if self._inputs is None:
            self._inputs = kernels.KernelInputs(self.ctx)
        return self._inputs

    def hypothesis_costs(self, y, x, depth, normal, active=None):
        return kernels.hypothesis_costs(self.inputs, y, x, depth, normal, active)

    def source_details(self, y, x, depth, normal):
        return kernels.source_costs_details(self.inputs, y, x, depth, normal)
