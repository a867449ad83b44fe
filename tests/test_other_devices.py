"""The path of devices without C++ kernels (CUDA, MPS, ...): the public API runs the pure-PyTorch
reference inside torchlie/_ops.py's autograd.Functions. This machine has no such device, so the
tests route CPU tensors through that path by declaring only "meta" native, and check it against
the C++ path (its own tests check it against the note's definitions): same values, same
first- and second-order gradients, and no torchlie op dispatched."""
from __future__ import annotations

import pytest
import torch

import torchlie
from conftest import api_ops, method, op_params, random_elements, random_points, random_tangents, standard_inputs

F64 = torch.float64
# the ops that dispatch one registered op, with Euclidean and homogeneous points (conftest's
# table); the fixture reference_path (conftest) routes CPU tensors through the reference path
_OPS = api_ops(derived=False)


def _args(name, op):
    return standard_inputs(name, op)


def _run(G, op, args):
    """Value, first-order gradients (random cotangent) and the gradients of their sum
    (a second-order quantity) of G.<op>(*args)."""
    ins = [a.clone().requires_grad_() for a in args]
    out = method(G, op)(*ins)
    cot = torch.randn(out.shape, dtype=out.dtype, generator=torch.Generator().manual_seed(7))
    grads = torch.autograd.grad(out, ins, cot, create_graph=True)
    total = sum(g.sum() for g in grads)
    # (SO2's Jacobians are constant: their gradient has no graph, the second order is zero)
    second = torch.autograd.grad(total, ins, allow_unused=True) if total.requires_grad else [None] * len(ins)
    second = [torch.zeros_like(a) if s is None else s for a, s in zip(ins, second)]
    return out.detach(), [g.detach() for g in grads], second


@pytest.mark.parametrize("name,op", op_params(_OPS))
def test_reference_path_equals_cpp_path(name, op, request):
    G = getattr(torchlie, name)
    args = _args(name, op)
    cpp = _run(G, op, args)
    request.getfixturevalue("reference_path")
    with torch.profiler.profile(activities=[torch.profiler.ProfilerActivity.CPU]) as prof:
        ref = _run(G, op, args)
    dispatched = sorted({e.name for e in prof.events() if e.name.startswith("torchlie::")})
    assert not dispatched, f"the reference path dispatched C++ ops: {dispatched}"
    # the reference and the C++ kernels evaluate the same formulas in a different order;
    # measured max |a - b| / (1 + |b|) over all groups, ops and orders: 1.6e-14 (SL3 exp), so
    # 1e-12 fails on any real difference
    tol = dict(rtol=1e-12, atol=1e-12)
    torch.testing.assert_close(ref[0], cpp[0], **tol)
    for a, b in zip(ref[1] + ref[2], cpp[1] + cpp[2]):
        torch.testing.assert_close(a, b, **tol)


@pytest.mark.parametrize("name", ["SO3", "SE3", "SL3"])
def test_reference_path_gradcheck(name, reference_path):
    G = getattr(torchlie, name)
    v = random_tangents(name, 2, scale=0.6, seed=4).requires_grad_()
    X0 = random_elements(name, 2, scale=0.6, seed=5)
    p = random_points(name, 2).requires_grad_()
    d = torch.zeros_like(v, requires_grad=True)

    def f(v, d, p):
        X = G.compose(G.exp(d), X0)  # perturbed along the group
        return G.act(G.compose(G.exp(v), X), p), G.log(X)

    assert torch.autograd.gradcheck(f, (v, d, p))
    assert torch.autograd.gradgradcheck(f, (v, d, p))


def test_reference_path_validates(reference_path):
    with pytest.raises(ValueError, match=r"expected a tangent of shape \(\.\.\., 6\)"):
        torchlie.SE3.exp(torch.zeros(2, 5, dtype=F64, requires_grad=True))
    with pytest.raises(TypeError):
        torchlie.SE3.log(torch.zeros(2, 4, 4, dtype=torch.int64))
