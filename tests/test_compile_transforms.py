"""torch.compile of torch.func transforms over the group functions.

Under torch.compile the router sends the calls inside a differentiating transform (jacrev, grad,
...) to the reference path's torch ops (Dynamo does not trace an autograd.Function with a custom
jvp, which eager transforms run on the C++ kernels, torchlie/_transforms.py), so the compiled
Jacobian is the eager one to rounding (fullgraph=True, backends "eager" and "aot_eager"; inductor
compiles the same graph but takes minutes to compile on a CPU). jacrev(vmap(f)) compiled raises a RuntimeError (the differentiating
transform under the vmap is not visible to the traced router); eager it works.
"""
from __future__ import annotations

import pytest
import torch

import torchlie

from conftest import SLOW, random_tangents

F64 = torch.float64
SE3 = torchlie.SE3


def _f():
    Y = SE3.exp(random_tangents("SE3", scale=0.6, seed=11))

    def f(v):
        return SE3.log(SE3.compose(Y, SE3.exp(v)))

    return f


@SLOW
@pytest.mark.parametrize("backend", ["eager", "aot_eager"])
def test_compiled_jacrev_equals_eager_jacrev(backend):
    f = _f()
    v = random_tangents("SE3", scale=0.6, seed=12)
    V = random_tangents("SE3", 4, scale=0.6, seed=13)
    for fn, x in ((torch.func.jacrev(f), v), (torch.func.vmap(torch.func.jacrev(f)), V)):
        torch._dynamo.reset()
        expected = fn(x)
        out = torch.compile(fn, backend=backend, fullgraph=True)(x)
        assert out.dtype == F64 and out.shape == expected.shape
        # reference path (compiled) vs C++ kernels (eager): measured 1.1e-15 apart (largest entry
        # 1.04); the bound leaves room for other platforms' libm
        torch.testing.assert_close(out, expected, rtol=0, atol=1e-13)
    # and the eager transform's Jacobian is the C++ backward's (plain autograd): measured 5.6e-16
    # apart (largest entry 0.99)
    torch.testing.assert_close(torch.func.jacrev(f)(v), torch.autograd.functional.jacobian(f, v),
                               rtol=1e-10, atol=1e-12)


def test_compiled_plain_call_still_runs_the_registered_ops():
    f = _f()
    v = random_tangents("SE3", 3, scale=0.6, seed=14)
    torch._dynamo.reset()
    gm = []

    def backend(g, inputs):
        gm.append(g)
        return g.forward

    out = torch.compile(f, backend=backend, fullgraph=True)(v)
    assert torch.equal(out, f(v))
    targets = {str(n.target) for g in gm for n in g.graph.nodes if n.op == "call_function"}
    assert {"torchlie.se3_exp.default", "torchlie.se3_compose.default", "torchlie.se3_log.default"} <= targets


def test_compiled_jacrev_of_vmap_raises():
    f = _f()
    V = random_tangents("SE3", 3, scale=0.6, seed=15)
    fn = torch.func.jacrev(torch.func.vmap(f))
    assert fn(V).shape == (3, 6, 3, 6)  # eager: the reference path
    torch._dynamo.reset()
    with pytest.raises(RuntimeError, match="functorch transforms"):
        torch.compile(fn, backend="eager")(V)
