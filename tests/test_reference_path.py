"""Tests of torchlie.reference (the pure-PyTorch reference, the path of devices without C++
kernels) against the definitions.

Definitions used as ground truth (Eade's note): exp = matrix exponential of hat(v), Adj_X a =
vee(X hat(a) X^-1) (eq 17), act = dehom(X [p;1]), jl/jr = derivative of
log(exp(v+d) exp(v)^-1) / log(exp(v)^-1 exp(v+d)) at d = 0.  Tolerances are written as multiples
of the dtype's unit roundoff EPS (2^-53 / 2^-24) with the measured maximum in the comment.
"""
from __future__ import annotations

import math

import mpmath as mp
import numpy as np
import pytest
import scipy.linalg
import torch

import torchlie
import torchlie.testing as tlt
from torchlie import reference as ref
from torchlie._groups import GROUPS
from conftest import OPTABLE, api_ops

F64, F32 = torch.float64, torch.float32
EPS = {F64: 2.0 ** -53, F32: 2.0 ** -24}
NAMES = list(GROUPS)
ROT = {"SO2": [0], "SE2": [2], "Sim2": [2], "Aff2": [2], "SL3": [2], "SO3": [0, 1, 2],
       "SE3": [3, 4, 5], "Sim3": [3, 4, 5]}  # tangent indices of the rotation part
ROT3 = ["SO3", "SE3", "Sim3"]
MATRIX_LOG = ["Aff2", "SL3"]
ALL = pytest.mark.parametrize("name", NAMES)


@pytest.fixture(autouse=True, scope="module")
def _one_thread():
    # The tensors here are tiny; on a shared 2-core machine intra-op threading made
    # torch.linalg.matrix_exp ~1000x slower (measured 120 ms vs 0.15 ms for (2, 14, 14)).
    n = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(n)


def gen(seed):
    return torch.Generator().manual_seed(seed)


def tangent(g, batch, scale, dtype=F64, seed=0):
    v = torch.randn(*batch, g.dof, generator=gen(seed), dtype=F64)
    v = v / torch.linalg.vector_norm(v, dim=-1, keepdim=True) * scale
    return v.to(dtype)


def element(g, batch, scale=1.0, seed=1):
    return torch.linalg.matrix_exp(ref.hat(g, tangent(g, batch, scale, seed=seed)))


def with_rotation(g, angle, batch=(4,), seed=2, rest=0.3):
    """Tangents whose rotation part has norm `angle` exactly (other parts of norm `rest`)."""
    v = tangent(g, batch, rest, seed=seed)
    r = ROT[g.name]
    w = torch.randn(*batch, len(r), generator=gen(seed + 1), dtype=F64)
    v[..., r] = w / torch.linalg.vector_norm(w, dim=-1, keepdim=True) * angle
    return v


def relmax(a, b):
    return ((a - b).abs().max() / b.abs().max().clamp_min(1e-300)).item()


def conj_adjoint(g, X):
    G = torch.tensor(g.generators, dtype=X.dtype)
    Xi = torch.linalg.inv(X)
    return torch.stack([ref.vee(g, X @ G[j] @ Xi) for j in range(g.dof)], -1)


def batch_jacobian(f, x):
    """J[b, i, j] = d f(x)[b, i] / d x[b, j] for row-independent f: (B, k) -> (B, m)."""
    x = x.detach().requires_grad_(True)
    y = f(x)
    rows = [torch.autograd.grad(y[..., i].sum(), x, retain_graph=True)[0] for i in range(y.shape[-1])]
    return torch.stack(rows, -2)


# ---------------------------------------------------------------------------------------------
# exp
# ---------------------------------------------------------------------------------------------
@ALL
def test_exp_vs_matrix_exp(name):
    g = GROUPS[name]
    for scale in [1e-12, 1e-8, 1e-4, 1e-2, 0.3, 1.0, 2.0]:
        v = tangent(g, (64,), scale, seed=3)
        X, Xr = ref.exp(g, v), torch.linalg.matrix_exp(ref.hat(g, v))
        # measured <= 2.2e-15 over all groups and scales (matrix_exp's own error included)
        assert relmax(X, Xr) <= 1e-14, scale


@ALL
def test_exp_at_branch_limits(name):
    # theta^2 = 4 (theta series limit), |lambda| = 2, lambda^2 + theta^2 = 1 (2-D Sim series)
    g = GROUPS[name]
    vs = []
    for a in [1 - 1e-9, 1.0, 1 + 1e-9, 2 - 1e-9, 2.0, 2 + 1e-9]:
        v = with_rotation(g, a, rest=0.0, seed=5)
        if name in ("Sim2", "Sim3"):
            v2 = v.clone()
            v2[..., -1] = a * torch.tensor([1.0, -1.0, 0.6, -0.6])
            vs.append(v2)
        vs.append(v)
    v = torch.cat(vs)
    # measured <= 1.3e-15
    assert relmax(ref.exp(g, v), torch.linalg.matrix_exp(ref.hat(g, v))) <= 64 * EPS[F64]


@ALL
def test_exp_float32(name):
    g = GROUPS[name]
    v = tangent(g, (64,), 1.5, dtype=F32, seed=4)
    X = ref.exp(g, v)
    assert X.dtype == F32
    Xr = torch.linalg.matrix_exp(ref.hat(g, v.double()))
    assert relmax(X.double(), Xr) <= 16 * EPS[F32]  # measured <= 2.5 EPS


@ALL
@pytest.mark.parametrize("dtype", [F32, F64])
def test_exp_zero_is_identity(name, dtype):
    g = GROUPS[name]
    for batch in [(), (3,), (2, 5)]:
        X = ref.exp(g, torch.zeros(*batch, g.dof, dtype=dtype))
        assert torch.equal(X, torch.eye(g.matrix_size, dtype=dtype).expand(*batch, -1, -1))


# ---------------------------------------------------------------------------------------------
# log
# ---------------------------------------------------------------------------------------------
@ALL
def test_log_exp_roundtrip(name):
    g = GROUPS[name]
    for scale in [0.0, 1e-10, 1e-6, 1e-3, 0.3, 1.0, 2.0]:
        v = tangent(g, (64,), scale, seed=6)
        L = ref.log(g, torch.linalg.matrix_exp(ref.hat(g, v)))
        # Absolute error: entries of X near 1 only carry v to absolute precision (e.g. lambda
        # = -log(X[-1,-1])).  Measured <= 3.2e-15 max(scale, 1) (Aff2/SL3), <= 9.2e-16 otherwise.
        assert (L - v).abs().max() <= 64 * EPS[F64] * max(scale, 1.0), scale


@pytest.mark.parametrize("name", [n for n in NAMES if n not in MATRIX_LOG])
def test_log_near_and_at_pi(name):
    # (Aff2 / SL3: no principal log at rotation angle pi, see test_matrix_log_nan)
    g = GROUPS[name]
    for angle in [math.pi - 1e-3, math.pi - 1e-6, math.pi - 1e-9]:
        v = with_rotation(g, angle, seed=7)
        L = ref.log(g, torch.linalg.matrix_exp(ref.hat(g, v)))
        assert (L - v).abs().max() <= 64 * EPS[F64], angle  # measured <= 1.1e-15
    v = with_rotation(g, math.pi, seed=8)
    X = torch.linalg.matrix_exp(ref.hat(g, v))
    L = ref.log(g, X)
    w = L[..., ROT[name]]
    assert torch.allclose(torch.linalg.vector_norm(w, dim=-1), torch.tensor(math.pi, dtype=F64),
                          rtol=0, atol=64 * EPS[F64])
    # equal to v up to the sign of the rotation (the two logs of a half-turn)
    vw = v[..., ROT[name]]
    assert torch.minimum((w - vw).abs().amax(-1), (w + vw).abs().amax(-1)).max() <= 64 * EPS[F64]
    assert relmax(torch.linalg.matrix_exp(ref.hat(g, L)), X) <= 64 * EPS[F64]  # measured 1.8e-15


@ALL
def test_log_float32(name):
    g = GROUPS[name]
    v = tangent(g, (32,), 1.5, seed=9)
    X = torch.linalg.matrix_exp(ref.hat(g, v)).float()
    L = ref.log(g, X)
    assert L.dtype == F32
    assert (L.double() - ref.log(g, X.double())).abs().max() <= 64 * EPS[F32]  # measured 3.1 EPS


@pytest.mark.parametrize("name", MATRIX_LOG)
def test_matrix_log_vs_scipy(name):
    g = GROUPS[name]
    v = tangent(g, (8,), 2.5, seed=10)
    X = torch.linalg.matrix_exp(ref.hat(g, v))
    # a strongly non-normal element (large shear / perspective), and identity
    X = torch.cat([X, torch.linalg.matrix_exp(ref.hat(g, torch.tensor([[3.0, -2, 0.5, 0.2, 1.5, -2.5, 0.3, -0.4][:g.dof]], dtype=F64))),
                   torch.eye(3, dtype=F64)[None]])
    L = ref.hat(g, ref.log(g, X))
    for i in range(X.shape[0]):
        Ls = scipy.linalg.logm(X[i].numpy()).real
        assert np.abs(L[i].numpy() - Ls).max() <= 1e-13 * max(1.0, np.abs(Ls).max())  # meas. 1.3e-14


@pytest.mark.parametrize("name", MATRIX_LOG)
def test_matrix_log_nan(name):
    g = GROUPS[name]
    Q = torch.linalg.matrix_exp(ref.hat(g, tangent(g, (), 0.7, seed=11)))
    bad = [torch.diag(torch.tensor([-1.0, -1.0, 1.0], dtype=F64)),     # half-turn: eigenvalue -1
           torch.diag(torch.tensor([-2.0, -0.5, 1.0], dtype=F64))]     # two negative eigenvalues
    if name == "Aff2":
        bad.append(torch.diag(torch.tensor([-1.0, 2.0, 1.0], dtype=F64)))  # det < 0
    else:
        bad.append(torch.tensor([[-1.0, 1, 0], [0, -1, 0], [0, 0, 1]], dtype=F64))  # Jordan block at -1
    bad = torch.stack([Q @ B @ torch.linalg.inv(Q) for B in bad])
    good = element(g, (2,), 2.0, seed=12)
    near = torch.linalg.matrix_exp(ref.hat(g, with_rotation(g, math.pi - 1e-3, (1,), rest=0.0)))
    L = ref.log(g, torch.cat([good, bad, near]))
    assert torch.isnan(L[2:-1]).all()
    assert torch.isfinite(L[:2]).all() and torch.isfinite(L[-1]).all()
    assert relmax(torch.linalg.matrix_exp(ref.hat(g, L[:2])), good) <= 64 * EPS[F64]  # measured 1.6e-15
    # log is ill-conditioned there (condition ~ pi / 1e-3): measured 1.7e-14
    assert relmax(torch.linalg.matrix_exp(ref.hat(g, L[-1:])), near) <= 1e-13


# ---------------------------------------------------------------------------------------------
# inverse, compose, action
# ---------------------------------------------------------------------------------------------
@ALL
def test_inv(name):
    g = GROUPS[name]
    X = element(g, (32,), 2.0, seed=13)
    # measured <= 2.3e-15 and 2.8e-15 (errors relative to the largest entry)
    assert relmax(ref.inv(g, X), torch.linalg.inv(X)) <= 64 * EPS[F64]
    assert relmax(ref.inv(g, X) @ X, torch.eye(g.matrix_size, dtype=F64).expand_as(X)) <= 64 * EPS[F64]


@ALL
def test_compose_broadcast(name):
    g = GROUPS[name]
    X, Y = element(g, (3, 1), seed=14), element(g, (5,), seed=15)
    Z = ref.compose(g, X, Y)
    assert Z.shape == (3, 5, g.matrix_size, g.matrix_size)
    assert torch.allclose(Z[2, 4], X[2, 0] @ Y[4])


def _act_definition(g, X, p):
    n, d = g.matrix_size, g.point_dim
    if p.shape[-1] == n:
        return (X @ p[..., None])[..., 0]
    q = (X @ torch.cat([p, torch.ones_like(p[..., :1])], -1)[..., None])[..., 0]
    return q[..., :d] / q[..., d:]


@ALL
def test_act_and_jacobian(name):
    g = GROUPS[name]
    n, d = g.matrix_size, g.point_dim
    X = element(g, (2, 1), 0.5, seed=16)
    for m in sorted({d, n}):
        p = torch.randn(2, 3, m, generator=gen(17), dtype=F64)
        out = ref.act(g, X, p)
        assert out.shape == (2, 3, m)
        assert torch.allclose(out, _act_definition(g, X, p), rtol=1e-14, atol=1e-14)
        J = ref.act_jacobian(g, X, p)
        assert J.shape == (2, 3, m, g.dof)

        def f(delta):
            return _act_definition(g, torch.linalg.matrix_exp(ref.hat(g, delta)) @ X, p)

        Jd = torch.autograd.functional.jacobian(f, torch.zeros(2, 3, g.dof, dtype=F64))
        Jd = torch.einsum("abiabk->abik", Jd)
        assert torch.allclose(J, Jd, rtol=0, atol=64 * EPS[F64])  # measured 8.9e-16
    if name == "Sim3":  # s (R p + t)
        s = 1 / X[..., 3, 3]
        assert torch.allclose(ref.act(g, X, p[..., :3]),
                              s[..., None] * ((X[..., :3, :3] @ p[..., :3, None])[..., 0] + X[..., :3, 3]))


# ---------------------------------------------------------------------------------------------
# adjoint
# ---------------------------------------------------------------------------------------------
@ALL
def test_adjoint(name):
    g = GROUPS[name]
    X, Y = element(g, (16,), 1.5, seed=18), element(g, (16,), 1.5, seed=19)
    A = ref.adjoint(g, X)
    assert A.shape == (16, g.dof, g.dof)
    # closed forms (eq 44, 55, 70, 82, 110, 127, 153) vs conjugation; measured <= 1.9e-15
    assert relmax(A, conj_adjoint(g, X)) <= 64 * EPS[F64]
    assert relmax(ref.adjoint(g, X @ Y), A @ ref.adjoint(g, Y)) <= 64 * EPS[F64]  # eq 19; 1.3e-15
    a = torch.randn(16, g.dof, generator=gen(20), dtype=F64)
    assert torch.allclose(ref.adjoint_apply(g, X, a), (A @ a[..., None])[..., 0], rtol=1e-14, atol=1e-14)
    assert torch.allclose(ref.adjoint_transpose_apply(g, X, a), (A.mT @ a[..., None])[..., 0],
                          rtol=1e-14, atol=1e-14)
    # eq 22: exp(Adj_X a) = X exp(a) X^-1
    a = 0.3 * a
    lhs = torch.linalg.matrix_exp(ref.hat(g, ref.adjoint_apply(g, X, a)))
    assert relmax(lhs, X @ torch.linalg.matrix_exp(ref.hat(g, a)) @ torch.linalg.inv(X)) <= 128 * EPS[F64]  # 4.9e-15


# ---------------------------------------------------------------------------------------------
# Jacobians
# ---------------------------------------------------------------------------------------------
@ALL
def test_jacobians(name):
    g = GROUPS[name]
    v = torch.cat([tangent(g, (6,), 1.5, seed=21), tangent(g, (2,), 1e-7, seed=22),
                   torch.zeros(1, g.dof, dtype=F64)])
    X = torch.linalg.matrix_exp(ref.hat(g, v))
    Xi = torch.linalg.inv(X)
    E = lambda d: torch.linalg.matrix_exp(ref.hat(g, v + d))  # noqa: E731
    Jl = batch_jacobian(lambda d: ref.log(g, E(d) @ Xi), torch.zeros_like(v))
    Jr = batch_jacobian(lambda d: ref.log(g, Xi @ E(d)), torch.zeros_like(v))
    I = torch.eye(g.dof, dtype=F64).expand(v.shape[0], -1, -1)
    # measured <= 1.6e-15 / 2.4e-15 (autograd through log at the identity is exact)
    tol = 64 * EPS[F64]
    assert relmax(ref.jl(g, v), Jl) <= tol
    assert relmax(ref.jr(g, v), Jr) <= tol
    assert relmax(ref.jl(g, v) @ ref.jl_inv(g, v), I) <= tol  # measured 8.9e-16
    assert relmax(ref.jr(g, v) @ ref.jr_inv(g, v), I) <= tol
    # closed forms (SO2, SE2, SO3, SE3) agree with phi(ad_v) computed by block matrix_exp (4.4e-16)
    assert relmax(ref.jl(g, v), ref._generic._phi(ref.ad(g, v))) <= tol
    # Adj_exp(v) = jl(v) jr(v)^-1 (measured 2.1e-15)
    assert relmax(ref.adjoint(g, X) @ ref.jr(g, v), ref.jl(g, v)) <= tol


@ALL
def test_jacobians_float32(name):
    g = GROUPS[name]
    v = tangent(g, (16,), 1.5, seed=23)
    for f in (ref.jl, ref.jr, ref.jl_inv, ref.jr_inv):
        J32 = f(g, v.float())
        assert J32.dtype == F32
        assert relmax(J32.double(), f(g, v)) <= 64 * EPS[F32]  # measured <= 15 EPS


# ---------------------------------------------------------------------------------------------
# backward formulas: an autograd.Function with reference forward + reference backward
# ---------------------------------------------------------------------------------------------
def _backward(name):
    """(g, inputs, output, grad) -> the gradients of the inputs: the reference backward of name,
    called with what its backward kind (torchlie/_optable.py) saves."""
    kind = OPTABLE.OPS["jacobian" if name in OPTABLE.JACOBIAN_KINDS else name].backward
    if kind == "jacobian":
        return lambda g, i, o, go: (ref.jacobian_backward(g, i[0], go, name),)
    b = getattr(ref, name + "_backward")
    return {"saves_output": lambda g, i, o, go: (b(g, i[0], o, go),),
            "inv": lambda g, i, o, go: (b(g, o, go),),
            "unary": lambda g, i, o, go: (b(g, i[0], go),),
            "binary": lambda g, i, o, go: tuple(b(g, *i, go))}[kind]


# the differentiable ops (conftest's table, Euclidean and homogeneous points alike here):
# reference forward and backward
OPS = {name: (getattr(ref, name), _backward(name)) for name in api_ops(homogeneous=False, derived=False)}


class RefOp(torch.autograd.Function):
    @staticmethod
    def forward(ctx, g, op, *inputs):
        out = OPS[op][0](g, *inputs)
        ctx.g, ctx.op = g, op
        ctx.save_for_backward(*inputs, out)
        return out

    @staticmethod
    def backward(ctx, gout):
        *inputs, out = ctx.saved_tensors
        return (None, None, *OPS[ctx.op][1](ctx.g, inputs, out, gout))


def _check(fn, *args, groups=None):
    # second order in fast_mode (random projections): the full check costs ~5x the time
    assert tlt.gradcheck(fn, args, groups=groups, atol=1e-7, rtol=1e-6)
    assert tlt.gradgradcheck(fn, args, groups=groups, atol=1e-6, rtol=1e-5, fast_mode=True)


@ALL
def test_backward_tangent_ops(name):
    # exp and the Jacobians take a free tangent: plain gradcheck / gradgradcheck
    g = GROUPS[name]
    v = torch.cat([tangent(g, (1,), 1.2, seed=24), torch.zeros(1, g.dof, dtype=F64)]).requires_grad_()
    for op in ["exp", "jl", "jr", "jl_inv", "jr_inv"]:
        _check(lambda v: RefOp.apply(g, op, v), v)


@ALL
def test_backward_group_ops(name):
    # The ambient gradient formulas are only meaningful along the group: torchlie.testing
    # differentiates delta -> op(exp(delta) X0, ...) (finite differences of the true op vs the
    # formula), exp = matrix_exp of the generator combination.
    g = GROUPS[name]
    G = getattr(torchlie, name)
    X0 = torch.cat([element(g, (1,), 1.2, seed=25), torch.eye(g.matrix_size, dtype=F64)[None]])
    Y0 = element(g, (2,), 0.8, seed=26)
    a = torch.randn(2, g.dof, generator=gen(27), dtype=F64, requires_grad=True)
    on = {0: G}
    _check(lambda X: RefOp.apply(g, "log", X), X0, groups=on)
    _check(lambda X: RefOp.apply(g, "inv", X), X0, groups=on)
    _check(lambda X, Y: RefOp.apply(g, "compose", X, Y), X0, Y0, groups={0: G, 1: G})
    _check(lambda X: RefOp.apply(g, "adjoint", X), X0, groups=on)
    _check(lambda X, a: RefOp.apply(g, "adjoint_apply", X, a), X0, a, groups=on)
    _check(lambda X, a: RefOp.apply(g, "adjoint_transpose_apply", X, a), X0, a, groups=on)
    for m in sorted({g.point_dim, g.matrix_size}):
        p = (torch.randn(2, 3, m, generator=gen(28), dtype=F64) * 0.5).requires_grad_()
        _check(lambda X, p: RefOp.apply(g, "act", X[:, None], p), X0, p, groups=on)
        _check(lambda X, p: RefOp.apply(g, "act_jacobian", X[:, None], p), X0, p, groups=on)


@ALL
def test_backward_broadcast_shapes(name):
    g = GROUPS[name]
    n = g.matrix_size
    X, Y = element(g, (3, 1), seed=29), element(g, (4,), seed=30)
    gX, gY = ref.compose_backward(g, X, Y, torch.ones(3, 4, n, n, dtype=F64))
    assert gX.shape == X.shape and gY.shape == Y.shape
    p = torch.randn(3, 5, g.point_dim, dtype=F64)
    for f in (ref.act_backward, ref.act_jacobian_backward):
        out = (ref.act if f is ref.act_backward else ref.act_jacobian)(g, X, p)
        gX, gp = f(g, X, p, torch.ones_like(out))
        assert gX.shape == X.shape and gp.shape == p.shape
    a = torch.randn(4, g.dof, dtype=F64)
    for f in (ref.adjoint_apply_backward, ref.adjoint_transpose_apply_backward):
        gX, ga = f(g, X, a, torch.ones(3, 4, g.dof, dtype=F64))
        assert gX.shape == X.shape and ga.shape == a.shape


# ---------------------------------------------------------------------------------------------
# finiteness at v = 0 and rotation angle pi, first and second order
# ---------------------------------------------------------------------------------------------
def _finite_to_second_order(f, x):
    x = x.detach().requires_grad_(True)
    y = f(x)
    assert torch.isfinite(y).all()
    if not y.requires_grad:  # constant (the SO2 Jacobians)
        return
    w = torch.randn(y.shape, generator=gen(31), dtype=y.dtype)
    (g1,) = torch.autograd.grad((y * w).sum(), x, create_graph=True)
    assert torch.isfinite(g1).all()
    if not g1.requires_grad:  # zero (constant) first derivative
        return
    u = torch.randn(g1.shape, generator=gen(32), dtype=g1.dtype)
    (g2,) = torch.autograd.grad((g1 * u).sum(), x, allow_unused=True)
    assert g2 is None or torch.isfinite(g2).all()


@ALL
@pytest.mark.parametrize("dtype", [F32, F64])
def test_finite_gradients_at_zero_and_pi(name, dtype):
    g = GROUPS[name]
    zero = torch.zeros(2, g.dof, dtype=dtype)
    pi = torch.cat([with_rotation(g, math.pi, (1,), rest=0.0), with_rotation(g, math.pi, (1,))]).to(dtype)
    for v, label in [(zero, "zero"), (pi, "pi")]:
        singular_at_pi = label == "pi" and name in MATRIX_LOG  # no log; phi(ad_v) singular
        fs = [lambda v: ref.exp(g, v), lambda v: ref.jl(g, v), lambda v: ref.jr(g, v)]
        if not singular_at_pi:
            fs += [lambda v: ref.jl_inv(g, v), lambda v: ref.jr_inv(g, v),
                   lambda v: ref.log(g, ref.exp(g, v))]
        for f in fs:  # autograd through the reference forward
            _finite_to_second_order(f, v)
        for op in ["exp", "jl", "jr"] + ([] if singular_at_pi else ["jl_inv", "jr_inv"]):
            _finite_to_second_order(lambda v: RefOp.apply(g, op, v), v)  # through the formulas
        if not singular_at_pi:
            X = ref.exp(g, v)
            _finite_to_second_order(lambda X: ref.log(g, X), X)
            _finite_to_second_order(lambda X: RefOp.apply(g, "log", X), X)
            if label == "zero":
                assert torch.equal(ref.log(g, X), zero)


# ---------------------------------------------------------------------------------------------
# shapes, dtypes, devices
# ---------------------------------------------------------------------------------------------
@ALL
@pytest.mark.parametrize("batch", [(0,), (2, 0), (2, 3)])
def test_batch_shapes(name, batch):
    g = GROUPS[name]
    n, k, d = g.matrix_size, g.dof, g.point_dim
    v = torch.randn(*batch, k, dtype=F32) * 0.5
    X = ref.exp(g, v)
    assert X.shape == (*batch, n, n) and X.dtype == F32
    assert ref.log(g, X).shape == (*batch, k)
    assert ref.hat(g, v).shape == (*batch, n, n) and ref.vee(g, X).shape == (*batch, k)
    assert ref.vee_star(g, v).shape == (*batch, n, n)
    assert ref.inv(g, X).shape == (*batch, n, n)
    assert ref.adjoint(g, X).shape == (*batch, k, k)
    p = torch.randn(*batch, d, dtype=F32)
    assert ref.act(g, X, p).shape == (*batch, d)
    assert ref.act_jacobian(g, X, p).shape == (*batch, d, k)
    for f in (ref.jl, ref.jr, ref.jl_inv, ref.jr_inv):
        assert f(g, v).shape == (*batch, k, k)
    assert ref.exp_backward(g, v, X, torch.ones_like(X)).shape == v.shape
    assert ref.log_backward(g, X, v, torch.ones_like(v)).shape == X.shape


@ALL
def test_hat_vee(name):
    g = GROUPS[name]
    v = torch.randn(5, g.dof, dtype=F64)
    G = torch.tensor(g.generators, dtype=F64)
    assert torch.allclose(ref.hat(g, v), torch.einsum("bk,kij->bij", v, G))
    assert torch.allclose(ref.vee(g, ref.hat(g, v)), v, rtol=0, atol=1e-15)
    M = torch.randn(5, g.matrix_size, g.matrix_size, dtype=F64)  # vee* is the adjoint of vee
    assert torch.allclose((ref.vee(g, M) * v).sum(-1), (M * ref.vee_star(g, v)).sum((-1, -2)))


# ---------------------------------------------------------------------------------------------
# coefficient functions vs 60-digit mpmath (checks the Taylor thresholds / series lengths)
# ---------------------------------------------------------------------------------------------
mp.mp.dps = 60
_T2 = [0.0, 1e-30, 1e-12, 1e-6, 1e-3, 0.5, 1.0, 3.99, 3.999999, 4.0, 4.000001, 4.01, 9.0, 9.8696, 20.0]


def _mp_f(m, t2):
    t2 = mp.mpf(t2)
    return mp.nsum(lambda j: (-t2) ** j / mp.factorial(2 * j + m), [0, mp.inf])


def _mp_sim(t2, lam):
    th, lam = mp.sqrt(mp.mpf(t2)), mp.mpf(lam)
    e = lambda s: mp.exp(-lam * (1 - s))  # noqa: E731
    sinc = lambda s: s if th == 0 else mp.sin(s * th) / th  # noqa: E731
    vers = lambda s: s * s / 2 if th == 0 else (1 - mp.cos(s * th)) / th ** 2  # noqa: E731
    return [mp.quad(lambda s: e(s) * h(s), [0, 1]) for h in (lambda s: mp.cos(s * th), sinc, vers)]


@pytest.mark.parametrize("dtype", [F32, F64])
def test_coefficients_vs_mpmath(dtype):
    # (the coefficient functions are group independent)
    eps = EPS[dtype]
    x = torch.tensor(_T2, dtype=dtype)
    for m in range(1, 6):  # f1..f5: error relative to f_m(0) = 1/m! (f1 has zeros at k pi)
        y = ref._series.trig(m, x)
        err = max(abs(float(y[i]) - float(_mp_f(m, float(x[i])))) * math.factorial(m) for i in range(len(x)))
        assert err <= 32 * eps, m  # measured <= 16 EPS (f5 at the theta^2 = 4 limit)
    c = ref._series.vinv_coeff(x[:-1])
    for i in range(len(x) - 1):
        t2 = mp.mpf(float(x[i]))
        exact = mp.mpf(1) / 12 if t2 == 0 else (1 - mp.sqrt(t2) / 2 * mp.cot(mp.sqrt(t2) / 2)) / t2
        assert abs(float(c[i]) / float(exact) - 1) <= 16 * eps  # measured <= 6 EPS
    lam = torch.tensor([-30, -5, -2.01, -2, -1.999999, -1, -1e-3, -1e-9, 0, 1e-9, 1e-3, 1,
                        1.9999999, 2, 2.0000001, 3, 10, 50], dtype=dtype)
    for m in range(1, 4):
        y = ref._series.expm_rem(m, lam)
        for i in range(len(lam)):
            l_ = mp.mpf(float(lam[i]))
            exact = mp.nsum(lambda j: (-l_) ** j / mp.factorial(j + m), [0, mp.inf])
            assert abs(float(y[i]) / float(exact) - 1) <= 16 * eps  # measured <= 3 EPS
    pts = [(0, 0), (1e-20, 1e-10), (1e-6, -1e-3), (0.5, 0.5), (0.999, 0.01), (0.26, 0.87),
           (1.0, 0.0), (0.0, -1.0001), (4, 2), (4, -2), (9.8, -2), (9.8, 3), (0.01, 5), (3.9, 0.2)]
    t2 = torch.tensor([p[0] for p in pts], dtype=dtype)
    la = torch.tensor([p[1] for p in pts], dtype=dtype)
    _, X2, Y, Z = ref._series.sim_coeffs(t2, la)
    for i in range(len(pts)):
        exact = _mp_sim(float(t2[i]), float(la[i]))
        for got, ex in zip((X2[i], Y[i], Z[i]), exact):
            assert abs(float(got) / float(ex) - 1) <= 16 * eps  # measured <= 8 EPS


@ALL
def test_meta_device(name):
    # plain torch ops only: shape propagation works on the meta device (the matrix log of
    # Aff2/SL3 has data-dependent iteration counts and needs real data)
    g = GROUPS[name]
    v = torch.zeros(4, g.dof, device="meta", dtype=F32)
    X = ref.exp(g, v)
    assert X.shape == (4, g.matrix_size, g.matrix_size) and X.device.type == "meta"
    assert ref.adjoint(g, X).shape == (4, g.dof, g.dof)
    assert ref.jr_inv(g, v).shape == (4, g.dof, g.dof)
    if name not in MATRIX_LOG:
        assert ref.log(g, X).shape == (4, g.dof)
