"""Loads the C++ ops and, from the op table (torchlie/_optable.py), registers their fake kernels
and the kernel of ``torchlie::reference_backward`` and wraps each op of each group in a
torch.autograd.Function for the devices without C++ kernels.

Gradient routing (the design's choice, used for every op):
* CPU (and meta / fake tensors): the ops' Autograd kernels are C++ (csrc/library/autograd.cpp); a
  first-order backward calls the C++ ``<key>_<op>_backward`` op;
* a backward run with ``create_graph=True`` (so a higher-order graph is needed), or on a device
  without C++ kernels: the same backward formula written with differentiable torch ops in
  :mod:`torchlie.reference`, so double backward is exact, never silently zero. On CPU the C++
  backward reaches it through ``torchlie::reference_backward`` (registered below); elsewhere the
  autograd.Functions of :func:`build_functions` call it directly.
"""
from __future__ import annotations

import torch

from . import _C  # noqa: F401  (runs the TORCH_LIBRARY registrations)
from . import _autocast
from . import reference as ref
from ._groups import GROUPS, GroupInfo
from ._optable import JACOBIAN_KINDS, OPS, Op

_NATIVE_DEVICES = ("cpu", "meta")


def _shape(t):
    s = tuple(t.shape)
    return "(" + ", ".join(str(x) for x in s) + ("," if len(s) == 1 else "") + ")"


_FLOATS = (torch.float16, torch.bfloat16, torch.float32, torch.float64)


# ------------------------------------------------------------------ validation (Python side)
# The C++ kernels validate their own inputs with the same messages; these run for the fake
# (meta) kernels and for the reference path on other devices.
def check_dtype(g: GroupInfo, op, t, what):
    if t.dtype not in _FLOATS:
        raise TypeError(f"{g.name}.{op}: expected a floating-point {what} (float16, bfloat16, float32 or "
                        f"float64), got {t.dtype}")


def check_tangent(g: GroupInfo, op, v, what="tangent"):
    check_dtype(g, op, v, what)
    if v.dim() < 1 or v.shape[-1] != g.dof:
        raise ValueError(f"{g.name}.{op}: expected a {what} of shape (..., {g.dof}), got {_shape(v)}")


def check_matrix(g: GroupInfo, op, X, what="group element"):
    check_dtype(g, op, X, what)
    n = g.matrix_size
    if X.dim() < 2 or X.shape[-1] != n or X.shape[-2] != n:
        raise ValueError(f"{g.name}.{op}: expected a {what} of shape (..., {n}, {n}), got {_shape(X)}")


def check_points(g: GroupInfo, op, p):
    check_dtype(g, op, p, "point")
    d, n = g.point_dim, g.matrix_size
    if p.dim() < 1 or p.shape[-1] not in (d, n):
        if d == n:
            raise ValueError(f"{g.name}.{op}: expected points of shape (..., {d}), got {_shape(p)}")
        raise ValueError(f"{g.name}.{op}: expected Euclidean points of shape (..., {d}) or homogeneous points "
                         f"of shape (..., {n}), got {_shape(p)}")
    return p.shape[-1]


def check_pair(g: GroupInfo, op, a, b):
    if a.dtype != b.dtype:
        raise TypeError(f"{g.name}.{op}: arguments must have the same dtype, got {a.dtype} and {b.dtype}")
    if a.device != b.device:
        raise ValueError(f"{g.name}.{op}: arguments must be on the same device, got {a.device} and {b.device}")


def broadcast_batch(g: GroupInfo, op, a, ta, b, tb):
    try:
        return torch.broadcast_shapes(tuple(a.shape[: a.dim() - ta]), tuple(b.shape[: b.dim() - tb]))
    except RuntimeError:
        raise ValueError(f"{g.name}.{op}: batch shapes do not broadcast: {_shape(a)} and {_shape(b)}") from None


# the trailing (per-element) dimensions of each argument kind of the op table
_TRAILING = {"element": 2, "tangent": 1, "point": 1, "points": 2, "weights": 1}


def validate(g: GroupInfo, op: Op, args, name=None):
    """The checks of op's arguments by their kinds (the same as the C++ kernels'): shapes, dtypes,
    one device and dtype for two tensor operands, broadcastable batch shapes. Returns the
    broadcast batch shape of the tensor operands and the point dimension (or None)."""
    name = name or op.name
    pd = None
    trailing = []
    for a, kind in zip(args, op.args):
        if kind == "element":
            check_matrix(g, name, a)
        elif kind == "tangent":
            check_tangent(g, name, a)
        elif kind == "point":
            pd = check_points(g, name, a)
        else:
            continue
        trailing.append(_TRAILING[kind])
    if len(trailing) == 2:
        X, b = args[0], args[1]
        check_pair(g, name, X, b)
        batch = broadcast_batch(g, name, X, trailing[0], b, trailing[1])
    else:
        batch = tuple(args[0].shape[: args[0].dim() - trailing[0]])
    return batch, pd


def output_shape(g: GroupInfo, op: Op, batch, pd):
    k, n = g.dof, g.matrix_size
    return batch + {"element": (n, n), "tangent": (k,), "point": (pd,), "point_jacobian": (pd, k),
                    "tangent_matrix": (k, k)}[op.out]


def check_gradient(g: GroupInfo, op, first, grad, shape):
    check_dtype(g, op, grad, "gradient")
    if grad.device != first.device:
        raise ValueError(f"{g.name}.{op}: arguments must be on the same device, got {first.device} and {grad.device}")
    if tuple(grad.shape) != tuple(shape):
        raise ValueError(f"{g.name}.{op}: expected a gradient of shape {_shape_of(shape)}, got {_shape(grad)}")


def _shape_of(shape):
    s = tuple(shape)
    return "(" + ", ".join(str(x) for x in s) + ("," if len(s) == 1 else "") + ")"


def validate_backward(g: GroupInfo, op: Op, args):
    """The checks of the backward op torchlie::<key>_<op>_backward's arguments (the same as the
    C++ kernels'): the saved tensors as the forward op's inputs (and output) with one dtype and
    device and matching batch shapes, the gradient of exactly the forward output's shape."""
    name = op.name + "_backward"
    kind = op.backward
    if kind == "saves_output":  # (input, output, grad)
        x, y, grad = args
        batch, pd = validate(g, op, (x,), name)
        out = output_shape(g, op, batch, pd)
        (check_matrix if op.out == "element" else check_tangent)(g, name, y)
        check_pair(g, name, x, y)
        if tuple(y.shape) != out:
            raise ValueError(f"{g.name}.{name}: expected a {'group element' if op.out == 'element' else 'tangent'} "
                             f"with the batch shape {_shape_of(batch)}, got {_shape(y)}")
        check_gradient(g, name, x, grad, out)
    elif kind == "inv":  # (output Y, grad)
        Y, grad = args
        check_matrix(g, name, Y)
        check_gradient(g, name, Y, grad, Y.shape)
    elif kind == "jacobian":  # (v, grad, kind)
        v, grad, jkind = args
        if not 0 <= jkind < len(JACOBIAN_KINDS):
            raise ValueError(f"{g.name}.{name}: kind must be 0..3")
        batch, pd = validate(g, op, (v, jkind), name)
        check_gradient(g, name, v, grad, output_shape(g, op, batch, pd))
    else:  # unary (X, grad) or binary (X, b, grad)
        *fwd_args, grad = args
        batch, pd = validate(g, op, tuple(fwd_args), name)
        check_gradient(g, name, fwd_args[0], grad, output_shape(g, op, batch, pd))


# ------------------------------------------------------------------ fake kernels
def _register_fakes(g: GroupInfo):
    lib = f"torchlie::{g.key}_"

    def forward_fake(op):
        def fake(*args):
            if op.out == "normal_equations":
                X = args[0]
                check_matrix(g, op.name, X)
                batch = X.shape[:-2]
                k = g.dof
                return X.new_empty(batch + (k, k)), X.new_empty(batch + (k,)), X.new_empty(batch)
            name = op.name
            if op.backward == "jacobian":
                kind = args[1]
                if not 0 <= kind < len(JACOBIAN_KINDS):
                    raise ValueError(f"{g.name}.jacobian: kind must be 0 (jl), 1 (jr), 2 (jl_inv) or 3 (jr_inv)")
                name = JACOBIAN_KINDS[kind]
            batch, pd = validate(g, op, args, name)
            return args[0].new_empty(output_shape(g, op, batch, pd))
        return fake

    def backward_fake(op):
        # the gradient of each differentiable input has that input's shape
        def fake(*args):
            validate_backward(g, op, args)
            if op.backward == "binary":
                X, b = args[0], args[1]
                return X.new_empty(X.shape), b.new_empty(b.shape)
            return args[0].new_empty(args[0].shape)
        return fake

    for op in OPS.values():
        torch.library.register_fake(lib + op.name)(forward_fake(op))
        if op.backward is not None:
            torch.library.register_fake(lib + op.name + "_backward")(backward_fake(op))


class OpTable:
    """The registered forward OpOverloads of one group, looked up once (no per-call attribute
    walk). The backward ops are called by the C++ Autograd kernels, not from Python."""

    def __init__(self, g: GroupInfo):
        ns = torch.ops.torchlie
        for name in OPS:
            setattr(self, name, getattr(ns, f"{g.key}_{name}").default)


def native(t: torch.Tensor) -> bool:
    return t.device.type in _NATIVE_DEVICES


def _camel(name):
    return "".join(w.title() for w in name.split("_"))


def _function(g: GroupInfo, op: Op, fwd, bwd, title):
    """The autograd.Function of one op on the reference path: forward fwd(g, *args), backward
    bwd(g, *saved, grad) with what the op's backward kind saves (the same as the C++ Function,
    csrc/library/autograd.cpp); the backward formulas are differentiable torch ops, so double
    backward works."""
    kind = op.backward

    class Fn(torch.autograd.Function):
        @staticmethod
        def forward(ctx, *args):
            y = fwd(g, *args)
            if kind == "saves_output":
                ctx.save_for_backward(args[0], y)
            elif kind == "inv":
                ctx.save_for_backward(y)
            else:
                ctx.save_for_backward(*args)
            return y

        @staticmethod
        def backward(ctx, grad):
            return bwd(g, *ctx.saved_tensors, grad)

    Fn.__name__ = Fn.__qualname__ = f"{g.name}{title}"
    return Fn


def build_functions(g: GroupInfo):
    """The autograd.Functions of one group for the devices without C++ kernels (the CPU path
    needs none: its Autograd kernels are C++), as a dict name -> Function; the jacobian op has
    one per kind (jl, jr, jl_inv, jr_inv)."""
    fns = {}
    for op in OPS.values():
        if op.backward == "jacobian":
            for kind in JACOBIAN_KINDS:
                fns[kind] = _function(g, op, getattr(ref, kind),
                                      lambda g, v, gJ, kind=kind: ref.jacobian_backward(g, v, gJ, kind),
                                      _camel(kind))
        elif op.backward is not None:
            fns[op.name] = _function(g, op, getattr(ref, op.name), getattr(ref, op.name + "_backward"),
                                     _camel(op.name))
    return fns


# ------------------------------------------------------------------ batching rules (torch.vmap)


def _vmap_rule(op: Op, fwd):
    """The batching rule of a forward op: the vmapped dimensions become leading batch dimensions
    of the op's own batch (the ops broadcast their batch dimensions), one call for the whole
    vmapped batch. Operands of lower batch rank are padded with singleton dimensions after the
    vmapped one so that broadcasting aligns them; the fused normal equations, which take
    operands of one batch shape, get the unbatched operands expanded."""
    tensors = [i for i, kind in enumerate(op.args) if kind in _TRAILING]
    n_out = 3 if op.out == "normal_equations" else 1

    def rule(info, in_dims, *args):
        batched = [i for i in tensors if in_dims[i] is not None]
        if not batched:
            out = fwd(*args)
            return out, (None,) * n_out if n_out > 1 else None
        args = list(args)
        size = info.batch_size
        for i in batched:
            args[i] = args[i].movedim(in_dims[i], 0)
        if op.out == "normal_equations":
            for i in tensors:
                if in_dims[i] is None:
                    args[i] = args[i].unsqueeze(0).expand((size,) + tuple(args[i].shape))
        else:
            ranks = {i: args[i].dim() - _TRAILING[op.args[i]] - (i in batched) for i in tensors}
            rank = max(ranks.values())
            for i in batched:
                pad = rank - ranks[i]
                if pad:
                    args[i] = args[i].reshape((size,) + (1,) * pad + tuple(args[i].shape[1:]))
        out = fwd(*args)
        return out, (0,) * n_out if n_out > 1 else 0

    return rule


def _register_vmaps(g: GroupInfo):
    for op in OPS.values():
        name = f"torchlie::{g.key}_{op.name}"
        fwd = getattr(torch.ops.torchlie, f"{g.key}_{op.name}").default
        torch.library.register_vmap(name, _vmap_rule(op, fwd))


for _g in GROUPS.values():
    _register_fakes(_g)
    _register_vmaps(_g)

# the autocast policy of the registered ops (torchlie/_autocast.py): forward and backward ops
_AUTOCAST_LIB = torch.library.Library("torchlie", "IMPL")
_autocast.register_op_kernels(_AUTOCAST_LIB, [f"torchlie::{g.key}_{op.name}{suffix}" for g in GROUPS.values()
                                              for op in OPS.values()
                                              for suffix in ("", "_backward") if suffix == "" or op.backward])

_GROUPS_BY_KEY = {g.key: g for g in GROUPS.values()}


@torch.library.impl("torchlie::reference_backward", "CompositeImplicitAutograd")
def _reference_backward(group, op, args, kind):
    """The differentiable backward of ``torchlie::<group>_<op>`` (the C++ Autograd kernels call
    this when a backward runs with grad mode on): the formulas of torchlie.reference, recorded by
    autograd. ``args`` are the backward op's tensor arguments, ``kind`` the jacobian kind."""
    g = _GROUPS_BY_KEY[group]
    validate_backward(g, OPS[op], tuple(args) + ((kind,) if op == "jacobian" else ()))
    if op == "jacobian":
        out = ref.jacobian_backward(g, *args, JACOBIAN_KINDS[kind])
    else:
        out = getattr(ref, op + "_backward")(g, *args)
    return list(out) if isinstance(out, tuple) else [out]
