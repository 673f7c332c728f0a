"""The learnable lighting-pattern layer and the export of its patterns for acquisition.

A lighting pattern is a vector of LED intensities ``I (L,)``; the measurement of a surface point
under it is ``B = I . c`` with ``c (L,)`` the point's lumitexel (paper Eq. 2). The network learns
``m`` patterns as an unconstrained ``(m, L)`` matrix whose rows are L2-normalised before use: the
normalisation keeps the multiplicative training noise meaningful (a pattern cannot grow to drown
it) and makes the patterns physically realisable after scaling.

A learned row has negative entries, which no LED can emit. For capture each normalised row ``W``
is split into ``W+ = max(W, 0)`` and ``W- = max(-W, 0)``, each divided by its own maximum so the
LED values lie in ``[0, 1]``. With ``B+`` and ``B-`` the photographs under the two scaled
patterns, the network's measurement is rebuilt as::

    B = radiometric_scale * (max(W+) * B+ - max(W-) * B-)

(``rebuild_measurements``). ``export_patterns`` writes the scaled patterns as 16-bit PNG pictures
in the LED cross layout and as per-LED ``.npy`` vectors, plus ``patterns.json``.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn

from lumimvs.errors import FormatError
from lumimvs.io.files import atomic_path, check_writable, read_json_document, write_json_atomic
from lumimvs.io.images import read_png, write_png

PATTERNS_FORMAT = "lumimvs.patterns"
PATTERNS_VERSION = 1
PATTERNS_JSON = "patterns.json"
#: Full scale of the 16-bit pattern pictures: LED intensity = pixel / PNG_MAX.
PNG_MAX = 65535
REBUILD_FORMULA = "measurement[i] = radiometric_scale * (scale_pos[i] * B_pos[i] - scale_neg[i] * B_neg[i])"

# Rows shorter than this are treated as zero when normalising (avoids 0/0 for a dead pattern).
_NORM_EPS = 1e-12


def multiplicative_noise(x: torch.Tensor, sigma: float, generator: torch.Generator | None = None) -> torch.Tensor:
    """``x * N(1, sigma)``, elementwise: the paper's training noise on measurements.

    Args:
        x: measurements ``(..., m)``.
        sigma: standard deviation of the factor; ``0`` returns ``x`` unchanged.
        generator: optional ``torch.Generator`` for reproducible noise. The noise is drawn on the
            generator's device and moved to ``x``'s, so a CPU generator also works for GPU inputs.
    """
    if sigma == 0:
        return x
    if generator is None:
        eps = torch.randn(x.shape, dtype=x.dtype, device=x.device)
    else:
        eps = torch.randn(x.shape, dtype=x.dtype, device=generator.device, generator=generator).to(x.device)
    return x * (1.0 + sigma * eps)


class PatternLayer(nn.Module):
    """``m`` learnable lighting patterns over ``L`` LEDs: lumitexels ``(..., L)`` -> measurements ``(..., m)``.

    Args:
        n_leds: ``L``, the lumitexel length (LED count of the rig).
        n_patterns: ``m``, the number of patterns (= measurements).
        noise_sigma: std of the multiplicative ``N(1, sigma)`` noise applied to the measurements in
            training mode only (``model.train()``); evaluation mode is noise-free.
        generator: optional ``torch.Generator`` for the noise (reproducible training, exact resume).
            Not part of the state dict; the trainer saves and restores its state.
        sensor_noise: optional ``lumimvs.model.sensor_noise.SensorNoiseConfig``: in training mode the
            measurements are rebuilt from noisy positive and negative photos instead (the
            multiplicative noise is then not applied).
    """

    def __init__(self, n_leds: int, n_patterns: int, noise_sigma: float = 0.01,
                 generator: torch.Generator | None = None, sensor_noise=None):
        super().__init__()
        if n_leds < 1 or n_patterns < 1:
            raise ValueError(f"need n_leds >= 1 and n_patterns >= 1, got {n_leds}, {n_patterns}")
        if noise_sigma < 0:
            raise ValueError(f"noise_sigma must be >= 0, got {noise_sigma}")
        self.n_leds = int(n_leds)
        self.n_patterns = int(n_patterns)
        self.noise_sigma = float(noise_sigma)
        self.generator = generator
        self.sensor_noise = sensor_noise
        # Stored already unit-norm: with Adam (steps ~lr per entry) the learning speed depends on
        # the entries' size, and unit rows (entries ~ 1/sqrt(L)) keep that independent of the
        # parameterisation. The forward pass renormalises anyway.
        w = torch.randn(self.n_patterns, self.n_leds)
        self.weight = nn.Parameter(w / w.norm(dim=1, keepdim=True))

    def normalized_weight(self) -> torch.Tensor:
        """The patterns in use, ``(m, L)``, each row of unit L2 norm."""
        return self.weight / self.weight.norm(dim=1, keepdim=True).clamp_min(_NORM_EPS)

    def forward(self, lumitexels: torch.Tensor) -> torch.Tensor:
        """``(..., L)`` -> ``(..., m)`` = ``lumitexels @ normalized_weight().T`` (with noise when training)."""
        if lumitexels.shape[-1] != self.n_leds:
            raise ValueError(f"expected lumitexels with {self.n_leds} LEDs in the last axis, got shape {tuple(lumitexels.shape)}")
        if self.training and self.sensor_noise is not None:
            from lumimvs.model.sensor_noise import noisy_measurements

            return noisy_measurements(lumitexels, self.normalized_weight(), self.sensor_noise, self.generator)
        meas = lumitexels @ self.normalized_weight().T
        if self.training:
            meas = multiplicative_noise(meas, self.noise_sigma, self.generator)
        return meas

    def extra_repr(self) -> str:
        noise = f"sensor_noise={self.sensor_noise}" if self.sensor_noise is not None else f"noise_sigma={self.noise_sigma}"
        return f"n_leds={self.n_leds}, n_patterns={self.n_patterns}, {noise}"


# --------------------------------------------------------------------------- split and rebuild
def split_patterns(W) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Split patterns into non-negative, [0, 1]-scaled positive and negative parts.

    Args:
        W: ``(m, L)`` patterns as used by the network (``PatternLayer.normalized_weight()``);
            a numpy array or a torch tensor.

    Returns:
        ``(W_pos_scaled, W_neg_scaled, scale_pos, scale_neg)``: ``(m, L)``, ``(m, L)`` float64 in
        ``[0, 1]`` and ``(m,)``, ``(m,)`` float64 such that
        ``W == scale_pos[:, None] * W_pos_scaled - scale_neg[:, None] * W_neg_scaled``.
        ``scale_pos[i] = max(W+[i])``; a row without a positive (negative) part gets scale 0 and
        an all-zero pattern (a black photo, which rebuilds to the right value: 0).
    """
    if isinstance(W, torch.Tensor):
        W = W.detach().cpu().numpy()
    W = np.asarray(W, dtype=np.float64)
    if W.ndim != 2:
        raise ValueError(f"expected patterns of shape (m, L), got {W.shape}")
    if not np.all(np.isfinite(W)):
        raise ValueError("patterns contain NaN or infinity")
    parts = []
    for part in (np.maximum(W, 0.0), np.maximum(-W, 0.0)):
        scale = part.max(axis=1)
        safe = np.where(scale > 0, scale, 1.0)  # zero rows stay zero instead of 0/0
        parts.append((part / safe[:, None], scale))
    (pos, scale_pos), (neg, scale_neg) = parts
    return pos, neg, scale_pos, scale_neg


def rebuild_measurements(B_pos, B_neg, scale_pos, scale_neg, radiometric_scale: float = 1.0):
    """Network measurements from photographs under the split patterns.

    Args:
        B_pos, B_neg: ``(..., m)`` pixel values under the scaled positive / negative patterns,
            pattern axis last (e.g. ``(H, W, m)`` images or ``(N, m)`` pixels); numpy or torch.
        scale_pos, scale_neg: ``(m,)`` from ``split_patterns`` / ``patterns.json``.
        radiometric_scale: the rig's factor from camera values to lumitexel units.

    Returns:
        ``(..., m)`` = ``radiometric_scale * (scale_pos * B_pos - scale_neg * B_neg)``, same type
        (numpy or torch, dtype and device of ``B_pos``).
    """
    if isinstance(B_pos, torch.Tensor):
        B_neg = torch.as_tensor(B_neg, dtype=B_pos.dtype, device=B_pos.device)
        scale_pos = torch.as_tensor(scale_pos, dtype=B_pos.dtype, device=B_pos.device)
        scale_neg = torch.as_tensor(scale_neg, dtype=B_pos.dtype, device=B_pos.device)
    else:
        B_pos, B_neg = np.asarray(B_pos), np.asarray(B_neg)
        dtype = np.result_type(B_pos.dtype, np.float32)  # integer photos -> float
        B_pos, B_neg = B_pos.astype(dtype, copy=False), B_neg.astype(dtype, copy=False)
        scale_pos, scale_neg = np.asarray(scale_pos, dtype=dtype), np.asarray(scale_neg, dtype=dtype)
    m = scale_pos.shape[-1]
    if B_pos.shape != B_neg.shape or B_pos.shape[-1:] != (m,) or scale_neg.shape != (m,):
        raise ValueError(f"shape mismatch: B_pos {tuple(B_pos.shape)}, B_neg {tuple(B_neg.shape)}, "
                         f"scale_pos {tuple(scale_pos.shape)}, scale_neg {tuple(scale_neg.shape)}; "
                         "expected (..., m), (..., m), (m,), (m,)")
    return radiometric_scale * (scale_pos * B_pos - scale_neg * B_neg)


# --------------------------------------------------------------------------- files
def quantize_16bit(values: np.ndarray) -> np.ndarray:
    """LED values in ``[0, 1]`` -> uint16 ``round(v * 65535)`` (what the PNG pictures store)."""
    values = np.asarray(values, dtype=np.float64)
    return np.round(np.clip(values, 0.0, 1.0) * PNG_MAX).astype(np.uint16)


def write_png16(path: str | Path, image: np.ndarray) -> None:
    """Write a ``(H, W)`` uint16 grey picture as a 16-bit PNG (atomically)."""
    image = np.asarray(image)
    if image.ndim != 2 or image.dtype != np.uint16:
        raise ValueError(f"expected a (H, W) uint16 picture, got {image.shape} {image.dtype}")
    write_png(path, image)


def read_png16(path: str | Path) -> np.ndarray:
    """Read a 16-bit grey PNG as ``(H, W)`` uint16; ``LumimvsError`` naming the file otherwise."""
    image = read_png(path)
    if image.ndim != 2 or image.dtype != np.uint16:
        raise FormatError(path, None, "expected a 16-bit greyscale PNG without alpha")
    return image


def _pattern_files(i: int) -> dict[str, dict[str, str]]:
    return {sign: {"png": f"pattern_{i:02d}_{sign}.png", "npy": f"pattern_{i:02d}_{sign}.npy"}
            for sign in ("pos", "neg")}


def export_patterns(W, layout, out_dir: str | Path, overwrite: bool = False,
                    extra: dict[str, Any] | None = None) -> Path:
    """Write the capture patterns of ``W`` to ``out_dir``; returns the path of ``patterns.json``.

    For every pattern ``i`` (row of ``W``): ``pattern_{i:02d}_pos.png`` / ``_neg.png`` (16-bit
    grey picture of the LED cross, ``layout.to_image``; LED value = pixel / 65535, pixels
    without an LED are 0) and ``pattern_{i:02d}_pos.npy`` / ``_neg.npy`` (exact ``(L,)`` float32
    LED values). The PNG values are quantised to 1/65535; a rig that can only display them gets
    measurements within about ``8e-6 * sum(c)`` of the exact ones. ``patterns.json`` lists the
    patterns in capture order with their files, ``scale_pos`` / ``scale_neg``, ``n_leds``, the
    layout and the rebuild formula; it is written last, so its presence marks a complete export.

    Args:
        W: ``(m, L)`` normalised patterns (``PatternLayer.normalized_weight()``, or for a two-branch
            network ``FeatureNet.pattern_matrix()``), numpy or torch.
        layout: the rig's ``lumimvs.rig.layout.BoxLayout`` with ``layout.n_leds == L``.
        out_dir: output folder (created).
        overwrite: replace existing files; otherwise an existing output raises ``OutputExistsError``
            before anything is written.
        extra: additional JSON-serialisable entries for ``patterns.json`` (e.g. which patterns feed
            which branch, the model's fingerprint).
    """
    pos, neg, scale_pos, scale_neg = split_patterns(W)
    m, n_leds = pos.shape
    if layout.n_leds != n_leds:
        raise ValueError(f"patterns have {n_leds} LEDs but the layout has {layout.n_leds}")
    out_dir = Path(out_dir)
    files = [_pattern_files(i) for i in range(m)]
    # Check every output before writing any, so a refused export leaves nothing half-replaced.
    for name in [PATTERNS_JSON] + [f[s][k] for f in files for s in f for k in f[s]]:
        check_writable(out_dir / name, overwrite)
    out_dir.mkdir(parents=True, exist_ok=True)

    entries = []
    for i in range(m):
        entry: dict[str, Any] = {"index": i}
        for sign, values, scale in (("pos", pos[i], scale_pos[i]), ("neg", neg[i], scale_neg[i])):
            values32 = values.astype(np.float32)
            with atomic_path(out_dir / files[i][sign]["npy"]) as tmp:
                np.save(tmp, values32)
            write_png16(out_dir / files[i][sign]["png"], layout.to_image(quantize_16bit(values32)))
            entry[sign] = {**files[i][sign], "scale": float(scale), "empty": bool(scale == 0)}
        entries.append(entry)

    doc = {
        "format": PATTERNS_FORMAT,
        "version": PATTERNS_VERSION,
        "n_patterns": m,
        "n_leds": n_leds,
        "layout": layout.to_dict(),
        "image_shape": list(layout.image_shape),
        "png": {"bit_depth": 16, "max_value": PNG_MAX,
                "meaning": "LED intensity in [0, 1] = pixel / max_value; pixels without an LED are 0"},
        "formula": REBUILD_FORMULA,
        "capture_order": [{"pattern": i, "sign": s, "file": files[i][s]["png"]} for i in range(m) for s in ("pos", "neg")],
        "patterns": entries,
        "scale_pos": [float(v) for v in scale_pos],
        "scale_neg": [float(v) for v in scale_neg],
    }
    if extra:
        clash = set(extra) & set(doc)
        if clash:
            raise ValueError(f"extra entries would replace reserved keys: {sorted(clash)}")
        doc.update(extra)
    return write_json_atomic(out_dir / PATTERNS_JSON, doc)


def load_exported_patterns(directory: str | Path) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Read an ``export_patterns`` folder back.

    Returns:
        ``(W_pos, W_neg, scale_pos, scale_neg)``: ``(m, L)`` float32 scaled LED values in [0, 1]
        (from the exact ``.npy`` files) and ``(m,)`` float64 scales, in pattern order.

    Raises:
        LumimvsError (a ``FormatError``) naming the file for a missing folder or file, invalid JSON,
        or contents that disagree with ``patterns.json``.
    """
    directory = Path(directory)
    jpath = directory / PATTERNS_JSON
    doc = read_json_document(jpath, PATTERNS_FORMAT, PATTERNS_VERSION, "not a pattern export folder?")
    try:
        m, n_leds = int(doc["n_patterns"]), int(doc["n_leds"])
        entries = doc["patterns"]
        scale_pos = np.asarray(doc["scale_pos"], dtype=np.float64)
        scale_neg = np.asarray(doc["scale_neg"], dtype=np.float64)
    except (KeyError, TypeError, ValueError) as e:
        raise FormatError(jpath, None, f"missing or malformed entry ({e!r})") from None
    if not isinstance(entries, list) or len(entries) != m:
        raise FormatError(jpath, "patterns", f"expected a list of {m} patterns")
    for name, s in (("scale_pos", scale_pos), ("scale_neg", scale_neg)):
        if s.shape != (m,) or not np.all(np.isfinite(s)) or np.any(s < 0):
            raise FormatError(jpath, name, f"expected {m} finite non-negative numbers")

    parts = {"pos": [], "neg": []}
    for i, entry in enumerate(entries):
        for sign in ("pos", "neg"):
            try:
                npy_name, png_name = entry[sign]["npy"], entry[sign]["png"]
            except (KeyError, TypeError):
                raise FormatError(jpath, f"patterns[{i}].{sign}", "missing 'npy' / 'png' file names") from None
            png_path = directory / png_name
            if not png_path.is_file():
                raise FormatError(png_path, None, "no such file (listed in patterns.json)")
            npy_path = directory / npy_name
            if not npy_path.is_file():
                raise FormatError(npy_path, None, "no such file (listed in patterns.json)")
            try:
                values = np.load(npy_path, allow_pickle=False)
            except (OSError, ValueError, EOFError) as e:
                raise FormatError(npy_path, None, f"not a readable .npy file ({e})") from None
            if values.shape != (n_leds,):
                raise FormatError(npy_path, None, f"expected shape ({n_leds},), got {values.shape}")
            if not np.all(np.isfinite(values)) or values.min() < 0 or values.max() > 1:
                raise FormatError(npy_path, None, "LED values must be finite and in [0, 1]")
            parts[sign].append(values.astype(np.float32, copy=False))
    return np.stack(parts["pos"]), np.stack(parts["neg"]), scale_pos, scale_neg
