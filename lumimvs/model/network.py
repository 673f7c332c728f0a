"""The photometric feature transform: two branches (intensity-sensitive and -insensitive) + a linear combine.

Per branch, a pattern layer (the lighting patterns of acquisition, ``PatternLayer``) turns a
lumitexel into a few measurements; an MLP turns those measurements plus the view specification
``[cos theta, sin theta]`` into a unit code. The intensity-insensitive branch normalises its
measurements first (so only their ratios count) and sees the view specification only after its
first five layers. The two codes are concatenated and mixed by a square linear layer without bias,
initialised to the identity (paper, "Our Network"; DESIGN.md, "Network and training").

In raw-input mode (DiLiGenT-MV) there is no pattern layer: the same raw measurement vector goes to
both branches.

The model on disk is a folder with ``model.pt`` (the state dict) and ``model.json`` (the model
card: format, configuration, checksum of ``model.pt``, rig fingerprint, training facts).
"""

from __future__ import annotations

import dataclasses
import datetime
import hashlib
import io
import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from lumimvs.errors import FormatError, LumimvsError
from lumimvs.io.files import atomic_path, check_writable, read_json_document, write_text_atomic
from lumimvs.model.patterns import PatternLayer, multiplicative_noise
from lumimvs.model.sensor_noise import SensorNoiseConfig

MODEL_FORMAT = "lumimvs.model"
MODEL_VERSION = 1
WEIGHTS_FILE = "model.pt"
CARD_FILE = "model.json"
BRANCHES = ("both", "sensitive", "insensitive")

# eps of the L2 normalisations: an all-zero input (a black pixel) maps to zero, not to NaN.
NORM_EPS = 1e-12
_NORM_EPS = NORM_EPS


class RigMismatchError(LumimvsError):
    """A model is used with a rig other than the one it was trained for."""


@dataclass
class NetworkConfig:
    """Shape of a ``FeatureNet``. Give exactly one of ``n_leds`` (pattern mode) and ``raw_inputs``."""

    n_leds: int | None = None
    """Lumitexel length ``L`` (the rig's LED count); the input of the pattern layers. ``None`` in raw-input mode."""

    m_sensitive: int = 3
    """Measurements (= learned patterns) of the intensity-sensitive branch. The paper's text says 3,
    the authors' code used 5 (with ``m_insensitive=3``). 0 when that branch is absent. Unused in raw-input mode."""

    m_insensitive: int = 5
    """Measurements of the intensity-insensitive branch (paper's text: 5). 0 when absent. Unused in raw-input mode."""

    d_sensitive: int = 8
    """Code length ``d1`` of the intensity-sensitive branch."""

    d_insensitive: int = 8
    """Code length ``d2`` of the intensity-insensitive branch; the feature length is ``d1 + d2`` (16)."""

    sensitive_widths: tuple[int, ...] = (128, 256, 512, 1024, 1024, 512, 256, 64)
    """Hidden widths of the sensitive MLP; a last fc layer maps to ``d_sensitive`` (9 fc layers in all)."""

    insensitive_pre_widths: tuple[int, ...] = (128, 256, 128, 64, 8)
    """Widths of the insensitive fc layers before the view specification is concatenated (5 layers)."""

    insensitive_post_widths: tuple[int, ...] = (256, 512, 512, 256, 128)
    """Hidden widths of the insensitive fc layers after the concatenation; a last fc layer maps to ``d_insensitive``."""

    view_dim: int = 2
    """Length of the view specification (``[cos theta, sin theta]`` = 2; extra terms allowed)."""

    noise_sigma: float = 0.01
    """Std of the multiplicative ``N(1, sigma)`` measurement noise in training mode."""

    raw_inputs: int | None = None
    """Raw-input mode: no pattern layer; this many raw measurements (e.g. 96 DiLiGenT-MV lights) go into both branches."""

    leaky_slope: float = 0.2
    """Negative slope of the LeakyReLU between fc layers (not after a branch's last layer)."""

    input_scale: float | None = None
    """Fixed factor applied to the measurements where they enter the branch MLPs (not part of the
    measurement itself, so exported patterns and ``measure`` stay physical). A lumitexel entry is
    about ``1/L`` (a white point under full-on light measures about 1), so a unit-norm pattern
    measures about ``1/sqrt(L)`` (0.006 on the paper rig): far below the view specification's
    scale, which makes the intensity-sensitive branch learn slowly with Adam at lr 1e-4 (300 steps
    on lightstage-lite: held-out L_main 68.3 unscaled vs 61.9 scaled). ``None`` (default) means
    ``sqrt(n_leds)`` in pattern mode and 1 in raw-input mode; ``effective_input_scale`` resolves it.
    The insensitive branch L2-normalises its measurements, so only the sensitive branch is affected."""

    branch: str = "both"
    """Which branches the model has: ``"both"`` (two branches + combine), ``"sensitive"`` or
    ``"insensitive"`` (a single branch, for the ablation of the paper's Table 1)."""

    sensor_noise: SensorNoiseConfig | None = None
    """Training noise of the pattern layers: ``None`` (default) multiplies the measurements by
    ``N(1, noise_sigma)``; a ``SensorNoiseConfig`` (or a dict of its fields) rebuilds them from
    noisy positive and negative photos instead (``lumimvs.model.sensor_noise``). Pattern mode only;
    left out of ``to_dict`` when ``None``, so older cards and run configurations read the same."""

    def __post_init__(self):
        for name in ("sensitive_widths", "insensitive_pre_widths", "insensitive_post_widths"):
            setattr(self, name, tuple(getattr(self, name)))  # lists from JSON
        if self.sensor_noise is not None and not isinstance(self.sensor_noise, SensorNoiseConfig):
            try:
                self.sensor_noise = SensorNoiseConfig.from_dict(self.sensor_noise)
            except FormatError as e:
                raise FormatError("<network config>", f"sensor_noise.{e.field}" if e.field else "sensor_noise",
                                  e.problem) from None
        self.validate()

    def validate(self) -> None:
        """Raise ``FormatError`` naming the offending field."""
        def bad(fld, problem):
            raise FormatError("<network config>", fld, problem)

        def pos_int(fld, v, allow_zero=False, most=1 << 16):  # the bound keeps a forged card from allocating terabytes
            if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or not (0 if allow_zero else 1) <= v <= most:
                bad(fld, f"must be a {'non-negative' if allow_zero else 'positive'} integer up to {most}, got {v!r}")

        if self.branch not in BRANCHES:
            bad("branch", f"must be one of {BRANCHES}, got {self.branch!r}")
        if (self.n_leds is None) == (self.raw_inputs is None):
            bad("n_leds", "give exactly one of n_leds (pattern mode) and raw_inputs (raw-input mode)")
        if self.n_leds is not None:
            pos_int("n_leds", self.n_leds, most=1 << 22)
            for fld, present in (("m_sensitive", self.has_sensitive), ("m_insensitive", self.has_insensitive)):
                v = getattr(self, fld)
                pos_int(fld, v, allow_zero=True)
                if present and v == 0:
                    bad(fld, f"the {fld[2:]} branch needs at least one measurement")
                if not present and v != 0:
                    bad(fld, f"must be 0 when branch={self.branch!r} (that branch is absent)")
        else:
            pos_int("raw_inputs", self.raw_inputs)
        for fld in ("d_sensitive", "d_insensitive", "view_dim"):
            pos_int(fld, getattr(self, fld))
        for fld in ("sensitive_widths", "insensitive_pre_widths", "insensitive_post_widths"):
            for w in getattr(self, fld):
                pos_int(fld, w)
        if not (isinstance(self.noise_sigma, (int, float)) and 0 <= self.noise_sigma < 1):
            bad("noise_sigma", f"must be in [0, 1), got {self.noise_sigma!r}")
        if not (isinstance(self.leaky_slope, (int, float)) and 0 <= self.leaky_slope < 1):
            bad("leaky_slope", f"must be in [0, 1), got {self.leaky_slope!r}")
        if self.input_scale is not None and not (
                isinstance(self.input_scale, (int, float)) and not isinstance(self.input_scale, bool)
                and np.isfinite(self.input_scale) and self.input_scale > 0):
            bad("input_scale", f"must be a positive number or null, got {self.input_scale!r}")
        if self.sensor_noise is not None and self.raw_mode:
            bad("sensor_noise", "needs a pattern-mode network (raw inputs have no pos/neg photos)")

    @property
    def has_sensitive(self) -> bool:
        return self.branch in ("both", "sensitive")

    @property
    def has_insensitive(self) -> bool:
        return self.branch in ("both", "insensitive")

    @property
    def effective_input_scale(self) -> float:
        """``input_scale`` resolved: ``sqrt(n_leds)`` (pattern mode) or 1 (raw-input mode) when ``None``."""
        if self.input_scale is not None:
            return float(self.input_scale)
        return 1.0 if self.raw_mode else float(np.sqrt(self.n_leds))

    @property
    def raw_mode(self) -> bool:
        return self.raw_inputs is not None

    @property
    def n_measurements(self) -> int:
        """Measurements per pixel per view: the number of patterns (pattern mode) or ``raw_inputs``."""
        return self.raw_inputs if self.raw_mode else self.m_sensitive + self.m_insensitive

    def out_dim(self, branch: str | None = None) -> int:
        """Feature length of ``branch`` (default: the model's output)."""
        branch = branch or self.branch
        return {"both": self.d_sensitive + self.d_insensitive, "sensitive": self.d_sensitive,
                "insensitive": self.d_insensitive}[branch]

    def to_dict(self) -> dict[str, Any]:
        d = dataclasses.asdict(self)
        for k, v in d.items():
            if isinstance(v, tuple):
                d[k] = list(v)
        if d["sensor_noise"] is None:
            del d["sensor_noise"]
        return d

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> NetworkConfig:
        if not isinstance(d, dict):
            raise FormatError("<network config>", None, "expected an object")
        known = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(d) - known)
        if unknown:
            raise FormatError("<network config>", unknown[0], f"unknown field (known: {sorted(known)})")
        return cls(**d)


def view_spec_from_angle(theta: torch.Tensor) -> torch.Tensor:
    """Turntable angles ``(...)`` (radians) -> view specifications ``(..., 2)`` = ``[cos, sin]``."""
    theta = torch.as_tensor(theta)
    return torch.stack([torch.cos(theta), torch.sin(theta)], dim=-1)


def _mlp(in_dim: int, widths: tuple[int, ...], out_dim: int | None, slope: float) -> nn.Sequential:
    """fc layers ``in_dim -> widths... [-> out_dim]``, LeakyReLU after every layer but an ``out_dim`` one.

    With ``out_dim=None`` the last layer of ``widths`` is followed by an activation too (it feeds
    a concatenation inside the branch, not the branch output).
    """
    layers: list[nn.Module] = []
    d = in_dim
    for w in widths:
        lin = nn.Linear(d, w)
        # He init for LeakyReLU keeps the activation scale through 9 layers (PyTorch's default
        # shrinks it by ~sqrt(3) per layer); biases start at 0.
        nn.init.kaiming_normal_(lin.weight, a=slope, nonlinearity="leaky_relu")
        nn.init.zeros_(lin.bias)
        layers += [lin, nn.LeakyReLU(slope)]
        d = w
    if out_dim is not None:
        lin = nn.Linear(d, out_dim)
        nn.init.xavier_normal_(lin.weight)
        nn.init.zeros_(lin.bias)
        layers.append(lin)
    return nn.Sequential(*layers)


@dataclass(frozen=True)
class MLPLayers:
    """An MLP of ``_mlp`` as data: its fc layers in order, the LeakyReLU slope, and whether the
    last fc layer is activated too (every other one is)."""

    linears: tuple[nn.Linear, ...]
    slope: float
    act_last: bool

    @classmethod
    def of(cls, seq: nn.Sequential) -> MLPLayers:
        mods = list(seq)
        linears = tuple(m for m in mods if isinstance(m, nn.Linear))
        acts = [m for m in mods if isinstance(m, nn.LeakyReLU)]
        act_last = bool(mods) and isinstance(mods[-1], nn.LeakyReLU)
        expected = [x for lin in linears for x in (lin, "act")][: 2 * len(linears) - (not act_last)]
        got = [m if isinstance(m, nn.Linear) else "act" for m in mods]
        if got != expected or len({a.negative_slope for a in acts}) > 1:
            raise ValueError(f"not an MLP of fc layers each followed by one LeakyReLU: {seq}")
        return cls(linears, float(acts[0].negative_slope) if acts else 0.0, act_last)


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
            self.sensitive_mlp = _mlp(in_s + c.view_dim, c.sensitive_widths, c.d_sensitive, c.leaky_slope)
        if c.has_insensitive:
            if not c.raw_mode:
                self.insensitive_patterns = PatternLayer(c.n_leds, c.m_insensitive, c.noise_sigma, generator, c.sensor_noise)
            self.insensitive_pre = _mlp(in_i, c.insensitive_pre_widths, None, c.leaky_slope)
            pre_dim = c.insensitive_pre_widths[-1] if c.insensitive_pre_widths else in_i
            self.insensitive_post = _mlp(pre_dim + c.view_dim, c.insensitive_post_widths, c.d_insensitive, c.leaky_slope)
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
        return F.normalize(self.sensitive_mlp(self._with_view(meas, view_spec)), dim=-1, eps=_NORM_EPS)

    def _insensitive_code(self, meas: torch.Tensor, view_spec: torch.Tensor) -> torch.Tensor:
        x = F.normalize(meas, dim=-1, eps=_NORM_EPS)  # only the ratios of the measurements count
        x = self.insensitive_pre(x)
        x = self.insensitive_post(self._with_view(x, view_spec))
        return F.normalize(x, dim=-1, eps=_NORM_EPS)


# --------------------------------------------------------------------------- save / load
def _jsonable(o):
    if isinstance(o, (np.generic,)):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, torch.Tensor):
        return o.tolist()
    if isinstance(o, Path):
        return str(o)
    raise TypeError(f"not JSON serialisable: {type(o).__name__}")


def _sha256(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def save_model(net: FeatureNet, directory: str | Path, card: dict[str, Any] | None = None,
               overwrite: bool = False) -> Path:
    """Write ``directory/model.pt`` (state dict, CPU tensors) and ``directory/model.json`` (model card).

    The card holds ``format``, ``version``, ``config``, ``n_patterns``, ``weights`` (file name),
    ``weights_sha256`` (so a truncated or swapped ``model.pt`` is caught on load), ``created``
    (UTC, ISO 8601, unless ``card`` gives it) and every entry of ``card`` — by convention
    ``rig_fingerprint``, ``rig_name``, ``steps``, ``heldout_loss``. ``model.json`` is written last,
    so its presence marks a complete model. Returns the path of ``model.json``.

    Raises ``OutputExistsError`` if either file exists and ``overwrite`` is False.
    """
    directory = Path(directory)
    pt_path, json_path = directory / WEIGHTS_FILE, directory / CARD_FILE
    check_writable(pt_path, overwrite)
    check_writable(json_path, overwrite)
    doc: dict[str, Any] = {
        "format": MODEL_FORMAT,
        "version": MODEL_VERSION,
        "config": net.config.to_dict(),
        "n_patterns": 0 if net.config.raw_mode else net.config.n_measurements,
        "weights": WEIGHTS_FILE,
        "created": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
    }
    card = dict(card or {})
    clash = sorted((set(card) & set(doc)) - {"created"})
    if clash:
        raise ValueError(f"card entries would replace reserved keys: {clash}")
    state = {k: v.detach().cpu().clone() for k, v in net.state_dict().items()}
    payload = io.BytesIO()  # a file object: the archive's inner folder is not named after the temporary file,
    torch.save(state, payload)  # so the same weights are the same bytes (and checksum) wherever they are saved
    data = payload.getvalue()
    with atomic_path(pt_path) as tmp:
        tmp.write_bytes(data)
    digest = hashlib.sha256(data).hexdigest()
    doc.update(card)
    doc["weights_sha256"] = digest
    return write_text_atomic(json_path, json.dumps(doc, indent=2, default=_jsonable) + "\n")


def read_model_card(directory: str | Path) -> dict[str, Any]:
    """The validated ``model.json`` of a model folder (``FormatError`` naming the file otherwise)."""
    json_path = Path(directory) / CARD_FILE
    card = read_json_document(json_path, MODEL_FORMAT, MODEL_VERSION, "not a model folder?")
    if "config" not in card:
        raise FormatError(json_path, "config", "missing")
    return card


#: The model shipped with lumimvs (``--model default``, and what commands use when given none).
DEFAULT_MODEL_DIR = Path(__file__).resolve().parents[1] / "models" / "default"


def resolve_model_dir(spec: str | Path | None) -> Path:
    """``None`` or ``"default"`` -> the shipped model; a training run folder -> its ``model/``."""
    if spec is None or str(spec) == "default":
        if not (DEFAULT_MODEL_DIR / CARD_FILE).is_file():
            raise LumimvsError(f"{DEFAULT_MODEL_DIR}: this install ships no default model yet; "
                               "train one (lumimvs train) and pass --model")
        return DEFAULT_MODEL_DIR
    path = Path(spec)
    if not (path / CARD_FILE).exists() and (path / "model" / CARD_FILE).is_file():
        return path / "model"
    return path


def load_model(directory: str | Path | None, rig=None) -> FeatureNet:
    """Load a model folder written by ``save_model``, on the CPU, in evaluation mode.

    The card is available as ``net.card``. Move the model with ``net.to(device)``.

    Args:
        directory: the model folder, a training run folder, or ``None`` / ``"default"`` for the
            shipped model.
        rig: optional ``lumimvs.rig.rig.Rig`` the model is to be used with; refused
            (``RigMismatchError``) if its ``fingerprint()`` differs from the card's
            ``rig_fingerprint`` or its LED count from the configuration's ``n_leds``.

    Raises:
        LumimvsError naming the file: missing, not valid, truncated, no or another checksum, weights
        that do not fit the configuration, or a rig mismatch.
    """
    directory = resolve_model_dir(directory)
    json_path, pt_path = directory / CARD_FILE, directory / WEIGHTS_FILE
    card = read_model_card(directory)
    try:
        config = NetworkConfig.from_dict(card["config"])
    except FormatError as e:
        raise FormatError(json_path, f"config.{e.field}" if e.field else "config", e.problem) from None
    except TypeError as e:
        raise FormatError(json_path, "config", str(e)) from None

    if rig is not None:
        want, have = card.get("rig_fingerprint"), rig.fingerprint()
        if want is not None and want != have:
            raise RigMismatchError(
                f"{json_path}: the model was trained for rig {card.get('rig_name', '?')!r} (fingerprint {want}), "
                f"not for rig {rig.name!r} (fingerprint {have})")
        if config.n_leds is not None and config.n_leds != rig.n_leds:
            raise RigMismatchError(f"{json_path}: the model expects {config.n_leds} LEDs, rig {rig.name!r} has {rig.n_leds}")

    if not pt_path.is_file():
        raise FormatError(pt_path, None, "no such file")
    want_sha = card.get("weights_sha256")
    if not isinstance(want_sha, str):  # without it a swapped model.pt would run unnoticed
        raise FormatError(json_path, "weights_sha256", f"missing or not a string (the checksum of {WEIGHTS_FILE} that "
                          "loading checks); a model written by lumimvs always has one")
    if _sha256(pt_path) != want_sha:
        raise FormatError(pt_path, None, f"contents do not match the checksum in {CARD_FILE} (truncated or replaced?)")
    try:
        state = torch.load(pt_path, map_location="cpu", weights_only=True)
    except Exception as e:  # torch raises RuntimeError, UnpicklingError, EOFError, ... for bad files
        raise FormatError(pt_path, None, f"cannot be read as a PyTorch state dict ({type(e).__name__}: {e})") from None
    if not isinstance(state, dict):
        raise FormatError(pt_path, None, "expected a state dict")
    net = FeatureNet(config)
    try:
        net.load_state_dict(state, strict=True)
    except RuntimeError as e:
        raise FormatError(pt_path, None, f"weights do not fit the configuration in {CARD_FILE} ({e})") from None
    net.eval()
    net.card = card
    return net
