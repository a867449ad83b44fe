"""gradcheck / gradgradcheck of every op of every group, in float64.

Group-valued inputs are perturbed along the group by torchlie.testing.gradcheck /
gradgradcheck: X = matrix_exp(hat(delta)) @ X0 (the definition of exp, not the kernels), so that
each check exercises the op's own backward (the ambient gradient formulas are only meaningful
along the group).
"""
from __future__ import annotations

import math
import os

import pytest
import torch

import torchlie.testing as tlt
from conftest import (API_ARGS, DIMS, GROUP_NAMES, ROT, ROTATION_GROUPS, TRANS, api_ops, call, exp_ref, expm_mp,
                      group, hat_ref, max_abs, method, op_params, random_points, random_tangents)

F64 = torch.float64
EPS32 = torch.finfo(torch.float32).eps

FAST = os.environ.get("TORCHLIE_FAST_GRADCHECK") == "1"  # random projections everywhere
FULL = os.environ.get("TORCHLIE_FULL_GRADCHECK") == "1"  # full Jacobians everywhere
POINTS = {"zero": 0.0, "tiny1e-7": 1e-7, "ordinary": 0.5}

# every public op, hat and vee (the table of conftest); a tangent argument is the point of the
# check ("v": exp, the Jacobians, retract) or an ordinary linear argument ("a": adjoint_apply,
# adjoint_transpose_apply, hat)
OPS = api_ops(python=("hat", "vee"))
LINEAR_TANGENT = ("adjoint_apply", "adjoint_transpose_apply", "hat")


def _kind(op, kind):
    """The role of an argument: X (group element), v / a (tangent, see above), p / ph (points), M."""
    if kind == "tangent":
        return "a" if op in LINEAR_TANGENT else "v"
    return {"element": "X", "point": "p", "hpoint": "ph", "matrix": "M"}[kind]


def _roles(op):
    return [_kind(op, kind) for kind in API_ARGS[op]]


def _point_tangent(name, point, batch, seed):
    k = DIMS[name][0]
    if point == "zero":
        return torch.zeros(batch, k, dtype=F64)
    if point == "near_pi":
        v = random_tangents(name, batch, scale=0.3, seed=seed)
        idx = ROT[name]
        if len(idx) == 1:
            v[:, idx[0]] = math.pi - 1e-2
        else:
            w = v[:, idx]
            v[:, idx] = (math.pi - 1e-2) * w / w.norm(dim=-1, keepdim=True)
        return v
    v = random_tangents(name, batch, scale=1.0, seed=seed)
    if point == "ordinary":
        return POINTS[point] * v
    return POINTS[point] * v / v.norm(dim=-1, keepdim=True)


def build(name, op, point, batch=2):
    """Returns (f, inputs, groups): the op, its arguments at the point (group elements X0 and the
    tensors that require grad) and the positions of the group elements, for torchlie.testing."""
    k, n, d = DIMS[name]
    G = group(name)
    inputs, groups = [], {}
    for i, kind in enumerate(_roles(op)):
        seed = 10 * i + 1
        if kind == "X":
            inputs.append(exp_ref(name, _point_tangent(name, point, batch, seed)))
            groups[i] = G
        elif kind == "v":
            inputs.append(_point_tangent(name, point, batch, seed).requires_grad_())
        elif kind == "a":
            inputs.append(random_tangents(name, batch, scale=0.7, seed=seed).requires_grad_())
        elif kind in ("p", "ph"):
            inputs.append(random_points(name, batch, homogeneous=kind == "ph", seed=seed)
                          .requires_grad_())
        elif kind == "M":
            inputs.append(torch.randn(batch, n, n, dtype=F64,
                                      generator=torch.Generator().manual_seed(seed))
                          .requires_grad_())
    return method(G, op), inputs, groups


def _params(points):
    return [pytest.param(*p.values, pt, id=f"{p.id}-{pt}") for p in op_params(OPS) for pt in points]


@pytest.mark.parametrize("name,op,point", _params(list(POINTS)))
def test_gradcheck(name, op, point):
    f, inputs, groups = build(name, op, point, batch=2)
    assert tlt.gradcheck(f, inputs, groups=groups, eps=1e-6, atol=1e-7, rtol=1e-5)


@pytest.mark.parametrize("name,op,point", _params(list(POINTS)))
def test_gradgradcheck(name, op, point):
    f, inputs, groups = build(name, op, point, batch=1)
    # full second-order Jacobians at the ordinary point; random projections (fast_mode) at
    # the identity and 1e-7 keep the suite inside its time budget (TORCHLIE_FULL_GRADCHECK=1
    # makes every check full)
    fast = FAST or (point != "ordinary" and not FULL)
    assert tlt.gradgradcheck(f, inputs, groups=groups, eps=1e-6, atol=1e-6, rtol=1e-4, fast_mode=fast)


NEAR_PI_OPS = ["exp", "log", "jl", "jr", "jl_inv", "jr_inv", "adjoint", "interpolate"]


@pytest.mark.parametrize("name", ROTATION_GROUPS)
@pytest.mark.parametrize("op", NEAR_PI_OPS)
def test_gradcheck_near_pi(name, op):
    f, inputs, groups = build(name, op, "near_pi", batch=2)
    assert tlt.gradcheck(f, inputs, groups=groups, eps=1e-7, atol=1e-6, rtol=1e-5)


@pytest.mark.parametrize("name", GROUP_NAMES)
def test_interpolate_gradient_wrt_t(name):
    G = group(name)
    X = exp_ref(name, random_tangents(name, 2, seed=1))
    Y = exp_ref(name, random_tangents(name, 2, scale=0.4, seed=2)) @ X
    t = torch.tensor([0.3, 0.8], dtype=F64, requires_grad=True)
    assert tlt.gradcheck(lambda t: G.interpolate(X, Y, t), (t,), eps=1e-6, atol=1e-7, rtol=1e-5)


# --------------------------------------------------------------------------------------
# finiteness at the identity and at rotation angle exactly pi
# --------------------------------------------------------------------------------------
def _exact_pi_elements(name):
    k = DIMS[name][0]
    idx = ROT[name]
    out = []
    axes = [None] if len(idx) == 1 else [torch.tensor([1.0, 0, 0], dtype=F64),
                                        torch.tensor([0.0, 0, 1], dtype=F64),
                                        torch.tensor([0.3, -0.5, 0.8], dtype=F64)]
    for ax in axes:
        v = torch.zeros(k, dtype=F64)
        if ax is None:
            v[idx[0]] = math.pi
        else:
            v[idx] = math.pi * ax / ax.norm()
        if name in TRANS:
            v[TRANS[name]] = 0.3
        X = expm_mp(name, v)
        if ax is not None and ax[0] == 1.0 and name in ("SO3", "SE3"):
            X[:3, :3] = torch.diag(torch.tensor([1.0, -1.0, -1.0], dtype=F64))  # exactly pi
        out.append(X)
    return torch.stack(out)


@pytest.mark.parametrize("name", ROTATION_GROUPS)
def test_log_values_and_gradients_finite_at_exact_pi(name):
    G = group(name)
    k = DIMS[name][0]
    X = _exact_pi_elements(name).requires_grad_()
    out = G.log(X)
    assert torch.isfinite(out).all(), out
    g = torch.randn(out.shape, dtype=F64, generator=torch.Generator().manual_seed(0))
    (gX,) = torch.autograd.grad(out, X, g)
    assert torch.isfinite(gX).all(), gX
    # along the group: d log(exp(delta) X)/d delta at 0
    J = tlt.analytic_jacobian(G.log, X.detach(), G)
    assert J.shape == (X.shape[0], k, k)
    assert torch.isfinite(J).all(), J
    # double backward finite as well
    Xd = X.detach().requires_grad_()
    out = G.log(Xd)
    (gX,) = torch.autograd.grad(out, Xd, g, create_graph=True)
    (ggX,) = torch.autograd.grad(gX.sum(), Xd)
    assert torch.isfinite(ggX).all()


@pytest.mark.parametrize("name", GROUP_NAMES)
@pytest.mark.parametrize("op", ["exp", "log", "jl", "jr", "jl_inv", "jr_inv", "adjoint",
                                "inv", "interpolate", "act_jacobian"])
def test_values_and_gradients_finite_at_identity(name, op):
    G = group(name)
    k, n, d = DIMS[name]
    I = torch.eye(n, dtype=F64).expand(2, n, n).clone().requires_grad_()
    v0 = torch.zeros(2, k, dtype=F64, requires_grad=True)
    p = random_points(name, 2)
    # the first argument (zero tangent or identity) is differentiated; a second element is the
    # (constant) identity, points are random
    args = [v0 if kind == "tangent" else p if kind == "point" else I if i == 0 else I.detach()
            for i, kind in enumerate(API_ARGS[op])]
    x = args[0]
    out = call(G, op, *args, t=0.5)
    assert torch.isfinite(out).all()
    g = torch.randn(out.shape, dtype=F64, generator=torch.Generator().manual_seed(1))
    (gx,) = torch.autograd.grad(out, x, g, create_graph=True)
    assert torch.isfinite(gx).all()
    if gx.requires_grad:
        (ggx,) = torch.autograd.grad((gx * gx).sum(), x, allow_unused=True)
        assert ggx is None or torch.isfinite(ggx).all()


# --------------------------------------------------------------------------------------
# float32 vs float64
# --------------------------------------------------------------------------------------
def _direct_inputs(name, op, batch=4):
    k, n, d = DIMS[name]
    out = []
    for i, kind in enumerate(_roles(op)):
        seed = 10 * i + 3
        if kind == "X":
            out.append(exp_ref(name, random_tangents(name, batch, scale=0.5, seed=seed)))
        elif kind in ("v", "a"):
            out.append(random_tangents(name, batch, scale=0.5, seed=seed))
        elif kind in ("p", "ph"):
            out.append(random_points(name, batch, homogeneous=kind == "ph", seed=seed))
        else:
            out.append(hat_ref(name, random_tangents(name, batch, seed=seed)) + 0.1 *
                       torch.randn(batch, n, n, dtype=F64, generator=torch.Generator().manual_seed(seed)))
    return out


@pytest.mark.parametrize("name,op", op_params(OPS))
def test_float32_close_to_float64(name, op):
    G = group(name)
    fn = method(G, op)
    x64 = _direct_inputs(name, op)
    x32 = [a.float().requires_grad_() for a in x64]
    x64 = [a.float().double().requires_grad_() for a in x32]  # identical values
    o32 = fn(*x32)
    o64 = fn(*x64)
    assert o32.dtype == torch.float32
    cond = 1.0
    for kind, a in zip(_roles(op), x64):
        if kind == "X":
            cond = max(cond, float(torch.linalg.cond(a.detach()).max()))
    scale = float(o64.detach().abs().max()) or 1.0
    tol = 16 * EPS32 * cond
    err = max_abs(o32.detach(), o64.detach()) / scale
    assert err <= tol, f"{name}.{op}: float32 vs float64 rel err {err:.3g} > {tol:.3g}"
    g = torch.randn(o64.shape, dtype=F64, generator=torch.Generator().manual_seed(9))
    g32 = g.float()
    grads32 = torch.autograd.grad(o32, x32, g32, allow_unused=True)
    grads64 = torch.autograd.grad(o64, x64, g32.double(), allow_unused=True)
    for a, b in zip(grads32, grads64):
        if b is None:
            continue
        assert a is not None and a.dtype == torch.float32
        s = float(b.abs().max()) or 1.0
        e = max_abs(a, b) / s
        assert e <= 4 * tol, f"{name}.{op}: float32 grad rel err {e:.3g} > {4 * tol:.3g}"


# --------------------------------------------------------------------------------------
# the two first-order backward paths agree: C++ backward ops (create_graph=False) and the
# differentiable reference formulas (create_graph=True)
# --------------------------------------------------------------------------------------
@pytest.mark.parametrize("name,op,point", _params(["ordinary", "zero"]))
def test_cpp_backward_equals_differentiable_backward(name, op, point):
    G = group(name)
    fn = method(G, op)
    k, n, d = DIMS[name]
    if point == "zero":
        args = []
        for i, kind in enumerate(_roles(op)):
            if kind == "X":
                args.append(torch.eye(n, dtype=F64).expand(2, n, n).clone())
            elif kind == "v":
                args.append(torch.zeros(2, k, dtype=F64))
            else:
                args.append(_direct_inputs(name, op, batch=2)[i])
    else:
        args = _direct_inputs(name, op, batch=2)
    a1 = [a.clone().requires_grad_() for a in args]
    a2 = [a.clone().requires_grad_() for a in args]
    o1, o2 = fn(*a1), fn(*a2)
    g = torch.randn(o1.shape, dtype=F64, generator=torch.Generator().manual_seed(4))
    g1 = torch.autograd.grad(o1, a1, g, allow_unused=True)
    g2 = torch.autograd.grad(o2, a2, g, allow_unused=True, create_graph=True)
    for x, y in zip(g1, g2):
        if x is None or y is None:
            assert x is None and y is None or (x if y is None else y).abs().max() == 0
            continue
        torch.testing.assert_close(x, y.detach(), rtol=1e-11, atol=1e-12)


# --------------------------------------------------------------------------------------
# The C++ autograd nodes (csrc/autograd.cpp) inside PyTorch's autograd machinery
# --------------------------------------------------------------------------------------
def _chain(G, v):
    return G.log(G.compose(G.exp(v), G.exp(0.5 * v)))


def test_autograd_integration_checkpoint_hooks_inplace_inference():
    G = group("SE3")
    v = random_tangents("SE3", 5, scale=0.7, seed=11).requires_grad_()
    (g,) = torch.autograd.grad(_chain(G, v).sum(), v)
    # activation checkpointing recomputes the forward in backward: same gradient, bit for bit
    from torch.utils.checkpoint import checkpoint
    (g_ck,) = torch.autograd.grad(checkpoint(lambda x: _chain(G, x), v, use_reentrant=False).sum(), v)
    assert torch.equal(g_ck, g)
    # saved-tensor hooks (offloading, compression) see the nodes' saved tensors
    packed = []

    def pack(t):
        packed.append(t.shape)
        return t.clone()

    with torch.autograd.graph.saved_tensors_hooks(pack, lambda t: t):
        (g_h,) = torch.autograd.grad(_chain(G, v).sum(), v)
    assert torch.equal(g_h, g) and len(packed) >= 6  # exp: v, X (x2); compose: X, Y; log: X, v
    # an in-place change of a saved output is caught, not silently used
    X = G.exp(v)
    X.add_(1.0)
    with pytest.raises(RuntimeError, match="modified by an inplace operation"):
        X.sum().backward()
    # inference mode: no graph, an inference tensor
    with torch.inference_mode():
        Xi = G.exp(v)
    assert not Xi.requires_grad and Xi.is_inference()
    # no grad mode: no node even though v requires grad
    with torch.no_grad():
        assert G.exp(v).grad_fn is None
