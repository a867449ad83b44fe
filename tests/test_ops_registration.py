"""The registered C++ ops torch.ops.torchlie.*: opcheck every one of them (forward and
backward ops, with the arguments the public API really passes), torch.compile with
fullgraph=True, and their names in the profiler."""
from __future__ import annotations

import functools
import re

import pytest
import torch
from torch.utils._python_dispatch import TorchDispatchMode

import torchlie

from conftest import (API_ARGS, GROUP_NAMES, NORMAL_EQUATIONS_OPS, OPTABLE, api_ops, applies, call, group, op_params,
                      random_points, random_tangents, standard_inputs)

F64 = torch.float64
OPCHECK_UTILS = ("test_schema", "test_faketensor", "test_aot_dispatch_dynamic")

# every public op that dispatches a registered op (conftest's table): the kernel ops (with the
# homogeneous-point variants), interpolate, retract and the normal equations
# (hat, vee, project, is_valid are pure PyTorch compositions: they dispatch no torchlie op)
API_OPS = api_ops(normal_equations=True)


def registered_ops():
    names = [n for n in torch._C._dispatch_get_all_op_names() if n.startswith("torchlie::")]
    return sorted(set(names))


class _Recorder(TorchDispatchMode):
    def __init__(self):
        super().__init__()
        self.calls = {}

    def __torch_dispatch__(self, func, types, args=(), kwargs=None):
        kwargs = kwargs or {}
        if func.namespace == "torchlie":
            key = func.name()  # "torchlie::se3_exp" / with overload
            if key not in self.calls:
                clone = lambda x: x.detach().clone() if isinstance(x, torch.Tensor) else x  # noqa
                self.calls[key] = (func, torch.utils._pytree.tree_map(clone, args),
                                   torch.utils._pytree.tree_map(clone, kwargs))
        return func(*args, **kwargs)


@functools.lru_cache(maxsize=None)
def record(name, op):
    """Run op forward and first-order backward; return {op_name: (overload, args, kwargs)}."""
    G = group(name)
    # the normal equations dispatch their fused op and, in the backward, its fused backward op
    grad = op not in NORMAL_EQUATIONS_OPS or OPTABLE.OPS[op].fused_backward
    args = [a.clone().requires_grad_() if grad else a.clone() for a in standard_inputs(name, op)]
    rec = _Recorder()
    with rec:
        out = call(G, op, *args)
        outs = [o for o in (out if isinstance(out, tuple) else (out,))
                if isinstance(o, torch.Tensor) and o.dtype.is_floating_point and o.requires_grad]
        if outs:
            torch.autograd.grad(outs, [a for a in args], [torch.ones_like(o) for o in outs], allow_unused=True)
    # float32 and a second batch shape so the fake kernels see more than one case
    return rec.calls


_CHECKED = set()


@pytest.mark.parametrize("name,op", op_params(API_OPS))
def test_opcheck(name, op):
    calls = record(name, op)
    assert calls, f"{name}.{op} dispatches no torchlie op"
    for key, (func, args, kwargs) in sorted(calls.items()):
        if key in _CHECKED:  # already opchecked through another public op (e.g. interpolate)
            continue
        _CHECKED.add(key)
        torch.library.opcheck(func, args, kwargs, test_utils=OPCHECK_UTILS)
        # and on float32 copies of the same arguments
        cast = lambda x: x.float() if isinstance(x, torch.Tensor) and x.is_floating_point() else x  # noqa
        args32 = torch.utils._pytree.tree_map(cast, args)
        kwargs32 = torch.utils._pytree.tree_map(cast, kwargs)
        torch.library.opcheck(func, args32, kwargs32, test_utils=OPCHECK_UTILS)
        if _differentiable_forward(key):
            # the forward ops have Autograd kernels of their own (csrc/autograd.cpp), so a call
            # with inputs that require grad records the C++ node named after the op and group
            assert torch._C._dispatch_has_kernel_for_dispatch_key(func.name(), "Autograd"), key
            grad_args = [a.clone().requires_grad_() if isinstance(a, torch.Tensor) and a.is_floating_point()
                         else a for a in args]
            torch.library.opcheck(func, grad_args, kwargs, test_utils=("test_autograd_registration",))
            node = func(*grad_args, **kwargs).grad_fn.name()
            op_name = key.split("::")[1].split("_", 1)[1]
            expected = "".join(w.title() for w in op_name.split("_"))
            assert node == f"torch::autograd::CppNode<torchlie::autograd::{expected}>", node


def _differentiable_forward(key):
    return not key.endswith("_backward") and not any(key.endswith("_" + op) for op in NORMAL_EQUATIONS_OPS)


# torchlie::reference_backward has no CPU kernel to opcheck: its one kernel is
# CompositeImplicitAutograd (Python), which the Autograd kernels call only in a backward run
# with grad mode on; test_reference_backward_routing reaches it, gradgradcheck tests its values.
_COMPOSITE_ONLY = {"torchlie::reference_backward"}


def test_every_registered_op_is_exercised_and_opchecked():
    ops = registered_ops()
    assert ops, "no torch.ops.torchlie.* registered"
    seen = set()
    for name in GROUP_NAMES:
        for op in API_OPS:
            if applies(name, op):
                seen |= {key.split(".")[0] for key in record(name, op)}
    seen |= set(_record_functions())
    missing = [o for o in ops if o not in seen and o not in _COMPOSITE_ONLY]
    assert not missing, f"registered ops never reached through the public API: {missing}"
    # every group has forward and backward C++ ops
    for name in GROUP_NAMES:
        key = name.lower()
        for base in ("exp", "log"):
            assert f"torchlie::{key}_{base}" in ops, f"missing torchlie::{key}_{base}"
            assert f"torchlie::{key}_{base}_backward" in ops, f"missing {key}_{base}_backward"


def _function_calls():
    """A public call of each function of no group (csrc/library/functions.def)."""
    g = torch.Generator().manual_seed(3)
    src = torch.rand(3, 6, 2, dtype=F64, generator=g)
    dst = src + 0.1 * torch.rand(3, 6, 2, dtype=F64, generator=g)
    M = torch.randn(3, 4, 8, dtype=F64, generator=g)
    return {"torchlie::hartley_normalize": lambda: torchlie.hartley_normalize(src),
            "torchlie::homography_dlt": lambda: torchlie.SL3.dlt(src, dst),
            "torchlie::solve_spd": lambda: torchlie.solve_spd(M @ M.mT, M[..., 0], M[..., 1].abs()),
            "torchlie::solve_spd_backward": lambda: _solve_spd_gradient(M.clone().requires_grad_())}


def _solve_spd_gradient(M):
    return torch.autograd.grad(torchlie.solve_spd(M @ M.mT, M[..., 0], M[..., 1].abs())[0].sum(), M)


@functools.lru_cache(maxsize=None)
def _record_functions():
    rec = _Recorder()
    with rec:
        for call_ in _function_calls().values():
            call_()
    return {key.split(".")[0]: v for key, v in rec.calls.items()}


def test_every_function_is_opchecked():
    calls = _record_functions()
    assert set(calls) == set(_function_calls()), sorted(calls)
    for key, (func, args, kwargs) in calls.items():
        torch.library.opcheck(func, args, kwargs, test_utils=OPCHECK_UTILS)
        torch.library.opcheck(func, tuple(a.float() if isinstance(a, torch.Tensor) else a for a in args), kwargs,
                              test_utils=OPCHECK_UTILS)


def test_functions_def_matches_the_python_table():
    import os

    from torchlie._optable import FUNCTIONS

    path = os.path.join(os.path.dirname(__file__), "..", "csrc", "library", "functions.def")
    defs = dict(re.findall(r'^TORCHLIE_FUNCTION\((\w+),\s*"([^"]*)"', open(path).read(), re.M))
    assert set(defs) == set(FUNCTIONS)
    for name, schema in defs.items():
        assert schema.split("->")[0].count("Tensor") == len(FUNCTIONS[name]), name


def _profiled_torchlie_ops(fn):
    with torch.profiler.profile(activities=[torch.profiler.ProfilerActivity.CPU]) as prof:
        fn()
    return {e.name for e in prof.events() if e.name.startswith("torchlie::")}


@pytest.mark.parametrize("create_graph", [False, True])
def test_reference_backward_routing(create_graph):
    """First-order backward on CPU: the C++ backward ops, never the reference; a backward with
    create_graph=True: torchlie::reference_backward (differentiable), whose gradient has a graph
    and equals the C++ backward's."""
    G = group("SE3")
    v = random_tangents("SE3", 3, scale=0.7, seed=5).requires_grad_()
    p = random_points("SE3", 3)
    results = {}

    def run():
        q = G.act(G.exp(v), p)
        (gv,) = torch.autograd.grad(q.sum(), v, create_graph=create_graph)
        results["gv"] = gv

    names = _profiled_torchlie_ops(run)
    assert {"torchlie::se3_exp", "torchlie::se3_act"} <= names, sorted(names)
    if create_graph:
        assert "torchlie::reference_backward" in names, sorted(names)
        assert "torchlie::se3_exp_backward" not in names and "torchlie::se3_act_backward" not in names
        assert results["gv"].requires_grad
        (g_cpp,) = torch.autograd.grad(G.act(G.exp(v), p).sum(), v)
        # the same formulas in another order: measured max |ref - cpp| / (1 + |cpp|) 4.3e-16
        # over 20 seeds, so 1e-13 fails on any real difference
        torch.testing.assert_close(results["gv"].detach(), g_cpp, rtol=1e-13, atol=1e-13)
    else:
        assert {"torchlie::se3_exp_backward", "torchlie::se3_act_backward"} <= names, sorted(names)
        assert "torchlie::reference_backward" not in names
        assert not results["gv"].requires_grad


def test_ops_namespace_callable():
    v = torch.zeros(2, 6, dtype=F64)
    X = torch.ops.torchlie.se3_exp(v)
    assert torch.equal(X, torch.eye(4, dtype=F64).expand(2, 4, 4))


# --------------------------------------------------------------------------------------
# torch.compile
# --------------------------------------------------------------------------------------
def _pipeline(G):
    def f(v, w, p):
        X = G.exp(v)
        Y = G.exp(w)
        Z = G.compose(X, Y)
        q = G.act(Z, p)
        lg = G.log(Z)
        return q, lg

    return f


def _compare_compiled(name, backend):
    G = group(name)
    f = _pipeline(G)
    v = random_tangents(name, 4, scale=0.5, seed=1)
    w = random_tangents(name, 4, scale=0.5, seed=2)
    p = random_points(name, 4)
    torch._dynamo.reset()
    cf = torch.compile(f, fullgraph=True, backend=backend)
    ins_e = [x.clone().requires_grad_() for x in (v, w, p)]
    ins_c = [x.clone().requires_grad_() for x in (v, w, p)]
    qe, le = f(*ins_e)
    qc, lc = cf(*ins_c)
    torch.testing.assert_close(qc, qe, rtol=1e-12, atol=1e-12)
    torch.testing.assert_close(lc, le, rtol=1e-12, atol=1e-12)
    gq = torch.randn(qe.shape, dtype=F64, generator=torch.Generator().manual_seed(0))
    gl = torch.randn(le.shape, dtype=F64, generator=torch.Generator().manual_seed(1))
    ge = torch.autograd.grad((qe, le), ins_e, (gq, gl))
    gc = torch.autograd.grad((qc, lc), ins_c, (gq, gl))
    for a, b in zip(gc, ge):
        torch.testing.assert_close(a, b, rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize("name", GROUP_NAMES)
def test_compile_fullgraph_aot_eager(name):
    _compare_compiled(name, "aot_eager")


@pytest.mark.parametrize("name", ["SE3"])
def test_compile_fullgraph_inductor(name):
    _compare_compiled(name, "inductor")


def test_ops_visible_in_profiler():
    G = group("SE3")
    v = random_tangents("SE3", 3).requires_grad_()
    with torch.profiler.profile(activities=[torch.profiler.ProfilerActivity.CPU]) as prof:
        X = G.exp(v)
        out = G.log(X)
        out.sum().backward()
    names = {e.name for e in prof.events()}
    assert "torchlie::se3_exp" in names, sorted(n for n in names if "lie" in n)
    assert "torchlie::se3_log" in names
    assert any(n.startswith("torchlie::se3_exp_backward") or n == "torchlie::se3_exp_backward"
               for n in names), sorted(n for n in names if "torchlie" in n)


# ---------------------------------------------------------------------------------------------
# the op table: csrc/library/ops.def and torchlie/_optable.py describe the same ops
def _ops_def():
    import os

    path = os.path.join(os.path.dirname(__file__), "..", "csrc", "library", "ops.def")
    text = open(path).read()
    ops = {}
    for m in re.finditer(r'^TORCHLIE_OP\((\w+),\s*\w+,\s*(\w+),\s*"([^"]*)"', text, re.M):
        ops[m.group(1)] = (m.group(2), m.group(3))
    for m in re.finditer(r'^TORCHLIE_FORWARD_OP\((\w+),\s*"([^"]*)"', text, re.M):
        ops[m.group(1)] = (None, m.group(2))
    for m in re.finditer(r'^TORCHLIE_FUSED_OP\((\w+),\s*"([^"]*)"', text, re.M):
        ops[m.group(1)] = ("fused", m.group(2))
    return ops


_KIND_OF_FUNCTION = {"SavesOutputFn": "saves_output", "InvFn": "inv", "UnaryFn": "unary",
                     "BinaryFn": "binary", "JacobianFn": "jacobian", None: None, "fused": None}


# the argument names of the C++ schemas and the kinds of the op table
_KIND_OF_SCHEMA_ARGUMENT = {"X": "element", "Y": "element", "v": "tangent", "a": "tangent", "w": "tangent",
                            "p": "point", "kind": "jacobian_kind", "target": "points", "weight": "weights",
                            "uv": "image_points", "K": "intrinsics"}


def _schema_kinds(name, schema):
    args = re.findall(r"(Tensor|int) (\w+)", schema.split("->")[0])
    kinds = [_KIND_OF_SCHEMA_ARGUMENT[a] for _, a in args]
    if name in NORMAL_EQUATIONS_OPS:  # p is the (..., P, d) points there
        kinds[1] = "points"
    return tuple(kinds)


def test_op_table_matches_ops_def():
    from torchlie._optable import OPS

    ops_def = _ops_def()
    assert set(ops_def) == set(OPS)
    for name, (fn_kind, schema) in ops_def.items():
        op = OPS[name]
        assert _KIND_OF_FUNCTION[fn_kind] == op.backward, name
        assert op.fused_backward == (fn_kind == "fused"), name
        # one schema argument per table argument
        n_args = schema.split("->")[0].count("Tensor") + schema.split("->")[0].count("int ")
        assert n_args == len(op.args), name
        # of the kinds the schema's argument names say (the tests' argument table is built from
        # the op table: this keeps it tied to the C++ kernels)
        assert _schema_kinds(name, schema) == tuple(op.args), (name, schema, op.args)


def test_argument_table_of_the_tests():
    """conftest's public-op table: the op table's kinds, one entry per Jacobian kind, the
    homogeneous-point variants, and the compositions with their documented arguments."""
    from torchlie._optable import OPS

    as_tuples = lambda table: {n: (o.args, o.out, o.backward) for n, o in table.items()}  # noqa: E731
    assert as_tuples(OPTABLE.OPS) == as_tuples(OPS)  # (conftest reads the file itself)
    for name, op in OPS.items():
        if name != "jacobian":
            assert API_ARGS[name] == op.args
    for kind in ("jl", "jr", "jl_inv", "jr_inv"):
        assert API_ARGS[kind] == ("tangent",)
    assert API_ARGS["act_h"] == API_ARGS["act_jacobian_h"] == ("element", "hpoint")
    assert API_ARGS["interpolate"] == ("element", "element") and API_ARGS["retract"] == ("element", "tangent")
    assert set(API_ARGS) == set(OPS) - {"jacobian"} | {"jl", "jr", "jl_inv", "jr_inv", "act_h", "act_jacobian_h",
                                                       "interpolate", "retract", "hat", "vee", "project", "is_valid"}


@pytest.mark.parametrize("name", GROUP_NAMES)
def test_every_table_op_is_registered(name):
    from torchlie._optable import OPS

    key = group(name).info.key
    ops = set(registered_ops())
    for op_name, op in OPS.items():
        assert f"torchlie::{key}_{op_name}" in ops
        assert (f"torchlie::{key}_{op_name}_backward" in ops) == (op.backward is not None or op.fused_backward)
        schema = getattr(torch.ops.torchlie, f"{key}_{op_name}").default._schema
        assert len(schema.arguments) == len(op.args)
