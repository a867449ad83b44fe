"""PyTorch's transforms and AD modes through the namespace objects: exact, or a loud error.

The differentiating torch.func transforms (jacfwd, jacrev, grad, hessian, jvp) and forward-mode
AD (torch.autograd.forward_ad, jacobian(strategy="forward-mode")) run the reference path's torch
ops (torchlie/_group.py routes them there); each is compared with Richardson-extrapolated central
differences in float64 and with the reverse-mode Jacobian of the C++ backward. vmap alone runs
the registered C++ ops through their batching kernels and is compared with the direct call bit
for bit. The registered
C++ ops themselves raise NotImplementedError under forward-mode AD instead of dropping the tangent.
The group objects pickle as the module-level names.
"""
from __future__ import annotations

import copy
import io
import pickle
import warnings

import pytest
import torch
from torch.autograd import forward_ad

import torchlie

from conftest import DIMS, GROUP_NAMES, exp_ref, projection_inputs, random_elements, random_points, random_tangents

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


def _cases():
    ops = ["exp", "log", "inv", "adjoint", "compose", "act", "act_jacobian", "adjoint_apply",
           "adjoint_transpose_apply", "jl", "jr", "jl_inv", "jr_inv"]
    for name in GROUP_NAMES:
        for op in ops:
            yield pytest.param(name, op, id=f"{name}-{op}")


def _function_and_input(name, op):
    """(f of one tensor x, x): the op as a function of its first argument (others fixed). A group
    element argument is perturbed along the group, X = exp(delta) X0 with exp the matrix
    exponential (torch's, differentiable by every transform): gradients with respect to group
    elements are defined along the group (docs/api.md), so x is the tangent delta."""
    G = getattr(torchlie, name)
    X0 = exp_ref(name, random_tangents(name, scale=0.6, seed=1))
    Y = exp_ref(name, random_tangents(name, scale=0.6, seed=2))
    v = random_tangents(name, scale=0.6, seed=3)
    p = random_points(name)
    if op in ("exp", "jl", "jr", "jl_inv", "jr_inv"):
        return getattr(G, op), v

    def along(delta):
        return torch.linalg.matrix_exp(G.hat(delta)) @ X0

    if op in ("log", "inv", "adjoint"):
        return (lambda d: getattr(G, op)(along(d))), torch.zeros_like(v)
    b = {"compose": Y, "act": p, "act_jacobian": p, "adjoint_apply": v, "adjoint_transpose_apply": v}[op]
    return (lambda d: getattr(G, op)(along(d), b)), torch.zeros_like(v)


@pytest.mark.parametrize("name,op", list(_cases()))
def test_jacfwd_jacrev_and_forward_ad_against_finite_differences(name, op):
    f, x = _function_and_input(name, op)
    ref = fd_jacobian(f, x)
    scale = ref.abs().max()
    rev = torch.autograd.functional.jacobian(f, x)  # the C++ backward (reverse mode, eager)
    constant = bool(scale == 0)  # constant on the group: SO2's adjoint and Jacobians
    if constant:
        scale = torch.ones((), dtype=F64)
    assert (rev - ref).abs().max() <= 1e-8 * scale
    for J in (torch.func.jacfwd(f)(x), torch.func.jacrev(f)(x),
              torch.autograd.functional.jacobian(f, x, strategy="forward-mode", vectorize=True)):
        assert J.shape == ref.shape
        assert (J - rev).abs().max() <= 1e-10 * scale
    t = torch.randn(x.shape, dtype=F64, generator=torch.Generator().manual_seed(7))
    with forward_ad.dual_level():
        out = f(forward_ad.make_dual(x, t))
        tangent = forward_ad.unpack_dual(out).tangent
    if tangent is None:  # PyTorch's zero tangent of a constant output (torch.ones_like)
        assert constant
        return
    expected = (rev.reshape(-1, x.numel()) @ t.reshape(-1)).reshape(tangent.shape)
    assert (tangent - expected).abs().max() <= 1e-10 * scale * t.abs().sum()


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


_UNARY = {"exp": "tangent", "log": "element", "inv": "element", "adjoint": "element",
          "jl": "tangent", "jr": "tangent", "jl_inv": "tangent", "jr_inv": "tangent"}
_BINARY = {"compose": "element", "act": "point", "act_jacobian": "point", "adjoint_apply": "tangent",
           "adjoint_transpose_apply": "tangent"}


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
