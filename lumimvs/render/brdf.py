"""BRDFs by name: the one interface the reference, the fused kernel, the torch path, the sampler
and the DiLiGenT renderer take.

A BRDF is a ``Brdf`` subclass in a module of its own, registered with ``@register_brdf``: its
formula for numpy and torch arrays (``eval``), its numba device functions for the fused kernel
(``make_lumitexel_kernel``), where its per-point parameters come from and how the training
sampler draws them. Every BRDF is ``rho_d / pi`` plus a lobe of its own: the kernel keeps the
Lambertian term per colour channel. The built-in BRDFs are the modules of ``BUILTIN``, imported
on the first look-up; one defined elsewhere is registered when its module is imported.
"""

from __future__ import annotations

import importlib
from collections.abc import Iterator, Mapping
from typing import ClassVar

import numpy as np

from lumimvs.render.kernels import make_lumitexel_kernel, reads_nothing, unit_factor

BUILTIN = ("lumimvs.render.brdf_ggx",)
"""The modules of the built-in BRDFs."""

DEFAULT_BRDF = "ggx"
"""The paper's BRDF, which every renderer uses unless told otherwise."""


class Brdf:
    """One BRDF: subclass, set ``name`` and ``params``, implement the methods, ``@register_brdf``."""

    name: ClassVar[str]
    """The registry name (``render_lumitexels(..., brdf=name)``)."""
    params: ClassVar[tuple[str, ...]]
    """Its per-point parameters besides ``rho_d`` (the order of the default ``kernel_params``)."""
    numba_point: ClassVar = None
    numba_lobe: ClassVar = None
    """The njit (``inline="always"``) device functions of ``make_lumitexel_kernel`` (class
    attributes), with its ``load``, ``post_load`` and ``post``, by default none."""
    numba_load: ClassVar = reads_nothing
    numba_post_load: ClassVar = reads_nothing
    numba_post: ClassVar = unit_factor

    def eval(self, wi, wo, params: Mapping):
        """``f(w_i, w_o)`` (1/sr) of local unit directions ``(..., 3)`` (numpy or torch); ``params``:
        ``rho_d`` and those of ``point_params``, broadcasting against ``wi[..., 0]``. 0 where
        ``cos_i <= 0`` or ``cos_o <= 0``."""
        raise NotImplementedError

    def point_params(self, points, fresnel=None) -> dict[str, np.ndarray]:
        """``{name: (P,) array}`` of ``SurfacePoints`` ``points`` for ``eval``: the fields named by
        ``params``. ``fresnel`` (``lumimvs.render.fresnel.Fresnel``) only for a BRDF that reads one."""
        if fresnel is not None:
            raise ValueError(f"the {self.name} BRDF takes no Fresnel")
        return {p: np.asarray(getattr(points, p)) for p in self.params}

    def kernel_params(self, points, fresnel=None) -> tuple[np.ndarray, ...]:
        """The fused kernel's ``prm``: a tuple of C-contiguous float32 arrays, by default one ``(P,)``
        per name of ``params`` (the device functions read ``prm[i][p]``)."""
        cols = self.point_params(points, fresnel)
        return tuple(np.ascontiguousarray(cols[p], np.float32) for p in self.params)

    def kernel(self):
        """The compiled fused kernel of this BRDF (made on first use, once per process)."""
        k = self.__dict__.get("_kernel")
        if k is None:
            cls = type(self)  # a numba dispatcher read through an instance would bind it as a method
            k = self._kernel = make_lumitexel_kernel(cls.numba_load, cls.numba_point, cls.numba_lobe,
                                                     cls.numba_post_load, cls.numba_post, self.name.replace("-", "_"))
        return k

    def kernel_for(self, prm):
        """The kernel that renders the points of ``prm`` (``kernel_params``'s): ``kernel()`` unless a
        BRDF keeps variants of it for some of its parameters."""
        return self.kernel()

    def sample_material(self, rng: np.random.Generator, k: int, cfg) -> tuple[dict[str, np.ndarray], object]:
        """``k`` random materials of the training sampler (``lumimvs.render.sampling``, ``cfg`` its
        ``SamplingConfig``): the ``SurfacePoints`` material fields (``rho_d``, ``rho_s``,
        ``alpha_x``, ``alpha_y``) and a ``Fresnel`` or ``None``, drawn from ``rng`` after the
        points' positions and frames."""
        raise NotImplementedError


class _Brdfs(Mapping):
    """The registry as a read-only mapping of names to instances, built-ins imported on first use."""

    def __init__(self):
        self.entries: dict[str, Brdf] = {}
        self.loaded = False

    def _all(self) -> dict[str, Brdf]:
        if not self.loaded:
            self.loaded = True
            for module in BUILTIN:
                importlib.import_module(module)
        return self.entries

    def __getitem__(self, name: str) -> Brdf:
        return self._all()[name]

    def __iter__(self) -> Iterator[str]:
        return iter(tuple(self._all()))

    def __len__(self) -> int:
        return len(self._all())


BRDFS = _Brdfs()
"""The registered BRDFs by name (``tuple(BRDFS)``: the names)."""


def register_brdf(cls: type[Brdf]) -> type[Brdf]:
    """Class decorator: make ``cls`` available under ``cls.name`` (one instance is kept); another
    class under a taken name is refused, the same one (its module imported again) replaces itself."""
    name = getattr(cls, "name", None)
    if not (isinstance(name, str) and name):
        raise TypeError(f"{cls.__name__}: a BRDF needs a non-empty string 'name'")
    held = BRDFS.entries.get(name)
    if held is not None and type(held).__qualname__ != cls.__qualname__:
        raise ValueError(f"BRDF {name!r} is already registered by {type(held).__module__}")
    BRDFS.entries[name] = cls()
    return cls


def unregister_brdf(name: str) -> None:
    """Remove a registered BRDF (tests that register their own)."""
    BRDFS.entries.pop(name, None)


def get_brdf(brdf: str | Brdf = DEFAULT_BRDF) -> Brdf:
    """The BRDF registered as ``brdf`` (a ``Brdf`` is returned as is); ``ValueError`` naming the known ones."""
    if isinstance(brdf, Brdf):
        return brdf
    if brdf not in BRDFS:
        raise ValueError(f"unknown BRDF {brdf!r}; use one of {', '.join(BRDFS)}")
    return BRDFS[brdf]
