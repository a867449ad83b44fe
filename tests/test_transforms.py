"""PyTorch's transforms and AD modes through the namespace objects: exact, or a loud error.

The differentiating torch.func transforms (jacfwd, jacrev, grad, hessian, jvp) and forward-mode
AD (torch.autograd.forward_ad, jacobian(strategy="forward-mode")) run the C++ kernels through the
autograd.Functions of torchlie/_transforms.py; each is compared with Richardson-extrapolated
central differences in float64, with the reverse-mode Jacobian of the C++ backward and with the
reference path's jacfwd. vmap alone runs
the registered C++ ops through their batching kernels and is compared with the direct call bit
for bit. The registered
C++ ops themselves raise NotImplementedError under forward-mode AD instead of dropping the tangent.
The group objects pickle as the module-level names.
"""
from __future__ import annotations

import copy
import io
import math
import pickle
import warnings

import pytest
import torch
from torch.autograd import forward_ad
from torch.utils._python_dispatch import TorchDispatchMode

import torchlie

from conftest import API_ARGS, DIMS, GROUP_NAMES, ROT, api_ops, exp_ref, projection_inputs, random_elements, random_points, random_tangents

F64 = torch.float64


def fd_jacobian(f, x, h=1e-3):
    """d f / d x (out.shape + x.shape) by Richardson-extrapolated central differences."""
    x = x.detach()
    cols = []
    for i in range(x.numel()):
        e = torch.zeros_like(x).flatten()
        e[i] = 1
        e = e.reshape(x.shape)

        def d(s):
            return (f(x + s * e) - f(x - s * e)) / (2 * s)

        cols.append((4 * d(h / 2) - d(h)) / 3)
    J = torch.stack(cols, -1)
    return J.reshape(J.shape[:-1] + x.shape)


# the differentiable ops with their argument kinds, from the tests' op table (conftest.API_ARGS)
_OPS = api_ops(homogeneous=False, derived=False)
_UNARY = {op: API_ARGS[op][0] for op in _OPS if len(API_ARGS[op]) == 1}
_BINARY = {op: API_ARGS[op][1] for op in _OPS if len(API_ARGS[op]) == 2}
# where the derivatives are taken: ordinary tangents, 1e-7 tangents, rotation angle pi - 1e-2
# (the rotation groups); the central-difference step for each (near pi the derivatives of log and
# jl_inv grow like 1 / (pi - theta), so the step shrinks with the distance to pi)
_REGIMES = {"ordinary": 1e-3, "small": 1e-3, "near_pi": 1e-5}


def _cases():
    for name in GROUP_NAMES:
        for regime in _REGIMES:
            if regime == "near_pi" and name not in ROT:
                continue
            for op in _OPS:
                yield pytest.param(name, op, regime, id=f"{name}-{op}-{regime}")


def _tangent(name, regime, seed):
    v = random_tangents(name, scale=0.6, seed=seed)
    if regime == "small":
        return v * (1e-7 / v.abs().max())
    if regime == "near_pi":
        idx = ROT[name]
        v[idx] *= (math.pi - 1e-2) / v[idx].norm()
    return v


def _function_and_input(name, op, regime="ordinary"):
    """(f of one tensor x, the same function on the reference path, x): the op as a function of its
    first argument (others fixed). A group element argument is perturbed along the group,
    X = exp(delta) X0 with exp the matrix exponential (torch's, differentiable by every
    transform): gradients with respect to group elements are defined along the group
    (docs/api.md), so x is the tangent delta."""
    G = getattr(torchlie, name)
    g = G.info
    X0 = exp_ref(name, _tangent(name, regime, 1))
    Y = exp_ref(name, random_tangents(name, scale=0.6, seed=2))
    v = _tangent(name, regime, 3)
    p = random_points(name)
    reference = getattr(torchlie.reference, op)
    kinds = API_ARGS[op]
    if kinds[0] == "tangent":
        return getattr(G, op), (lambda x: reference(g, x)), v

    def along(delta):
        return torch.linalg.matrix_exp(G.hat(delta)) @ X0

    if len(kinds) == 1:
        return (lambda d: getattr(G, op)(along(d))), (lambda d: reference(g, along(d))), torch.zeros_like(v)
    b = {"element": Y, "point": p, "tangent": v}[kinds[1]]
    return (lambda d: getattr(G, op)(along(d), b)), (lambda d: reference(g, along(d), b)), torch.zeros_like(v)


class _OpLog(TorchDispatchMode):
    """The ops that reach the dispatcher below autograd."""

    def __init__(self):
        super().__init__()
        self.ops = set()

    def __torch_dispatch__(self, func, types, args=(), kwargs=None):
        self.ops.add(str(func.overloadpacket))
        return func(*args, **(kwargs or {}))


def _no_reference_jvp(*args):
    raise AssertionError("a first-order tangent fell back to the reference path")


@pytest.mark.parametrize("name,op,regime", list(_cases()))
def test_jacfwd_jacrev_and_forward_ad_against_finite_differences(name, op, regime, monkeypatch):
    """Every transform and AD mode against central differences and the reference path, the
    forward-mode ones on the C++ kernels (the reference path's tangents are switched off)."""
    monkeypatch.setattr(torchlie._transforms, "_reference_jvp", _no_reference_jvp)
    f, f_ref, x = _function_and_input(name, op, regime)
    ref = fd_jacobian(f, x, _REGIMES[regime])
    scale = ref.abs().max()
    rev = torch.autograd.functional.jacobian(f, x)  # the C++ backward (reverse mode, eager)
    constant = bool(scale == 0)  # constant on the group: SO2's adjoint and Jacobians
    if constant:
        scale = torch.ones((), dtype=F64)
    # central differences are good to ~1e-10 relative here (SL3 act_jacobian: 2.8e-10 measured);
    # the transforms are held to the C++ backward's Jacobian at 1e-10
    assert (rev - ref).abs().max() <= 1e-8 * scale
    for J in (torch.func.jacfwd(f)(x), torch.func.jacrev(f)(x),
              torch.autograd.functional.jacobian(f, x, strategy="forward-mode", vectorize=True),
              torch.func.jacfwd(f_ref)(x)):
        assert J.shape == ref.shape
        assert (J - rev).abs().max() <= 1e-10 * scale
    t = torch.randn(x.shape, dtype=F64, generator=torch.Generator().manual_seed(7))
    log = _OpLog()
    with forward_ad.dual_level(), log:
        out = f(forward_ad.make_dual(x, t))
        primal, tangent = forward_ad.unpack_dual(out)
    # the primal and the tangent come from the registered C++ ops (the group's op and, for the
    # tangent, the C++ Jacobians / inverse / adjoint it takes), not the reference path
    key = getattr(torchlie, name).info.key
    assert f"torchlie.{key}_{'jacobian' if op.startswith('j') else op}" in log.ops
    assert torch.equal(primal, f(x))
    if tangent is None:  # PyTorch's zero tangent of a constant output (torch.ones_like)
        assert constant
        return
    expected = (rev.reshape(-1, x.numel()) @ t.reshape(-1)).reshape(tangent.shape)
    assert (tangent - expected).abs().max() <= 1e-10 * scale * t.abs().sum()


@pytest.mark.parametrize("name", GROUP_NAMES)
def test_reverse_mode_through_a_forward_ad_tangent(name):
    """autograd.grad of a forward_ad tangent (reverse over forward, plain autograd) equals the
    same computed on the reference path: the tangent formulas are recorded by autograd."""
    g = getattr(torchlie, name).info
    for op in _OPS:
        f, f_ref, x0 = _function_and_input(name, op)
        t = torch.randn(x0.shape, dtype=F64, generator=torch.Generator().manual_seed(9))
        grads = []
        for fn in (f, f_ref):
            x = x0.clone().requires_grad_(True)
            with forward_ad.dual_level():
                tangent = forward_ad.unpack_dual(fn(forward_ad.make_dual(x, t))).tangent
                if tangent is None or not tangent.requires_grad:
                    # constant on the group (SO2: Adj = 1, constant Jacobians): a zero or no tangent
                    assert g.dof == 1 and op in ("adjoint", "adjoint_apply", "adjoint_transpose_apply", "jl", "jr",
                                                 "jl_inv", "jr_inv")
                    assert tangent is None or not tangent.any()
                    grads.append(torch.zeros_like(x))
                    continue
                w = torch.linspace(-1, 1, tangent.numel(), dtype=F64).reshape(tangent.shape)
                (gx,) = torch.autograd.grad((tangent * w).sum(), x, allow_unused=True)
            grads.append(torch.zeros_like(x) if gx is None else gx)
        scale = max(float(grads[1].abs().max()), 1.0)
        assert (grads[0] - grads[1]).abs().max() <= 1e-12 * scale, op


@pytest.mark.parametrize("name", GROUP_NAMES)
def test_forward_mode_is_the_transpose_of_the_cpp_backward_in_every_component(name):
    """jacfwd with respect to each whole argument (all n x n entries of an element, homogeneous
    and Euclidean points, batched and broadcast operands) equals the C++ backward's reverse-mode
    Jacobian: the tangent formulas are the transposes of the backward formulas, also off the
    group."""
    G = getattr(torchlie, name)
    for op in _OPS:
        kinds = API_ARGS[op]
        f = getattr(G, op)
        points = [False, True] if "point" in kinds else [False]
        for homogeneous in points:
            args = []
            for i, kind in enumerate(kinds):
                if kind == "point":
                    args.append(random_points(name, 2, homogeneous=homogeneous, seed=40 + i))
                else:
                    args.append(_operand(name, kind, *((2,) if i == 0 else ()), seed=40 + i))
            for i in range(len(args)):
                def fi(x, i=i):
                    return f(*args[:i], x, *args[i + 1:])

                rev = torch.autograd.functional.jacobian(fi, args[i])
                fwd = torch.func.jacfwd(fi)(args[i])
                scale = max(float(rev.abs().max()), 1.0)
                assert (fwd - rev).abs().max() <= 1e-12 * scale, (op, i, homogeneous)


@pytest.mark.parametrize("name", GROUP_NAMES)
def test_vmap_is_batched_without_the_fallback(name):
    G = getattr(torchlie, name)
    v = random_tangents(name, 5, 3, scale=0.6, seed=4)
    p = random_points(name, 3, seed=5)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # "There is a performance drop ... batching rule" fails
        X = torch.func.vmap(G.exp)(v)
        Z = torch.func.vmap(torch.func.vmap(G.compose))(X, X)
        w = torch.func.vmap(G.log, in_dims=1, out_dims=1)(X)
        q = torch.func.vmap(G.act, in_dims=(0, None))(X, p)  # the points broadcast over X's batch
        J = torch.func.vmap(G.jl)(v)
    # the vmapped results are the direct calls' bit for bit: one call over the folded batch
    assert torch.equal(X, G.exp(v))
    assert torch.equal(Z, G.compose(X, X))
    assert torch.equal(w, G.log(X))
    assert torch.equal(q, G.act(X, p))
    assert torch.equal(J, G.jl(v))
    torch.testing.assert_close(X, torch.linalg.matrix_exp(G.hat(v)), rtol=1e-10, atol=1e-10)


def _operand(name, kind, *batch, seed):
    if kind == "element":
        return random_elements(name, *batch, scale=0.6, seed=seed)
    if kind == "point":
        return random_points(name, *batch, seed=seed)
    return random_tangents(name, *batch, scale=0.6, seed=seed)


@pytest.mark.parametrize("name", GROUP_NAMES)
def test_vmap_of_every_op_is_the_direct_call_bit_for_bit(name):
    """Every op under vmap (in_dims on either argument or both, a vmapped dimension not first,
    nested vmaps, operands of different batch ranks, randomness="error") runs its batching rule,
    without PyTorch's fallback warning, and returns the direct call's result bit for bit."""
    G = getattr(torchlie, name)
    vmap = torch.func.vmap
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # "There is a performance drop ... batching rule" fails
        for op, kind in _UNARY.items():
            f = getattr(G, op)
            x = _operand(name, kind, 4, 3, seed=20)
            assert torch.equal(vmap(f, randomness="error")(x), f(x)), op
            assert torch.equal(vmap(f, in_dims=1, out_dims=1)(x), f(x)), op
            assert torch.equal(vmap(vmap(f))(x), f(x)), op
            xt = x.movedim(1, 0)  # (3, 4, ...): the outer vmap along 1, the inner one along 0
            assert torch.equal(vmap(vmap(f), in_dims=1)(xt), f(x)), op
        for op, kind in _BINARY.items():
            f = getattr(G, op)
            X = _operand(name, "element", 4, 3, seed=21)
            b = _operand(name, kind, 4, 3, seed=22)
            X1, b1 = X[:, 0], b[:, 0]  # (4, ...): one rank lower
            expected = f(X, b)
            assert torch.equal(vmap(f, randomness="error")(X, b), expected), op
            assert torch.equal(vmap(f, in_dims=(1, 1), out_dims=1)(X, b), expected), op
            assert torch.equal(vmap(vmap(f))(X, b), expected), op
            assert torch.equal(vmap(f, in_dims=(0, None))(X, b[0]), f(X, b[0])), op
            assert torch.equal(vmap(f, in_dims=(None, 0))(X[0], b), f(X[0], b)), op
            assert torch.equal(vmap(f, in_dims=(None, 1))(X[0, 0], b), f(X[0, 0], b.movedim(1, 0))), op
            # batched operands of different batch ranks broadcast as in the direct call
            assert torch.equal(vmap(f)(X1, b), f(X1[:, None], b)), op
            assert torch.equal(vmap(f)(X, b1), f(X, b1[:, None])), op
            assert torch.equal(vmap(f, in_dims=(1, 0))(X, b[0]), f(X.movedim(1, 0), b[0][:, None])), op
            assert torch.equal(vmap(vmap(f, in_dims=(0, None)), in_dims=(None, 0))(X1, b1),
                               f(X1, b1[:, None])), op
        X = random_elements(name, 3, scale=0.6, seed=23)
        p = random_points(name, 3, 5, seed=24)
        t = random_points(name, 3, 5, seed=25)
        w = torch.rand(3, 5, dtype=F64, generator=torch.Generator().manual_seed(26))
        for out, expected in zip(vmap(G.act_normal_equations)(X, p, t, w), G.act_normal_equations(X, p, t, w)):
            assert torch.equal(out, expected)
        for out, expected in zip(vmap(G.act_normal_equations, in_dims=(0, None, 0, None))(X, p[0], t, w[0]),
                                 G.act_normal_equations(X, p[0], t, w[0])):
            assert torch.equal(out, expected)
        # the projected normal equations: one K for all problems, the count included
        _, p, uv, K, w = projection_inputs(name, X)
        f = lambda *a: G.project_normal_equations(*a, return_count=True)  # noqa: E731
        for out, expected in zip(vmap(f)(X, p, uv, K, w), f(X, p, uv, K, w)):
            assert torch.equal(out, expected)
        for out, expected in zip(vmap(f, in_dims=(0, 0, 0, None, None))(X, p, uv, K[0], w[0]), f(X, p, uv, K[0], w[0])):
            assert torch.equal(out, expected)


def test_vmap_of_a_sample_with_too_few_dimensions_raises_the_direct_error():
    vmap = torch.func.vmap
    SE3, SO2 = torchlie.SE3, torchlie.SO2
    with pytest.raises(ValueError, match=r"SE3.exp: expected a tangent of shape \(..., 6\), got \(\)"):
        vmap(SE3.exp)(torch.zeros(6, dtype=F64))
    with pytest.raises(ValueError, match=r"SE3.compose: expected a group element of shape \(..., 4, 4\), got \(4,\)"):
        vmap(SE3.compose)(torch.zeros(3, 4, 4, dtype=F64), torch.zeros(3, 4, dtype=F64))
    with pytest.raises(ValueError, match=r"SO2.adjoint_apply: expected a tangent of shape \(..., 1\), got \(\)"):
        vmap(SO2.adjoint_apply, in_dims=(None, 0))(SO2.identity(dtype=F64), torch.zeros(3, dtype=F64))


def _no_reference_backward(*args):
    raise AssertionError("a first-order backward fell back to the reference path")


@pytest.mark.parametrize("name", GROUP_NAMES)
def test_first_order_reverse_transforms_run_the_cpp_backward(name, monkeypatch):
    """torch.func.grad, jacrev, vjp and their vmap run the C++ backward ops (through their
    batching kernels under vmap, without PyTorch's fallback) and give the eager gradient."""
    G = getattr(torchlie, name)
    Y = exp_ref(name, random_tangents(name, scale=0.6, seed=30))
    p = random_points(name, 3, seed=31)
    w = random_tangents(name, scale=0.6, seed=32)

    def loss(v):
        X = G.compose(G.exp(v), Y)
        Xi = G.inv(X)
        return (G.log(X).square().sum() + G.act(X, p).square().sum() + G.jr(v).sum()
                + G.act_jacobian(Xi, p).sum() + G.adjoint(X).sin().sum()
                + G.adjoint_apply(X, w).square().sum() + G.adjoint_transpose_apply(Xi, w).square().sum())

    V = random_tangents(name, 4, scale=0.6, seed=33)
    expected = torch.stack([torch.autograd.functional.jacobian(loss, v) for v in V])
    monkeypatch.setattr(torchlie._transforms, "_reference_backward", _no_reference_backward)
    one = torch.ones((), dtype=F64)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # "There is a performance drop ... batching rule" fails
        results = [torch.func.vmap(torch.func.grad(loss))(V),
                   torch.stack([torch.func.grad(loss)(v) for v in V]),
                   torch.stack([torch.func.jacrev(loss)(v) for v in V]),
                   torch.func.vmap(torch.func.jacrev(loss))(V),
                   torch.stack([torch.func.vjp(loss, v)[1](one)[0] for v in V])]
    # the same C++ backward ops as eager autograd: equal to rounding (order of the sums)
    scale = float(expected.abs().max())
    for r in results:
        assert (r - expected).abs().max() <= 1e-13 * scale


@pytest.mark.parametrize("name", GROUP_NAMES)
def test_vmap_of_every_backward_op_is_the_direct_call_bit_for_bit(name):
    """The backward ops' batching kernels: operands batched or not (a gradient per sample, never
    summed over the vmapped dimension), operands of different batch ranks."""
    G = getattr(torchlie, name)
    key = G.info.key
    ns = torch.ops.torchlie
    vmap = torch.func.vmap
    v = _operand(name, "tangent", 3, 2, seed=50)
    X = G.exp(v)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        for op, kind in _UNARY.items():
            if op in ("jl", "jr", "jl_inv", "jr_inv"):
                index = ("jl", "jr", "jl_inv", "jr_inv").index(op)
                gJ = _operand(name, "tangent", 3, 2, G.info.dof, seed=51)
                bwd = getattr(ns, f"{key}_jacobian_backward")
                f = lambda a, b: bwd(a, b, index)  # noqa: E731
                args = (v, gJ)
            else:
                x = v if kind == "tangent" else X
                y = getattr(G, op)(x)
                gy = torch.randn(y.shape, dtype=F64, generator=torch.Generator().manual_seed(52))
                bwd = getattr(ns, f"{key}_{op}_backward")
                args = {"exp": (x, y, gy), "log": (x, y, gy), "inv": (y, gy), "adjoint": (x, gy)}[op]
                f = bwd
            direct = f(*args)
            assert torch.equal(vmap(f)(*args), direct), op
            assert torch.equal(vmap(f, in_dims=1, out_dims=1)(*args), direct), op
            # one operand shared by the vmapped samples
            shared = tuple(a[:1].expand(a.shape) for a in args[:1]) + args[1:]
            assert torch.equal(vmap(f, in_dims=(None,) + (0,) * (len(args) - 1))(args[0][0], *args[1:]),
                               f(*shared)), op
        for op, kind in _BINARY.items():
            b = _operand(name, kind, 3, 2, seed=53)
            out = getattr(G, op)(X, b)
            gout = torch.randn(out.shape, dtype=F64, generator=torch.Generator().manual_seed(54))
            f = getattr(ns, f"{key}_{op}_backward")
            direct = f(X, b, gout)
            for a, e in zip(vmap(f)(X, b, gout), direct):
                assert torch.equal(a, e), op
            # X shared by the samples: each sample's gradient of X, not their sum
            gX, gb = vmap(f, in_dims=(None, 0, 0))(X[0], b, gout)
            eX, eb = f(X[:1].expand(X.shape), b, gout)
            assert torch.equal(gX, eX) and torch.equal(gb, eb), op
            # X of a lower batch rank than b in each sample: broadcast as in the direct call
            gX, gb = vmap(f)(X[:, 0], b, gout)
            eX, eb = f(X[:, :1], b, gout)
            assert torch.equal(gX, eX[:, 0]) and torch.equal(gb, eb), op


@pytest.mark.parametrize("name", GROUP_NAMES)
def test_second_order_forward_mode(name):
    """jacfwd(jacfwd(f)) (the inner tangents under an outer forward level run the reference path's
    torch.func.jvp) equals jacfwd(jacrev(f)) and the reference path's Hessian."""
    G = getattr(torchlie, name)
    g = G.info
    ref = torchlie.reference
    # tangents of scale 0.15: SL3's homographies then keep the points' last coordinate away from 0
    # (at 0.3 a point's Hessian entries reach 2.5e9 and the two reference Hessians differ by 1e-6)
    Y = exp_ref(name, random_tangents(name, scale=0.15, seed=15))
    p = random_points(name, 3, seed=16)

    def terms(lib, g, v):
        # every differentiable op once
        X = lib.compose(g, lib.exp(g, v), Y)
        Xi = lib.inv(g, X)
        return (lib.log(g, X).square().sum() + lib.act(g, X, p).square().sum() + lib.jr(g, v).sum()
                + lib.jl_inv(g, 0.5 * v).sum() + lib.act_jacobian(g, Xi, p).sum()
                + lib.adjoint(g, X).sin().sum() + lib.adjoint_apply(g, X, v).square().sum()
                + lib.adjoint_transpose_apply(g, Xi, v).square().sum())

    class _Namespace:  # the group functions with the reference path's signature
        def __getattr__(self, op):
            return lambda g, *args: getattr(G, op)(*args)

    def loss(v):
        return terms(_Namespace(), g, v)

    def loss_ref(v):
        return terms(ref, g, v)

    v = random_tangents(name, scale=0.15, seed=17)
    H = torch.func.jacfwd(torch.func.jacfwd(loss))(v)
    H_ref = torch.func.hessian(loss_ref)(v)
    scale = float(H_ref.abs().max())
    assert (H - H_ref).abs().max() <= 1e-11 * scale
    assert (torch.func.jacfwd(torch.func.jacrev(loss))(v) - H_ref).abs().max() <= 1e-11 * scale
    assert (torch.func.jacrev(torch.func.jacfwd(loss))(v) - H_ref).abs().max() <= 1e-11 * scale


@pytest.mark.parametrize("name", ["SO3", "SE3", "Sim3", "SE2", "SL3"])
def test_grad_and_hessian(name):
    G = getattr(torchlie, name)
    Y = exp_ref(name, random_tangents(name, scale=0.6, seed=5))

    def loss(v):
        return G.log(G.compose(G.exp(v), Y)).square().sum()

    v = random_tangents(name, scale=0.6, seed=6)
    g = torch.func.grad(loss)(v)
    torch.testing.assert_close(g, fd_jacobian(loss, v), rtol=1e-9, atol=1e-10)
    H = torch.func.hessian(loss)(v)
    torch.testing.assert_close(H, fd_jacobian(torch.func.grad(loss), v), rtol=1e-8, atol=1e-9)
    torch.testing.assert_close(H, H.mT, rtol=1e-10, atol=1e-10)


@pytest.mark.parametrize("name", GROUP_NAMES)
def test_registered_op_raises_under_forward_mode(name):
    key = getattr(torchlie, name).info.key
    k = DIMS[name][0]
    v = random_tangents(name, 2, scale=0.6, seed=8)
    with forward_ad.dual_level():
        dual = forward_ad.make_dual(v, torch.ones_like(v))
        with pytest.raises(NotImplementedError, match="forward-mode AD"):
            getattr(torch.ops.torchlie, f"{key}_exp")(dual)
        with pytest.raises(NotImplementedError, match="forward-mode AD"):
            getattr(torch.ops.torchlie, f"{key}_jacobian")(dual, 0)
    assert k == v.shape[-1]


class _Layer(torch.nn.Module):
    def __init__(self):
        super().__init__()
        self.group = torchlie.SE3
        self.delta = torch.nn.Parameter(torch.zeros(6, dtype=F64))

    def forward(self, X):
        return self.group.compose(self.group.exp(self.delta), X)


def test_group_objects_pickle_as_the_module_level_names():
    for G in torchlie.ALL_GROUPS:
        assert pickle.loads(pickle.dumps(G)) is G
        assert copy.deepcopy(G) is G
        assert copy.copy(G) is G
    layer = _Layer()
    buf = io.BytesIO()
    torch.save(layer, buf)
    buf.seek(0)
    loaded = torch.load(buf, weights_only=False)
    assert loaded.group is torchlie.SE3
    X = exp_ref("SE3", random_tangents("SE3", scale=0.6, seed=9))
    torch.testing.assert_close(loaded(X), X, rtol=0, atol=0)


def test_an_op_without_a_tangent_formula_raises_under_forward_mode(monkeypatch):
    """A differentiable op whose tangent formula is missing raises NotImplementedError naming it
    under forward-mode AD, never a None or zero tangent."""
    jvp = torchlie._transforms._JVP
    monkeypatch.setattr(torchlie._transforms, "_JVP", {k: f for k, f in jvp.items() if k != "exp"})
    G = torchlie.LieGroup(torchlie.SE3.info)  # a group object built without the formula
    v = random_tangents("SE3", scale=0.6, seed=60)
    with pytest.raises(NotImplementedError, match="SE3.exp: forward-mode AD"):
        torch.func.jvp(G.exp, (v,), (torch.ones_like(v),))
    with forward_ad.dual_level():
        with pytest.raises(NotImplementedError, match="SE3.exp: forward-mode AD"):
            G.exp(forward_ad.make_dual(v, torch.ones_like(v)))
    # the reverse mode of the op is unaffected
    torch.testing.assert_close(torch.func.grad(lambda x: G.exp(x).sum())(v),
                               torch.func.grad(lambda x: torchlie.SE3.exp(x).sum())(v), rtol=0, atol=0)
