"""act_normal_equations: the fused C++ Gauss-Newton accumulation against its definition
(sum over points of w J^T J, w J^T r, w |r|^2 with J from act_jacobian), gradients of its
differentiable (composed) path, and forward-mode AD and torch.func transforms."""
from __future__ import annotations

import pytest
import torch

from conftest import (GROUP_NAMES, exp_ref, group, normal_equations_output_gradients, random_points,
                      random_tangents)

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
    composed = G._act_normal_equations_composed(X, p, t, w)
    for a, b in zip(fused, composed):
        assert torch.allclose(a, b, rtol=1e-12, atol=1e-12)
    # with gradients required the public function runs the fused pass in an autograd.Function
    out = G.act_normal_equations(X.clone().requires_grad_(), p, t, w)
    assert out[0].grad_fn.name() == "_FusedNormalEquationsBackward"
    for a, b in zip(out, fused):
        assert torch.equal(a.detach(), b)


@pytest.mark.parametrize("name", GROUP_NAMES)
@pytest.mark.parametrize("dtype", [torch.float64, torch.float32])
def test_fused_backward_equals_composed_gradients(name, dtype):
    """The C++ backward (X's n x n entries, p, target, weights) against autograd of the composed
    path, with an unsymmetric gH."""
    G = group(name)
    inputs = _problem(name, dtype=dtype)
    grads = normal_equations_output_gradients(G, inputs[0].shape[0])
    args = [a.clone().requires_grad_() for a in inputs]
    got = torch.autograd.grad(G.act_normal_equations(*args), args, tuple(g.to(dtype) for g in grads))
    ref_args = [a.detach().double().requires_grad_() for a in inputs]
    ref = torch.autograd.grad(G._act_normal_equations_composed(*ref_args), ref_args, grads)
    # measured: float64 <= 4.2e-16, float32 <= 1.3e-7 relative to each gradient's largest entry
    # (float32 operands are computed in double, the gradients rounded to float32)
    tol = 2e-15 if dtype == F64 else 5e-7
    for what, a, b in zip(("X", "p", "target", "weight"), got, ref):
        assert a.dtype == dtype and a.shape == b.shape
        err = ((a.double() - b).abs().amax() / b.abs().amax()).item()
        assert err < tol, (name, what, err)


@pytest.mark.parametrize("name", GROUP_NAMES)
def test_gradients_along_the_group(name):
    """gradcheck / gradgradcheck of the differentiable path (the fused backward; with
    create_graph, the composed formulas): X = retract(X0, delta), the points, targets, weights."""
    G = group(name)
    X0, p, t, w = _problem(name, B=2, P=3)
    args = [a.clone().requires_grad_() for a in (p, t, w)]
    delta = torch.zeros(2, G.dof, dtype=F64, requires_grad=True)

    def f(delta, p, t, w):
        return G.act_normal_equations(G.retract(X0, delta), p, t, w)

    assert torch.autograd.gradcheck(f, (delta, *args))
    assert torch.autograd.gradgradcheck(f, (delta, *args))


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
    # the differentiable path
    return G._act_normal_equations_composed(X, p, t, w)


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


@pytest.mark.parametrize("name", ["SE3", "SL3", "SO2"])
def test_forward_mode_and_transforms_are_exact(name):
    """forward-mode AD (torch.func.jvp, forward_ad dual tensors) and torch.func.grad take the
    composed path (the fused op has no tangent formula), vmap without gradients the fused op's
    batching rule: their results equal the reverse-mode gradient (the fused backward) and the
    unbatched call."""
    G = group(name)
    X, p, t, w = _problem(name, B=2, P=5)
    cost = lambda p: G.act_normal_equations(X, p, t, w)[2].sum()  # noqa: E731
    pg = p.clone().requires_grad_()
    (grad,) = torch.autograd.grad(cost(pg), pg)
    tangent = torch.randn(p.shape, dtype=F64, generator=torch.Generator().manual_seed(2))
    expected = (grad * tangent).sum()
    _, jvp = torch.func.jvp(cost, (p,), (tangent,))
    with torch.autograd.forward_ad.dual_level():
        dual = torch.autograd.forward_ad.make_dual(p, tangent)
        fwd = torch.autograd.forward_ad.unpack_dual(cost(dual)).tangent
    # measured <= 8.1e-15 relative (tangents pushed forward through the composed ops vs gradients
    # pulled back through the fused backward)
    for got in (jvp, fwd):
        assert torch.allclose(got, expected, rtol=1.6e-14, atol=0)
    # torch.func.grad composes act / act_jacobian, reverse mode runs the fused C++ backward: measured
    # <= 4.0e-16 relative to the largest entry
    assert (torch.func.grad(cost)(p) - grad).abs().amax() <= 1.6e-15 * grad.abs().amax()
    # vmap runs the fused pass through its batching rule: measured equal to the unbatched call
    batched = torch.func.vmap(lambda p: G.act_normal_equations(X, p, t, w))(p[None])
    for a, b in zip(batched, G.act_normal_equations(X, p, t, w)):
        assert (a[0] - b).abs().amax() <= 8e-16 * b.abs().amax()
