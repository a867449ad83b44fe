"""The autocast policy (torchlie/_autocast.py, docs/api.md "PyTorch transforms").

Inside torch.autocast for the inputs' device every group function and every registered op brings
its floating inputs to float32, or to float64 when one of them is float64, and runs with autocast
off: the result is bit for bit the call with the inputs cast that way by hand. Gradients reach
each input in its own dtype. Outside autocast mixed dtypes still raise.
"""
from __future__ import annotations

import pytest
import torch

import torchlie

from conftest import GROUP_NAMES, OPTABLE, api_ops, method, op_params, standard_inputs

BF16, F16, F32, F64 = torch.bfloat16, torch.float16, torch.float32, torch.float64

# every group function with tensor arguments: the kernel ops (homogeneous points too), retract,
# interpolate, hat, vee, project, is_valid and act_normal_equations
OPS = api_ops(python=("hat", "vee", "project", "is_valid"), normal_equations=True)


def _vo_layer():
    """examples/vo_layer.py as a module (the examples folder is not a package)."""
    import importlib.util
    import os
    import sys

    path = os.path.join(os.path.dirname(os.path.abspath(__file__)), os.pardir, "examples", "vo_layer.py")
    if "vo_layer" not in sys.modules:
        spec = importlib.util.spec_from_file_location("vo_layer", path)
        mod = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(mod)
        sys.modules["vo_layer"] = mod
    return sys.modules["vo_layer"]


def _autocast(dtype=BF16):
    return torch.autocast("cpu", dtype=dtype)


def _inputs(name, op):
    return standard_inputs(name, op, batch=(3,), dtype=F64)


def _floats(args):
    return [i for i, a in enumerate(args) if isinstance(a, torch.Tensor) and a.is_floating_point()]


def _with(args, dtypes):
    """args with the floating tensors cast to dtypes (one per floating tensor, in order)."""
    out, it = list(args), iter(dtypes)
    for i in _floats(args):
        out[i] = args[i].to(next(it))
    return tuple(out)


def _assert_same(a, b):
    a = a if isinstance(a, tuple) else (a,)
    b = b if isinstance(b, tuple) else (b,)
    assert len(a) == len(b)
    for x, y in zip(a, b):
        assert x.dtype == y.dtype
        assert torch.equal(x, y), (x, y)


def _mixed(n, low):
    """Mixed low / float32 dtypes of n floating arguments: each argument in low once."""
    if n == 1:
        return [(low,)]
    return [tuple(low if j == i else F32 for j in range(n)) for i in range(n)] + [(low,) * n]


@pytest.mark.parametrize("name,op", op_params(OPS))
def test_low_precision_inputs_give_the_float32_call(name, op):
    G = getattr(torchlie, name)
    f = method(G, op)
    args = _inputs(name, op)
    n = len(_floats(args))
    expected = f(*_with(args, (F32,) * n))
    for low in (BF16, F16):
        for dtypes in _mixed(n, low):
            # the low-precision inputs are exactly representable as themselves: cast from float32
            # by hand both ways, the autocast call sees the same values
            a = _with(_with(args, (F32,) * n), dtypes)
            with _autocast(low):
                out = f(*a)
            _assert_same(out, f(*_with(a, (F32,) * n)))
        with _autocast(BF16):
            _assert_same(f(*_with(args, (F32,) * n)), expected)


@pytest.mark.parametrize("name,op", op_params(OPS))
def test_a_float64_input_makes_every_input_float64(name, op):
    G = getattr(torchlie, name)
    f = method(G, op)
    args = _inputs(name, op)
    n = len(_floats(args))
    expected = f(*args)
    with _autocast():
        _assert_same(f(*args), expected)
    if n == 1:
        return
    for i in range(n):
        dtypes = tuple(F64 if j == i else (BF16 if j % 2 else F32) for j in range(n))
        a = _with(args, dtypes)
        with _autocast():
            out = f(*a)
        _assert_same(out, f(*_with(a, (F64,) * n)))


def _registered_cases():
    for name in GROUP_NAMES:
        for op in OPTABLE.OPS.values():
            yield pytest.param(name, op.name, id=f"{name}-{op.name}")


def _registered_args(name, op):
    if op == "jacobian":
        return (standard_inputs(name, "jl")[0], 1)
    return standard_inputs(name, op)


@pytest.mark.parametrize("name,op", list(_registered_cases()))
def test_registered_ops_follow_the_policy(name, op):
    G = getattr(torchlie, name)
    fn = getattr(torch.ops.torchlie, f"{G.info.key}_{op}").default
    args = _registered_args(name, op)
    n = len(_floats(args))
    for dtypes, widest in [((BF16,) * n, F32), (tuple(BF16 if i % 2 else F32 for i in range(n)), F32),
                           (tuple(F64 if i == n - 1 else BF16 for i in range(n)), F64)]:
        a = _with(_with(args, (F32,) * n), dtypes)
        with _autocast():
            out = fn(*a)
        _assert_same(out, fn(*_with(a, (widest,) * n)))
    # outside autocast the op keeps rejecting mixed dtypes
    if n > 1:
        with pytest.raises(TypeError, match="same dtype"):
            fn(*_with(args, (F32,) + (F64,) * (n - 1)))


def test_registered_backward_op_follows_the_policy():
    X = standard_inputs("SE3", "compose")
    grad = torch.ones(3, 4, 4, dtype=BF16)
    op = torch.ops.torchlie.se3_compose_backward.default
    with _autocast():
        out = op(X[0].float(), X[1].bfloat16(), grad)
    _assert_same(out, op(X[0].float(), X[1].bfloat16().float(), grad.float()))


@pytest.mark.parametrize("name,op", op_params(["exp", "compose", "act", "adjoint_apply", "jl", "retract"]))
def test_gradients_reach_each_input_in_its_own_dtype(name, op):
    G = getattr(torchlie, name)
    f = method(G, op)
    args = _inputs(name, op)
    n = len(args)
    dtypes = (BF16, F32)[:n] if n == 2 else (BF16,)
    a = [x.to(d).requires_grad_() for x, d in zip(args, dtypes)]
    with _autocast():
        out = f(*a)
    assert out.dtype == F32
    out.square().sum().backward()
    b = [x.detach().float().requires_grad_() for x in a]
    f(*b).square().sum().backward()
    for x, y in zip(a, b):
        assert x.grad.dtype == x.dtype
        assert torch.equal(x.grad, y.grad.to(x.dtype))


def test_linear_then_retract_trains_under_autocast():
    torch.manual_seed(0)
    SE3 = torchlie.SE3
    lin = torch.nn.Linear(5, 6)
    X = SE3.exp(0.3 * torch.randn(4, 6))
    x = torch.randn(4, 5)
    target = SE3.exp(0.3 * torch.randn(4, 6))
    with _autocast():
        d = lin(x)
        assert d.dtype == BF16
        Y = SE3.retract(X, d)
        p = SE3.act(Y, torch.randn(4, 3, dtype=BF16))
        loss = SE3.log(SE3.compose(SE3.inv(target), Y)).square().sum() + p.square().sum()
    assert Y.dtype == p.dtype == loss.dtype == F32
    loss.backward()
    assert lin.weight.grad.dtype == F32 and torch.isfinite(lin.weight.grad).all()
    # the same with d cast to float32 by hand (autocast's bf16 Linear output is kept)
    with _autocast():
        d = lin(x)
    Y2 = SE3.retract(X, d.float())
    torch.testing.assert_close(Y2, Y.detach(), rtol=0, atol=0)  # bitwise: the same float32 call


def test_vo_layer_trains_under_autocast():
    vo_layer = _vo_layer()

    torch.manual_seed(0)
    gen = torch.Generator().manual_seed(0)
    p, q, feats, T_gt, _ = vo_layer.make_batch(4, 32, gen)
    net = vo_layer.WeightNet(2)
    opt = torch.optim.SGD(net.parameters(), lr=1e-3)
    with _autocast():
        T = vo_layer.gn_solve_se3(p, q, lambda k, e2: net(feats, e2, k).float(), 2)
        loss = vo_layer.pose_loss(T, T_gt)
    assert T.dtype == F32
    opt.zero_grad()
    loss.backward()
    grads = [w.grad for w in net.parameters()]
    assert all(g is not None and g.dtype == F32 and torch.isfinite(g).all() for g in grads)
    assert any(g.abs().sum() > 0 for g in grads)
    opt.step()


def test_mixed_dtypes_still_raise_outside_autocast():
    SE3 = torchlie.SE3
    X = SE3.identity(2)
    with pytest.raises(TypeError, match="same dtype, got BFloat16 and Float"):
        SE3.compose(X.bfloat16(), X)
    with pytest.raises(TypeError, match="same dtype"):
        SE3.act(X, torch.zeros(2, 3, dtype=BF16))
    with pytest.raises(TypeError, match="same dtype"):
        torch.ops.torchlie.se3_compose(X, X.double())
    # a low-precision call outside autocast keeps its dtype
    assert SE3.exp(torch.zeros(6, dtype=BF16)).dtype == BF16
    # and autocast off inside an autocast region is outside autocast
    with _autocast(), torch.autocast("cpu", enabled=False):
        with pytest.raises(TypeError, match="same dtype"):
            SE3.compose(X.bfloat16(), X)


def test_integer_inputs_are_rejected_under_autocast():
    with _autocast(), pytest.raises(TypeError, match="floating-point"):
        torchlie.SE3.exp(torch.zeros(6, dtype=torch.int64))


def test_autocast_of_another_device_leaves_these_tensors_alone():
    # CPU autocast on, meta tensors: not cast (meta has no autocast), so mixed dtypes raise
    X = torch.empty(2, 4, 4, device="meta")
    with _autocast():
        with pytest.raises(TypeError, match="same dtype"):
            torchlie.SE3.compose(X.bfloat16(), X)
        assert torchlie.SE3.exp(torch.empty(6, dtype=BF16, device="meta")).dtype == BF16
    # another device's autocast on (set directly: this build may have no such device), CPU off
    torch.set_autocast_enabled("cuda", True)
    try:
        assert torch._C._is_any_autocast_enabled() and not torch.is_autocast_enabled("cpu")
        Y = torchlie.SE3.identity(2)
        with pytest.raises(TypeError, match="same dtype"):
            torchlie.SE3.compose(Y.bfloat16(), Y)
        assert torchlie.SE3.exp(torch.zeros(6, dtype=BF16)).dtype == BF16
        assert torchlie.SE3.retract(Y.bfloat16(), torch.zeros(2, 6, dtype=BF16)).dtype == BF16
    finally:
        torch.set_autocast_enabled("cuda", False)
