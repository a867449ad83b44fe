"""act_normal_equations: the fused C++ Gauss-Newton accumulation against its definition
(sum over points of w J^T J, w J^T r, w |r|^2 with J from act_jacobian), and gradients of its
differentiable (composed) path."""
from __future__ import annotations

import pytest
import torch

from conftest import GROUP_NAMES, exp_ref, group, random_points, random_tangents

F64 = torch.float64


def _problem(name, B=4, P=7, dtype=F64):
    X = exp_ref(name, random_tangents(name, B, scale=0.5, seed=11)).to(dtype)
    p = torch.stack([random_points(name, P, seed=20 + i) for i in range(B)]).to(dtype)
    g = torch.Generator().manual_seed(5)
    t = p + 0.05 * torch.randn(p.shape, generator=g, dtype=F64).to(dtype)
    w = torch.rand(B, P, generator=g, dtype=F64).to(dtype) + 0.5
    return X, p, t, w


def _definition(G, X, p, t, w):
    # J_i from autograd of the definition act(exp(delta) X, p_i) at delta = 0 (eq 35)
    Xd, pd, td, wd = (a.double() for a in (X, p, t, w))
    k = G.dof
    B, P, d = pd.shape
    A = torch.zeros(B, k, k, dtype=F64)
    g = torch.zeros(B, k, dtype=F64)
    c = torch.zeros(B, dtype=F64)
    gens = G.generators(dtype=F64)
    for b in range(B):
        def f(delta):
            E = torch.linalg.matrix_exp(torch.einsum("k,kij->ij", delta, gens))
            q = (E @ Xd[b]) @ torch.cat([pd[b], torch.ones(P, 1, dtype=F64)], -1).T if d < Xd.shape[-1] \
                else (E @ Xd[b] @ pd[b].T)
            q = q.T
            return q[:, :d] / q[:, d:] if d < Xd.shape[-1] else q
        r = f(torch.zeros(k, dtype=F64)) - td[b]
        J = torch.autograd.functional.jacobian(f, torch.zeros(k, dtype=F64))  # (P, d, k)
        A[b] = torch.einsum("p,pak,pal->kl", wd[b], J, J)
        g[b] = torch.einsum("p,pak,pa->k", wd[b], J, r)
        c[b] = (wd[b][:, None] * r * r).sum()
    return A, g, c


@pytest.mark.parametrize("name", GROUP_NAMES)
@pytest.mark.parametrize("dtype", [torch.float64, torch.float32])
def test_fused_matches_definition(name, dtype):
    G = group(name)
    X, p, t, w = _problem(name, dtype=dtype)
    A, g, c = G.act_normal_equations(X, p, t, w)
    assert A.dtype == dtype and A.shape == X.shape[:-2] + (G.dof, G.dof)
    Ar, gr, cr = _definition(G, X, p, t, w)
    tol = 1e-11 if dtype == F64 else 2e-5
    for got, ref in ((A, Ar), (g, gr), (c, cr)):
        scale = ref.abs().amax().clamp_min(1)
        assert ((got.double() - ref).abs().amax() / scale) < tol
    assert torch.equal(A, A.transpose(-1, -2))


@pytest.mark.parametrize("name", GROUP_NAMES)
def test_fused_equals_composed_path(name):
    G = group(name)
    X, p, t, w = _problem(name)
    fused = G.act_normal_equations(X, p, t, w)
    composed = G.act_normal_equations(X.clone().requires_grad_(), p, t, w)
    for a, b in zip(fused, composed):
        assert torch.allclose(a, b.detach(), rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize("name", ["SE3", "SL3", "Sim3", "SE2"])
def test_gradients_along_the_group(name):
    G = group(name)
    X0, p, t, w = _problem(name, B=2, P=3)
    pr = p.clone().requires_grad_()
    delta = torch.zeros(2, G.dof, dtype=F64, requires_grad=True)

    def f(delta, pr):
        A, g, c = G.act_normal_equations(G.retract(X0, delta), pr, t, w)
        return A, g, c

    assert torch.autograd.gradcheck(f, (delta, pr))


def test_default_weight_and_errors():
    G = group("SL3")
    X, p, t, w = _problem("SL3")
    A1, g1, c1 = G.act_normal_equations(X, p, t)
    A2, g2, c2 = G.act_normal_equations(X, p, t, torch.ones_like(w))
    assert torch.equal(A1, A2) and torch.equal(g1, g2) and torch.equal(c1, c2)
    with pytest.raises(ValueError, match=r"\(\.\.\., P, 2\)"):
        G.act_normal_equations(X, p[..., :1], t[..., :1], w)
    with pytest.raises(TypeError):
        G.act_normal_equations(X, p.float(), t, w)


def _composed(G, X, p, t, w):
    # the differentiable path: the same function with X requiring a gradient
    return tuple(a.detach() for a in G.act_normal_equations(X.clone().requires_grad_(), p, t, w))


@pytest.mark.parametrize("name", GROUP_NAMES)
def test_fused_path_accepts_what_the_composed_path_accepts(name):
    """Unbatched or broadcast X, broadcast points / targets / weights, an extra leading batch
    dimension and homogeneous points give the composed path's result without a gradient too."""
    G = group(name)
    X, p, t, w = _problem(name)
    n, d = G.matrix_size, G.point_dim
    hom = lambda a: torch.cat([a, torch.ones(a.shape[:-1] + (1,), dtype=a.dtype)], -1)  # noqa: E731
    cases = {
        "unbatched X": (X[0], p, t, w),
        "broadcast points": (X, p[0], t, w),
        "broadcast targets": (X, p, t[0], w),
        "broadcast weights": (X, p, t, w[0]),
        "one weight per problem": (X, p, t, w[:, :1]),
        "leading dimension on X": (X[None].expand(2, *X.shape), p, t, w),
        "unbatched problem": (X[0], p[0], t[0], w[0]),
    }
    if d != n:
        cases["homogeneous points"] = (X, hom(p), hom(t), w)
    for case, args in cases.items():
        fused = G.act_normal_equations(*args)
        composed = _composed(G, *args)
        for a, b in zip(fused, composed):
            assert a.shape == b.shape, (case, a.shape, b.shape)
            # normwise: the two paths sum the same terms in another order
            assert (a - b).abs().max() <= 1e-12 * b.abs().max(), case


@pytest.mark.parametrize("requires_grad", [False, True])
def test_both_paths_reject_the_same_shapes(requires_grad):
    G = group("SE3")
    X, p, t, w = _problem("SE3")
    X = X.clone().requires_grad_(requires_grad)
    bad = {
        r"do not broadcast": (X, p[:, :3], t, w),
        r"targets of shape \(\.\.\., P, 3\)": (X, p, t[..., :2], w),
        r"do not broadcast.*weights \(4, 5\)": (X, p, t, w[:, :5]),
        r"points of shape \(\.\.\., P, 3\) \(Euclidean\) or \(\.\.\., P, 4\)": (X, p[0, 0], t[0, 0], w[0, 0]),
        r"batch|broadcast": (X[:3], p, t, w),
    }
    for pattern, args in bad.items():
        with pytest.raises(ValueError, match=pattern):
            G.act_normal_equations(*args)
    with pytest.raises(TypeError, match="same dtype"):
        G.act_normal_equations(X, p, t, w.float())
    with pytest.raises(TypeError, match="floating-point weight"):
        G.act_normal_equations(X, p, t, (w > 0).long())
