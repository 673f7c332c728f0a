"""E1 loss (L_main) and the combine-layer regulariser."""

import math

import pytest
import torch
import torch.nn.functional as F

from lumimvs.model.loss import consistency_loss, e1_loss, pairwise_distances, regularizer, total_loss


def e1_reference(h1, h2):
    """The paper's formula (with exp(-d)), written as plain loops in double precision."""
    k = len(h1)
    d = [[math.sqrt(sum((float(a) - float(b)) ** 2 for a, b in zip(h1[i], h2[j]))) for j in range(k)] for i in range(k)]
    total = 0.0
    for a in range(k):
        row = sum(math.exp(-d[a][j]) for j in range(k))
        col = sum(math.exp(-d[i][a]) for i in range(k))
        s_row = math.exp(-d[a][a]) / row
        s_col = math.exp(-d[a][a]) / col
        total += math.log(s_col) + math.log(s_row)
    return -0.5 * total


def test_identical_features_give_k_ln_k():
    for k in (1, 7, 25):
        h = torch.randn(1, 16, dtype=torch.float64).expand(k, 16)
        assert e1_loss(h, h).item() == pytest.approx(k * math.log(k), rel=1e-12, abs=1e-12)
    # the paper's "random features" number at k = 25 (features that tell nothing apart)
    h = torch.randn(1, 16, dtype=torch.float64).expand(25, 16)
    assert e1_loss(h, h).item() == pytest.approx(80.47, abs=0.01)


def test_matching_pairs_far_from_the_rest_give_about_zero():
    k = 25
    h1 = 50.0 * torch.eye(k, dtype=torch.float64)  # points 50*sqrt(2) apart
    h2 = h1 + 1e-3 * torch.randn(k, k, dtype=torch.float64)  # each pair nearly coincides
    assert e1_loss(h1, h2).item() < 1e-6
    # and the opposite arrangement (each point nearest to another point's twin) is terrible
    assert e1_loss(h1, h2.roll(1, dims=0)).item() > 1000


def test_matches_loop_reference():
    g = torch.Generator().manual_seed(0)
    for k, d in ((5, 3), (25, 16)):
        h1 = torch.randn(k, d, generator=g, dtype=torch.float64)
        h2 = h1 + 0.5 * torch.randn(k, d, generator=g, dtype=torch.float64)
        assert e1_loss(h1, h2).item() == pytest.approx(e1_reference(h1, h2), rel=1e-10)


def test_random_unit_features_score_about_k_ln_k():
    g = torch.Generator().manual_seed(1)
    k = 25
    vals = [e1_loss(F.normalize(torch.randn(k, 16, generator=g), dim=1),
                    F.normalize(torch.randn(k, 16, generator=g), dim=1)).item() for _ in range(200)]
    mean = sum(vals) / len(vals)
    # Equal distances give exactly k ln k; the spread of random distances adds a little on top.
    assert k * math.log(k) < mean < k * math.log(k) + 1.5


def test_symmetric_in_the_two_views_and_translation_invariant():
    h1, h2 = torch.randn(9, 4, dtype=torch.float64), torch.randn(9, 4, dtype=torch.float64)
    assert e1_loss(h1, h2).item() == pytest.approx(e1_loss(h2, h1).item(), rel=1e-12)
    t = torch.randn(1, 4, dtype=torch.float64)
    assert e1_loss(h1 + t, h2 + t).item() == pytest.approx(e1_loss(h1, h2).item(), rel=1e-10)


def test_gradcheck():
    h1 = torch.randn(6, 4, dtype=torch.float64, requires_grad=True)
    h2 = torch.randn(6, 4, dtype=torch.float64, requires_grad=True)
    assert torch.autograd.gradcheck(e1_loss, (h1, h2))
    w = torch.randn(5, 5, dtype=torch.float64, requires_grad=True)
    for kind in ("fro", "l1", "rows"):
        assert torch.autograd.gradcheck(lambda w: regularizer(w, kind), (w,))


def test_gradient_finite_for_identical_features():
    h = torch.randn(1, 8).expand(5, 8).clone().requires_grad_(True)
    e1_loss(h, h.clone()).backward()
    assert torch.isfinite(h.grad).all()


def test_gradient_pulls_pairs_together():
    h1 = torch.randn(8, 4, dtype=torch.float64)
    h2 = torch.randn(8, 4, dtype=torch.float64, requires_grad=True)
    before = pairwise_distances(h1, h2.detach()).diagonal().sum()
    e1_loss(h1, h2).backward()
    with torch.no_grad():
        after = pairwise_distances(h1, h2 - 1e-3 * h2.grad).diagonal().sum()
    assert after < before


def test_pairwise_distances():
    h1, h2 = torch.randn(4, 3, dtype=torch.float64), torch.randn(4, 3, dtype=torch.float64)
    assert torch.allclose(pairwise_distances(h1, h2), torch.cdist(h1, h2))


def test_regularizer_and_total_loss():
    eye = torch.eye(16)
    assert regularizer(eye).item() == pytest.approx(4.0)  # Frobenius norm of I_16
    assert regularizer(eye, "l1").item() == pytest.approx(16.0)
    assert regularizer(2 * eye, "rows").item() == pytest.approx(32.0)
    assert regularizer(None).item() == 0
    with pytest.raises(ValueError):
        regularizer(eye, "l2")
    h1, h2 = torch.randn(25, 16), torch.randn(25, 16)
    assert total_loss(h1, h2, eye).item() == pytest.approx(e1_loss(h1, h2).item() + 3.0 * 4.0, rel=1e-6)
    assert total_loss(h1, h2, eye, lam=0.5).item() == pytest.approx(e1_loss(h1, h2).item() + 2.0, rel=1e-6)
    assert total_loss(h1, h2, None).item() == pytest.approx(e1_loss(h1, h2).item())
    with pytest.raises(ValueError):
        e1_loss(h1, h2[:5])


def consistency_reference(h1, h2):
    """``consistency_loss`` as loops in double precision: per cluster, the differences to its mean."""
    out = []
    for a, b in zip(h1.tolist(), h2.tolist()):
        c, d = len(a), len(a[0])
        ma = [sum(p[j] for p in a) / c for j in range(d)]
        mb = [sum(p[j] for p in b) / c for j in range(d)]
        da = [[p[j] - ma[j] for j in range(d)] for p in a]
        db = [[p[j] - mb[j] for j in range(d)] for p in b]
        num = sum((x - y) ** 2 for ra, rb in zip(da, db) for x, y in zip(ra, rb))
        den = sum(x * x for r in da for x in r) + sum(y * y for r in db for y in r)
        out.append(num / den)
    return sum(out) / len(out)


def test_consistency_loss_against_loops_and_its_fixed_points():
    g = torch.Generator().manual_seed(0)
    h1 = torch.randn(3, 5, 4, generator=g, dtype=torch.float64)
    h2 = torch.randn(3, 5, 4, generator=g, dtype=torch.float64)
    assert float(consistency_loss(h1, h2)) == pytest.approx(consistency_reference(h1, h2), rel=1e-12)
    offset = torch.randn(3, 1, 4, generator=g, dtype=torch.float64)
    assert float(consistency_loss(h1, h1 + offset)) == pytest.approx(0.0, abs=1e-12)  # a shared offset costs nothing
    assert float(consistency_loss(h1, 3 * h1)) == pytest.approx(4 / 10)                  # a scale between views: (1-3)^2 / (1+9)
    assert float(consistency_loss(5 * h1, 5 * h2)) == pytest.approx(float(consistency_loss(h1, h2)))  # a common one: nothing
    assert float(consistency_loss(h1, -h1)) == pytest.approx(2.0)                        # opposite differences: the most
    h1.requires_grad_(True)
    h2.requires_grad_(True)
    assert torch.autograd.gradcheck(consistency_loss, (h1, h2))
