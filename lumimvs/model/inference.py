"""Inference-only evaluation of a ``FeatureNet``: the same features, closer to the matmul rate.

The plain forward (``FeatureNet.features_from_measurements``) runs ``nn.Sequential`` modules:
every fc layer allocates its output, every LeakyReLU allocates another, and the view
specification is concatenated to the measurements (a further copy). At large batches the
1024-wide activations (64 MB at 16 K rows) do not fit any cache, so the element-wise passes and
the small layers run at memory speed. ``FeatureInference`` evaluates the same function with

* ``torch.addmm`` into preallocated per-layer buffers (bias fused into the GEMM, no allocation);
* ``leaky_relu_`` in place on those buffers;
* chunks of ``batch`` rows (default 1024) so that the activations of one chunk stay in L2/L3;
* the fixed input scale of the sensitive branch folded into its first weight matrix;
* the view specification folded into the first layer after which it enters (a split weight: the
  measurement columns by GEMM, the view columns as one more GEMM, or as a bias when one view
  specification serves the whole input, the usual case of one image);
* the combine layer split into its two column blocks, so the branch codes need no concatenation;
* with several CPU threads, whole chunks per thread (single-threaded GEMMs, a shared queue of
  chunks) instead of every GEMM split across the threads.

It reads the network's layers through ``FeatureNet.mlp_layers`` (the architecture is defined in
``lumimvs.model.network`` only) and is a snapshot of the network's weights when it is built
(``FeatureNet.fast_features`` builds one per call). Results equal the plain forward up to float rounding
(the tests compare both to 1e-5); no autograd graph is recorded.
"""

from __future__ import annotations

import threading
from concurrent.futures import ThreadPoolExecutor

import torch
from torch import nn

DEFAULT_BATCH = 1024
"""Rows per chunk: 1024 x 1024 floats = 4 MB per widest activation, which stays in cache
(docs/results.md, "Feature inference")."""


class _Chain:
    """fc layers ``W_0 .. W_{n-1}`` with LeakyReLU after all (``act_last``) or all but the last.

    The first layer's input columns are split into ``n_main`` measurement columns and the view
    columns (possibly none).
    """

    def __init__(self, mlp, n_main: int, main_scale: float = 1.0):
        layers = mlp.linears  # a ``lumimvs.model.network.MLPLayers``
        w0 = layers[0].weight.detach()
        self.w0_main_t = (w0[:, :n_main] * main_scale).t().contiguous()
        self.w0_view_t = w0[:, n_main:].t().contiguous() if w0.shape[1] > n_main else None
        self.b0 = layers[0].bias.detach().clone()
        self.rest = [(l.weight.detach().t().contiguous(), l.bias.detach().clone()) for l in layers[1:]]
        self.widths = [w0.shape[0]] + [w.shape[1] for w, _ in self.rest]
        self.slope = mlp.slope
        self.act_last = mlp.act_last

    def run(self, x: torch.Tensor, view: torch.Tensor | None, bufs: list[torch.Tensor],
            out: torch.Tensor | None = None) -> torch.Tensor:
        """``x (b, n_main)`` + ``view (b, V)`` -> the last layer's output (in ``out`` if given).

        ``view=None``: the view columns are already in the bias (``fold_view``) or there are none.
        """
        last = len(self.widths) - 1
        h = out if (last == 0 and out is not None) else bufs[0]
        torch.addmm(self._b0 if view is None else self.b0, x, self.w0_main_t, out=h)
        if view is not None and self.w0_view_t is not None:
            h.addmm_(view, self.w0_view_t)
        for i, (wt, b) in enumerate(self.rest, start=1):
            torch.nn.functional.leaky_relu_(h, self.slope)  # every layer but the last is activated
            nxt = out if (i == last and out is not None) else bufs[i]
            torch.addmm(b, h, wt, out=nxt)
            h = nxt
        if self.act_last:
            torch.nn.functional.leaky_relu_(h, self.slope)
        return h

    def fold_view(self, view: torch.Tensor | None) -> None:
        """One view specification ``(V,)`` for all rows: its columns become part of the bias."""
        if view is None or self.w0_view_t is None:
            self._b0 = self.b0
        else:
            self._b0 = torch.addmv(self.b0, self.w0_view_t.t(), view)


def _normalize_(x: torch.Tensor, eps: float) -> torch.Tensor:
    """``F.normalize(x, dim=-1, eps)`` in place: ``x / max(||x||, eps)``."""
    return x.div_(torch.linalg.vector_norm(x, dim=-1, keepdim=True).clamp_min_(eps))


class FeatureInference:
    """Fast inference of ``net.features_from_measurements`` (see the module docstring).

    Args:
        net: the network (any mode, any branch set); its weights are copied now.
        batch: rows per chunk.
        branch: which output, as in ``features_from_measurements`` (default the model's own).
        workers: CPU threads that take chunks from a shared queue, each running single-threaded
            GEMMs (default: ``torch.get_num_threads()`` at call time; always 1 on a GPU). Splitting
            the rows rather than every GEMM means no thread barrier per layer: with PyTorch's own
            threading, a 1024-row chunk has ~20 barriers, and on a machine whose cores are shared
            one descheduled thread stalls every one of them (measured with 2 threads next to other
            jobs: 0.4x the plain forward). While it runs, ``torch.set_num_threads`` is 1 for the
            whole process (restored afterwards).
    """

    def __init__(self, net: nn.Module, batch: int = DEFAULT_BATCH, branch: str | None = None,
                 workers: int | None = None):
        if batch < 1:
            raise ValueError(f"batch must be positive, got {batch}")
        if workers is not None and workers < 1:
            raise ValueError(f"workers must be positive, got {workers}")
        c = net.config
        self.config = c
        self.branch = net.resolve_branch(branch)
        self.eps = net.norm_eps
        self.batch = batch
        self.want_s = self.branch in ("both", "sensitive")
        self.want_i = self.branch in ("both", "insensitive")
        self.d = c.out_dim(self.branch)
        p = next(net.parameters())
        self.device, self.dtype = p.device, p.dtype
        self.workers = workers
        m_s = c.raw_inputs if c.raw_mode else c.m_sensitive
        m_i = c.raw_inputs if c.raw_mode else c.m_insensitive
        self.m_s, self.m_i = m_s, m_i
        layers = net.mlp_layers()
        with torch.no_grad():
            # the sensitive MLP sees cat(meas * scale, view): the scale moves into W_0's columns
            self.sens = _Chain(layers["sensitive"], m_s, main_scale=c.effective_input_scale) if self.want_s else None
            if self.want_i:
                self.pre = _Chain(layers["insensitive_pre"], m_i)
                self.post = _Chain(layers["insensitive_post"], self.pre.widths[-1])
            else:
                self.pre = self.post = None
            if self.branch == "both":
                w = layers["combine"].detach()
                ds = c.d_sensitive
                self.comb_s_t, self.comb_i_t = w[:, :ds].t().contiguous(), w[:, ds:].t().contiguous()
        self._bufs: dict[tuple[int, int], tuple] = {}

    def _buffers(self, worker: int, b: int) -> tuple:
        """Per-layer activations of one worker for a chunk of ``b`` rows."""
        key = (worker, b)
        if key not in self._bufs:
            new = lambda *s: torch.empty(*s, device=self.device, dtype=self.dtype)  # noqa: E731
            sb = [new(b, w) for w in self.sens.widths] if self.sens else None
            pb = [new(b, w) for w in self.pre.widths] if self.pre else None
            qb = [new(b, w) for w in self.post.widths] if self.post else None
            self._bufs[key] = (sb, pb, qb, new(b, self.m_i) if self.pre else None)
        return self._bufs[key]

    def _chunk(self, worker: int, s: int, e: int, x_s, x_i, view, out: torch.Tensor) -> None:
        """Rows ``s:e`` into ``out[s:e]``; ``view`` is ``None`` when folded into the biases."""
        sb, pb, qb, nb = self._buffers(worker, e - s)
        v = None if view is None else view[s:e]
        dst = out[s:e]
        if self.branch == "both":
            hs = _normalize_(self.sens.run(x_s[s:e], v, sb), self.eps)
            xi = torch.nn.functional.normalize(x_i[s:e], dim=-1, eps=self.eps, out=nb)
            hi = _normalize_(self.post.run(self.pre.run(xi, None, pb), v, qb), self.eps)
            torch.mm(hs, self.comb_s_t, out=dst)  # combine(cat(hs, hi)) without the concatenation
            dst.addmm_(hi, self.comb_i_t)
        elif self.branch == "sensitive":
            _normalize_(self.sens.run(x_s[s:e], v, sb, out=dst), self.eps)
        else:
            xi = torch.nn.functional.normalize(x_i[s:e], dim=-1, eps=self.eps, out=nb)
            _normalize_(self.post.run(self.pre.run(xi, None, pb), v, qb, out=dst), self.eps)

    @torch.inference_mode()
    def features_from_measurements(self, meas_sens: torch.Tensor | None, meas_insens: torch.Tensor | None,
                                   view_spec: torch.Tensor, out: torch.Tensor | None = None) -> torch.Tensor:
        """``(N, m_s)``, ``(N, m_i)`` measurements + view ``(N, V)`` or ``(V,)`` -> features ``(N, d)``.

        ``out``: optional preallocated contiguous ``(N, d)`` result.
        """
        x_s = meas_sens if self.want_s else None
        x_i = meas_insens if self.want_i else None
        if (self.want_s and x_s is None) or (self.want_i and x_i is None):
            raise ValueError(f"the {self.branch!r} output needs the measurements of its branches")
        ref = x_s if x_s is not None else x_i
        if ref.dim() != 2:
            raise ValueError(f"expected (N, m) measurements, got shape {tuple(ref.shape)}")
        n = ref.shape[0]
        conv = lambda t: None if t is None else torch.as_tensor(t, device=self.device, dtype=self.dtype)  # noqa: E731
        x_s, x_i = conv(x_s), conv(x_i)
        view = conv(view_spec)
        if view.shape[-1] != self.config.view_dim:
            raise ValueError(f"expected view specifications with {self.config.view_dim} entries in the last axis, got shape {tuple(view.shape)}")
        shared = view.dim() == 1
        for chain in (self.sens, self.post):
            if chain is not None:
                chain.fold_view(view if shared else None)
        if self.pre is not None:
            self.pre.fold_view(None)
        if not shared:
            view = view.expand(n, -1)
        if out is None:
            out = torch.empty(n, self.d, device=self.device, dtype=self.dtype)
        elif out.shape != (n, self.d) or not out.is_contiguous():
            raise ValueError(f"out must be a contiguous ({n}, {self.d}) tensor")
        view = None if shared else view
        starts = range(0, n, self.batch)
        workers = 1 if self.device.type != "cpu" else (self.workers or torch.get_num_threads())
        workers = min(workers, len(starts))
        if workers <= 1:
            for s in starts:
                self._chunk(0, s, min(n, s + self.batch), x_s, x_i, view, out)
            return out
        queue = iter(starts)
        lock = threading.Lock()

        def work(w: int) -> None:
            with torch.inference_mode():  # thread-local: each worker enters it itself
                while True:
                    with lock:
                        s = next(queue, None)
                    if s is None:
                        return
                    self._chunk(w, s, min(n, s + self.batch), x_s, x_i, view, out)

        threads = torch.get_num_threads()
        torch.set_num_threads(1)  # each worker's GEMMs single-threaded (see the class docstring)
        try:
            with ThreadPoolExecutor(workers) as pool:
                list(pool.map(work, range(workers)))  # list(): re-raises a worker's exception
        finally:
            torch.set_num_threads(threads)
        return out

    def features(self, measurements: torch.Tensor, view_spec: torch.Tensor, out: torch.Tensor | None = None) -> torch.Tensor:
        """``(N, m)`` measurements in ``pattern_matrix`` order (or raw inputs) -> ``(N, d)``."""
        c = self.config
        if measurements.shape[-1] != c.n_measurements:
            raise ValueError(f"expected {c.n_measurements} measurements in the last axis, got shape {tuple(measurements.shape)}")
        if c.raw_mode:
            return self.features_from_measurements(measurements, measurements, view_spec, out)
        return self.features_from_measurements(measurements[:, :c.m_sensitive], measurements[:, c.m_sensitive:],
                                               view_spec, out)
