"""Feature methods by name: what turns a capture's photos into the images the stereo matches.

A method is a ``FeatureMethod`` subclass in a module of its own, registered with ``@register``;
it declares its properties (does it read a model, which window-mean term the PatchMatch cost
gets) instead of ``if method == ...`` chains elsewhere. The built-in methods are the modules of
``BUILTIN``, imported on the first look-up; a method defined anywhere else is registered when its
module is imported. The command-line choices (``MethodChoice``) and ``FeatureConfig.validate``
read this registry, so a registered method is usable by ``lumimvs features`` / ``reconstruct``.
"""

from __future__ import annotations

import importlib
from typing import ClassVar

import click
import numpy as np
from tqdm import tqdm

from lumimvs.errors import LumimvsError

BUILTIN = (
    "lumimvs.features.methods.learned",
    "lumimvs.features.methods.fullon",
    "lumimvs.features.methods.albedo_normal",
    "lumimvs.features.methods.oracle",
    "lumimvs.adapt.method",  # adapted-features: a model of `reconstruct --adapt`, usable by name like the others
)
"""The modules of the built-in methods, in the order the command line lists them."""

VIEW_INVARIANT_MEAN_SIGMA = 0.5
"""``PatchMatchConfig.mean_sigma`` for images that are the same in every view (learned features,
the oracle): the sweep on the glossy-blob capture is in its docstring and in docs/results.md."""


class FeatureMethod:
    """One way of turning a capture into per-pixel feature vectors (subclass, set ``name``, register)."""

    name: ClassVar[str]
    """The ``--method`` value."""
    mean_sigma: ClassVar[float] = 0.0
    """The ``PatchMatchConfig.mean_sigma`` that ``lumimvs reconstruct`` uses unless told otherwise:
    ``VIEW_INVARIANT_MEAN_SIGMA`` for images that are the same in every view (their window means
    are evidence), 0 (NCC only) for photos, whose values change with the view."""
    uses_model: ClassVar[bool] = False
    """Reads a model's measurements: ``FeatureConfig.model``, ``measurement_noise`` and ``measurement_blur`` apply."""
    always_pca: ClassVar[bool] = False
    """Reduce by PCA even when the method has no more channels than ``pca_components``."""

    def model_sha(self, capture, cfg) -> str | None:
        """The weights checksum the maps are made from (their provenance), ``None`` without a model."""
        return None

    def view_features(self, capture, cfg, masks: list[np.ndarray], saturated: list[int], rng: np.random.Generator,
                      progress: bool) -> list[np.ndarray]:
        """Per view the ``(N_v, C)`` features of the pixels of ``masks[v]``.

        ``capture`` is a ``ScreenedCapture``: after reading view ``v``'s photos, set
        ``masks[v], saturated[v] = capture.take_saturated(v, masks[v], cfg.mask_saturated)``."""
        raise NotImplementedError


class ImageMethod(FeatureMethod):
    """A method that makes one ``(H, W, C)`` image per view (the baselines): implement ``image``."""

    def image(self, capture, view: int, mask: np.ndarray) -> np.ndarray:
        """``(H, W, C)`` float32 image of ``view``; ``mask`` is the object mask (before saturation)."""
        raise NotImplementedError

    def view_features(self, capture, cfg, masks, saturated, rng, progress):
        out = []
        for v in tqdm(range(capture.num_views), desc=self.name, unit="view", disable=not progress):
            img = self.image(capture, v, masks[v])
            masks[v], saturated[v] = capture.take_saturated(v, masks[v], cfg.mask_saturated)
            out.append(img[masks[v]])
        return out


_REGISTRY: dict[str, FeatureMethod] = {}
_loaded = False


def register(cls: type[FeatureMethod]) -> type[FeatureMethod]:
    """Class decorator: make ``cls`` available under ``cls.name`` (one instance is kept)."""
    name = getattr(cls, "name", None)
    if not isinstance(name, str) or not name:
        raise TypeError(f"{cls.__name__}: a feature method needs a non-empty string 'name'")
    old = _REGISTRY.get(name)
    if old is not None and type(old).__qualname__ != cls.__qualname__:
        raise ValueError(f"feature method {name!r} is already registered by {type(old).__module__}")
    _REGISTRY[name] = cls()
    return cls


def unregister(name: str) -> None:
    """Remove a registered method (tests that register their own)."""
    _REGISTRY.pop(name, None)


def _load_builtin() -> None:
    global _loaded
    if not _loaded:
        _loaded = True
        for module in BUILTIN:
            importlib.import_module(module)


def method_names() -> tuple[str, ...]:
    """The registered names: the built-in ones in ``BUILTIN`` order, then others in registration order."""
    _load_builtin()
    rank = {m: i for i, m in enumerate(BUILTIN)}
    return tuple(sorted(_REGISTRY, key=lambda n: rank.get(type(_REGISTRY[n]).__module__, len(BUILTIN))))


def get_method(name: str) -> FeatureMethod:
    """The method registered as ``name``; ``LumimvsError`` naming the known ones otherwise."""
    _load_builtin()
    if name not in _REGISTRY:
        raise LumimvsError(f"unknown method {name!r}; use one of {', '.join(method_names())}")
    return _REGISTRY[name]


class MethodChoice(click.Choice):
    """``click.Choice`` over the registered method names, read when the option is used (so a
    method registered after the command was defined is accepted too)."""

    def __init__(self):
        super().__init__((), case_sensitive=True)

    @property
    def choices(self) -> tuple[str, ...]:
        return method_names()

    @choices.setter
    def choices(self, value) -> None:  # click.Choice.__init__ assigns it; the registry is the source
        pass
