"""``FeatureNet``: lumitexels (or raw measurements) + view specification -> photometric feature.

Two branches, each a pattern layer (the acquisition's lighting patterns, ``PatternLayer``) and an
MLP that turns the measurements plus the view specification ``[cos theta, sin theta]`` into a unit
code: the intensity-sensitive branch sees the measurements as they are; the intensity-insensitive
one L2-normalises them first (only their ratios count) and sees the view specification only after
its first layers. The codes are concatenated and mixed by a square linear layer without bias,
initialised to the identity (the paper, "Our Network"). In raw-input mode (DiLiGenT-MV) there is no
pattern layer: the same raw measurement vector goes to both branches.
"""

from __future__ import annotations

import hashlib

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from lumimvs.errors import LumimvsError
from lumimvs.model.mlp import MLPLayers, mlp
from lumimvs.model.network_config import BRANCHES, NetworkConfig
from lumimvs.model.patterns import PatternLayer, multiplicative_noise

# eps of the L2 normalisations: an all-zero input (a black pixel) maps to zero, not to NaN.
NORM_EPS = 1e-12


def view_spec_from_angle(theta: torch.Tensor) -> torch.Tensor:
    """Turntable angles ``(...)`` (radians) -> view specifications ``(..., 2)`` = ``[cos, sin]``."""
    theta = torch.as_tensor(theta)
    return torch.stack([torch.cos(theta), torch.sin(theta)], dim=-1)


class FeatureNet(nn.Module):
    """Lumitexels (or raw measurements) + view specification -> photometric feature.

    Args:
        config: the network's shape.
        generator: optional ``torch.Generator`` for the training noise (see ``set_generator``).

    Shapes: ``L`` = ``config.n_leds`` (or ``config.raw_inputs``), ``V`` = ``config.view_dim``,
    ``d`` = ``config.out_dim(branch)``. Leading dimensions ``...`` are arbitrary; a view
    specification broadcasts against them (one ``(V,)`` vector for a whole image works).
    """

    norm_eps = NORM_EPS
    """eps of the L2 normalisations (for evaluators of the same function)."""

    def __init__(self, config: NetworkConfig, generator: torch.Generator | None = None):
        super().__init__()
        self.config = config
        c = config
        self.generator = generator
        self.sensitive_patterns = self.insensitive_patterns = None
        self.sensitive_mlp = self.insensitive_pre = self.insensitive_post = self.combine = None
        in_s = c.raw_inputs if c.raw_mode else c.m_sensitive
        in_i = c.raw_inputs if c.raw_mode else c.m_insensitive
        if c.has_sensitive:
            if not c.raw_mode:
                self.sensitive_patterns = PatternLayer(c.n_leds, c.m_sensitive, c.noise_sigma, generator, c.sensor_noise)
            self.sensitive_mlp = mlp(in_s + c.view_dim, c.sensitive_widths, c.d_sensitive, c.leaky_slope)
        if c.has_insensitive:
            if not c.raw_mode:
                self.insensitive_patterns = PatternLayer(c.n_leds, c.m_insensitive, c.noise_sigma, generator, c.sensor_noise)
            self.insensitive_pre = mlp(in_i, c.insensitive_pre_widths, None, c.leaky_slope)
            pre_dim = c.insensitive_pre_widths[-1] if c.insensitive_pre_widths else in_i
            self.insensitive_post = mlp(pre_dim + c.view_dim, c.insensitive_post_widths, c.d_insensitive, c.leaky_slope)
        if c.branch == "both":
            d = c.d_sensitive + c.d_insensitive
            self.combine = nn.Linear(d, d, bias=False)
            with torch.no_grad():
                self.combine.weight.copy_(torch.eye(d))

    # ------------------------------------------------------------------ helpers
    def set_generator(self, generator: torch.Generator | None) -> None:
        """Use ``generator`` for all training noise (pattern layers and raw-input mode)."""
        self.generator = generator
        for layer in (self.sensitive_patterns, self.insensitive_patterns):
            if layer is not None:
                layer.generator = generator

    @property
    def combine_weight(self) -> torch.Tensor | None:
        """The ``(d, d)`` combine matrix (what the loss regularises), ``None`` for a single-branch model."""
        return None if self.combine is None else self.combine.weight

    def pattern_matrix(self) -> torch.Tensor:
        """All normalised patterns ``(m, L)``: the sensitive branch's rows first, then the insensitive's.

        This is the order of ``export_patterns`` and of the measurement axis that
        ``split_measurements`` takes apart.
        """
        if self.config.raw_mode:
            raise LumimvsError("a raw-input model has no lighting patterns")
        rows = [p.normalized_weight() for p in (self.sensitive_patterns, self.insensitive_patterns) if p is not None]
        return torch.cat(rows, dim=0)

    def patterns_sha256(self) -> str:
        """SHA-256 of the pattern layers' weights as stored (float32 bits, sensitive branch first): two
        models with this digest light the same photos, whatever else differs (a ``--freeze-patterns``
        fine-tune and its parent, or two such siblings)."""
        if self.config.raw_mode:
            raise LumimvsError("a raw-input model has no lighting patterns")
        h = hashlib.sha256()
        for layer in (self.sensitive_patterns, self.insensitive_patterns):
            w = np.ascontiguousarray(layer.weight.detach().cpu().numpy(), "<f4") if layer is not None else np.zeros(0, "<f4")
            h.update(np.asarray(w.shape, "<i8").tobytes() + w.tobytes())
        return h.hexdigest()

    def split_measurements(self, measurements: torch.Tensor) -> tuple[torch.Tensor | None, torch.Tensor | None]:
        """``(..., m)`` measurements in ``pattern_matrix`` order -> ``(meas_sens, meas_insens)``.

        In raw-input mode both branches get the whole vector. An absent branch gets ``None``.
        """
        c = self.config
        if measurements.shape[-1] != c.n_measurements:
            raise ValueError(f"expected {c.n_measurements} measurements in the last axis, got shape {tuple(measurements.shape)}")
        if c.raw_mode:
            return (measurements if c.has_sensitive else None, measurements if c.has_insensitive else None)
        s = measurements[..., : c.m_sensitive] if c.has_sensitive else None
        i = measurements[..., c.m_sensitive:] if c.has_insensitive else None
        return s, i

    def mlp_layers(self) -> dict[str, MLPLayers | None]:
        """Each MLP of the network as ``MLPLayers`` (``None`` where the model lacks it): ``sensitive``,
        ``insensitive_pre``, ``insensitive_post``; and ``combine``, the combine layer's
        ``(d, d)`` weight (``None`` for one branch). What an evaluator of the same function reads
        (``lumimvs.model.inference``), so that the architecture is defined here only."""
        layers = {k: None if m is None else MLPLayers.of(m) for k, m in (
            ("sensitive", self.sensitive_mlp), ("insensitive_pre", self.insensitive_pre),
            ("insensitive_post", self.insensitive_post))}
        return {**layers, "combine": self.combine_weight}

    def resolve_branch(self, branch: str | None) -> str:
        """``branch`` (default the model's own), checked against the branches the model has."""
        return self._resolve_branch(branch)

    def _resolve_branch(self, branch: str | None) -> str:
        branch = branch or self.config.branch
        if branch not in BRANCHES:
            raise ValueError(f"branch must be one of {BRANCHES}, got {branch!r}")
        if self.config.branch != "both" and branch != self.config.branch:
            raise ValueError(f"this model has only the {self.config.branch} branch, cannot output {branch!r}")
        return branch

    # ------------------------------------------------------------------ forward
    def measure(self, lumitexels: torch.Tensor, branch: str | None = None) -> tuple[torch.Tensor | None, torch.Tensor | None]:
        """Lumitexels ``(..., L)`` -> ``(meas_sens (..., m_s), meas_insens (..., m_i))``.

        Noisy in training mode. In raw-input mode the input is the raw measurement vector: one noise
        draw, shared by both branches (it is one physical measurement). Branches not needed for
        ``branch`` get ``None``.
        """
        branch = self._resolve_branch(branch)
        want_s = branch in ("both", "sensitive")
        want_i = branch in ("both", "insensitive")
        c = self.config
        if c.raw_mode:
            if lumitexels.shape[-1] != c.raw_inputs:
                raise ValueError(f"expected {c.raw_inputs} raw measurements in the last axis, got shape {tuple(lumitexels.shape)}")
            x = multiplicative_noise(lumitexels, c.noise_sigma, self.generator) if self.training else lumitexels
            return (x if want_s else None, x if want_i else None)
        s = self.sensitive_patterns(lumitexels) if want_s else None
        i = self.insensitive_patterns(lumitexels) if want_i else None
        return s, i

    def features_from_measurements(self, meas_sens: torch.Tensor | None, meas_insens: torch.Tensor | None,
                                   view_spec: torch.Tensor, branch: str | None = None) -> torch.Tensor:
        """Measurements -> features ``(..., d)``; no noise is added (real photos bring their own).

        Args:
            meas_sens: ``(..., m_s)`` (or ``None`` when the sensitive branch is not needed).
            meas_insens: ``(..., m_i)`` (or ``None`` when the insensitive branch is not needed).
            view_spec: ``(..., V)`` or anything broadcastable to it, e.g. ``(V,)``.
            branch: ``"both"`` (combined feature), ``"sensitive"`` / ``"insensitive"`` (that
                branch's unit code, for pre-training); default ``config.branch``.
        """
        branch = self._resolve_branch(branch)
        codes = []
        if branch in ("both", "sensitive"):
            if meas_sens is None:
                raise ValueError("the sensitive branch needs meas_sens")
            codes.append(self._sensitive_code(meas_sens, view_spec))
        if branch in ("both", "insensitive"):
            if meas_insens is None:
                raise ValueError("the insensitive branch needs meas_insens")
            codes.append(self._insensitive_code(meas_insens, view_spec))
        if branch != "both":
            return codes[0]
        return self.combine(torch.cat(codes, dim=-1))

    def forward(self, lumitexels: torch.Tensor, view_spec: torch.Tensor, branch: str | None = None) -> torch.Tensor:
        """Lumitexels ``(..., L)`` + view specifications ``(..., V)`` -> features ``(..., d)``."""
        return self.features_from_measurements(*self.measure(lumitexels, branch), view_spec, branch)

    def fast_features(self, measurements: torch.Tensor, view_spec: torch.Tensor, branch: str | None = None,
                      batch: int | None = None) -> torch.Tensor:
        """Inference only: ``features_from_measurements(*split_measurements(measurements), view_spec, branch)``.

        ``measurements (N, m)``, ``view_spec (N, V)`` or ``(V,)``; the same features up to float
        rounding, closer to the matmul rate (``lumimvs.model.inference``), without autograd.
        The evaluator is built from the current weights on every call (copying them costs a few
        ms, far less than a call of thousands of rows), so it can never use stale weights.
        """
        from lumimvs.model.inference import DEFAULT_BATCH, FeatureInference

        return FeatureInference(self, batch or DEFAULT_BATCH, branch).features(measurements, view_spec)

    def _with_view(self, x: torch.Tensor, view_spec: torch.Tensor) -> torch.Tensor:
        view = torch.as_tensor(view_spec, dtype=x.dtype, device=x.device)
        if view.shape[-1:] != (self.config.view_dim,):
            raise ValueError(f"expected view specifications with {self.config.view_dim} entries in the last axis, got shape {tuple(view.shape)}")
        return torch.cat([x, view.expand(*x.shape[:-1], self.config.view_dim)], dim=-1)

    def _sensitive_code(self, meas: torch.Tensor, view_spec: torch.Tensor) -> torch.Tensor:
        scale = self.config.effective_input_scale  # see NetworkConfig.input_scale
        if scale != 1.0:
            meas = meas * scale
        return F.normalize(self.sensitive_mlp(self._with_view(meas, view_spec)), dim=-1, eps=NORM_EPS)

    def _insensitive_code(self, meas: torch.Tensor, view_spec: torch.Tensor) -> torch.Tensor:
        x = F.normalize(meas, dim=-1, eps=NORM_EPS)  # only the ratios of the measurements count
        x = self.insensitive_pre(x)
        x = self.insensitive_post(self._with_view(x, view_spec))
        return F.normalize(x, dim=-1, eps=NORM_EPS)
