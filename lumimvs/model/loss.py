"""The training loss: E1 of L2-Net as the paper modifies it, plus a regulariser on the combine layer.

``L = L_main + lambda * L_reg`` (paper, "Loss Function").

``L_main``: for ``k`` points seen in two views with features ``h1_i``, ``h2_i``, the distances
``d_ij = ||h1_i - h2_j||`` are turned into relative similarities by a softmax of ``-d`` along rows
and along columns::

    s_row_ij = exp(-d_ij) / sum_a exp(-d_ia)        s_col_ij = exp(-d_ij) / sum_a exp(-d_aj)
    L_main   = -1/2 (sum_a log s_col_aa + sum_a log s_row_aa)

The paper prints ``exp(+d_ij)``; that is a typo (DESIGN.md): minimising the loss must pull the
matching pair ``(i, i)`` together and push the others apart, which needs ``exp(-d)`` (L2-Net's
``exp(2 - d)`` is the same softmax). The sum over the ``k`` pairs is *not* averaged, so the value is
comparable with the paper's Table 1: when all distances are equal (e.g. identical features for
every point) every ``s`` is ``1/k`` and ``L_main = k ln k`` exactly (80.47 at ``k = 25``); random
features come out a little above that.
"""

from __future__ import annotations

import torch


def pairwise_distances(h1: torch.Tensor, h2: torch.Tensor) -> torch.Tensor:
    """``(k, d), (k, d) -> (k, k)`` Euclidean distances ``D[i, j] = ||h1_i - h2_j||``.

    Computed from the differences, not from ``|a|^2 + |b|^2 - 2 a.b`` (which cancels badly for
    the near-identical matching pairs that training produces). ``vector_norm``'s gradient at a zero
    difference is 0, not NaN, so identical features are safe.
    """
    return torch.linalg.vector_norm(h1[:, None, :] - h2[None, :, :], dim=-1)


def e1_loss(h1: torch.Tensor, h2: torch.Tensor) -> torch.Tensor:
    """``L_main``: ``h1 (k, d)``, ``h2 (k, d)`` (row ``i`` of both = point ``i`` in view 1 / view 2) -> scalar."""
    if h1.ndim != 2 or h1.shape != h2.shape:
        raise ValueError(f"expected two (k, d) feature batches of the same shape, got {tuple(h1.shape)} and {tuple(h2.shape)}")
    neg_d = -pairwise_distances(h1, h2)
    # log_softmax: the log of the softmax without overflow/underflow of exp.
    log_s_row = torch.log_softmax(neg_d, dim=1)  # normalised over j for each row i
    log_s_col = torch.log_softmax(neg_d, dim=0)  # normalised over i for each column j
    return -0.5 * (torch.diagonal(log_s_col).sum() + torch.diagonal(log_s_row).sum())


def regularizer(weight: torch.Tensor | None, kind: str = "fro") -> torch.Tensor:
    """``L_reg`` of the last (combine) layer's weight matrix ``(d, d)``.

    The paper writes ``L_reg = sum_w ||w||_2`` over "a weight in that layer" and DESIGN.md
    ``lambda * ||W_combine||``. The default ``"fro"`` reads it as the L2 (Frobenius) norm of the
    whole matrix, ``sqrt(sum W_ij^2)``: a scale penalty that stops the combine layer from
    inflating all distances (which alone lowers ``L_main``) while leaving its direction free.
    ``"l1"`` is the literal per-weight reading ``sum |W_ij|``; ``"rows"`` sums the L2 norms of
    the rows. ``None`` (a single-branch model) gives 0.
    """
    if weight is None:
        return torch.zeros(())
    if kind == "fro":
        return torch.linalg.vector_norm(weight.flatten())
    if kind == "l1":
        return weight.abs().sum()
    if kind == "rows":
        return torch.linalg.vector_norm(weight, dim=1).sum()
    raise ValueError(f"kind must be 'fro', 'l1' or 'rows', got {kind!r}")


def consistency_loss(h1: torch.Tensor, h2: torch.Tensor, eps: float = 1e-12) -> torch.Tensor:
    """How differently neighbouring points' features differ in two views, relative to how much they differ.

    ``h1, h2 (G, c, d)``: ``G`` clusters of ``c`` neighbouring points in views 1 and 2. Per cluster,
    ``D = h - mean over the cluster``; the term is ``|D1 - D2|^2 / (|D1|^2 + |D2|^2)``, averaged over
    the clusters: 0 when the features within a cluster differ in the same way in both views (a window
    of them correlates alike), 2 when the differences are opposite. A feature offset shared by a
    cluster costs nothing (the NCC ignores it too), nor does a scale common to both views. What it
    does in training: docs/results.md, "A local-consistency term in training"."""
    d1 = h1 - h1.mean(dim=1, keepdim=True)
    d2 = h2 - h2.mean(dim=1, keepdim=True)
    num = (d1 - d2).pow(2).sum(dim=(1, 2))
    den = d1.pow(2).sum(dim=(1, 2)) + d2.pow(2).sum(dim=(1, 2))
    return (num / (den + eps)).mean()


def total_loss(h1: torch.Tensor, h2: torch.Tensor, combine_weight: torch.Tensor | None, lam: float = 3.0,
               reg_kind: str = "fro") -> torch.Tensor:
    """``L = e1_loss(h1, h2) + lam * regularizer(combine_weight)`` (the paper: ``lam = 3``)."""
    main = e1_loss(h1, h2)
    if combine_weight is None or lam == 0:
        return main
    return main + lam * regularizer(combine_weight, reg_kind).to(main)
