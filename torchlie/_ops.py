"""Loads the C++ ops, registers their fake kernels and the kernel of
``torchlie::reference_backward``, and wraps each op of each group in a torch.autograd.Function
for the devices without C++ kernels.

Gradient routing (the design's choice, used for every op):
* CPU (and meta / fake tensors): the ops' Autograd kernels are C++ (csrc/autograd.cpp); a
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
from . import reference as ref
from ._groups import GROUPS, GroupInfo

_NATIVE_DEVICES = ("cpu", "meta")
JACOBIAN_KINDS = ("jl", "jr", "jl_inv", "jr_inv")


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


def check_square(g: GroupInfo, op, A, n, what):
    check_dtype(g, op, A, what)
    if A.dim() < 2 or A.shape[-1] != n or A.shape[-2] != n:
        raise ValueError(f"{g.name}.{op}: expected a {what} of shape (..., {n}, {n}), got {_shape(A)}")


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


# ------------------------------------------------------------------ fake kernels
def _register_fakes(g: GroupInfo):
    k, n = g.dof, g.matrix_size
    lib = f"torchlie::{g.key}_"

    def fake(op):
        return torch.library.register_fake(lib + op)

    @fake("exp")
    def _(v):
        check_tangent(g, "exp", v)
        return v.new_empty(v.shape[:-1] + (n, n))

    @fake("exp_backward")
    def _(v, X, grad):
        return v.new_empty(v.shape)

    @fake("log")
    def _(X):
        check_matrix(g, "log", X)
        return X.new_empty(X.shape[:-2] + (k,))

    @fake("log_backward")
    def _(X, v, grad):
        return X.new_empty(X.shape)

    @fake("inv")
    def _(X):
        check_matrix(g, "inv", X)
        return X.new_empty(X.shape)

    @fake("inv_backward")
    def _(Y, grad):
        return Y.new_empty(Y.shape)

    @fake("compose")
    def _(X, Y):
        check_matrix(g, "compose", X)
        check_matrix(g, "compose", Y)
        check_pair(g, "compose", X, Y)
        return X.new_empty(broadcast_batch(g, "compose", X, 2, Y, 2) + (n, n))

    @fake("compose_backward")
    def _(X, Y, grad):
        return X.new_empty(X.shape), Y.new_empty(Y.shape)

    for name in ("act", "act_jacobian"):
        def make(name):
            @fake(name)
            def _(X, p):
                check_matrix(g, name, X)
                pd = check_points(g, name, p)
                check_pair(g, name, X, p)
                batch = broadcast_batch(g, name, X, 2, p, 1)
                return X.new_empty(batch + ((pd,) if name == "act" else (pd, k)))

            @fake(name + "_backward")
            def _(X, p, grad):
                return X.new_empty(X.shape), p.new_empty(p.shape)
        make(name)

    @fake("adjoint")
    def _(X):
        check_matrix(g, "adjoint", X)
        return X.new_empty(X.shape[:-2] + (k, k))

    @fake("adjoint_backward")
    def _(X, grad):
        return X.new_empty(X.shape)

    for name in ("adjoint_apply", "adjoint_transpose_apply"):
        def make(name):
            @fake(name)
            def _(X, a):
                check_matrix(g, name, X)
                check_tangent(g, name, a)
                check_pair(g, name, X, a)
                return X.new_empty(broadcast_batch(g, name, X, 2, a, 1) + (k,))

            @fake(name + "_backward")
            def _(X, a, grad):
                return X.new_empty(X.shape), a.new_empty(a.shape)
        make(name)

    @fake("jacobian")
    def _(v, kind):
        check_tangent(g, JACOBIAN_KINDS[kind] if 0 <= kind < 4 else "jacobian", v)
        return v.new_empty(v.shape[:-1] + (k, k))

    @fake("jacobian_backward")
    def _(v, grad, kind):
        return v.new_empty(v.shape)

    @fake("act_normal_equations")
    def _(X, p, target, weight):
        check_matrix(g, "act_normal_equations", X)
        batch = X.shape[:-2]
        return X.new_empty(batch + (k, k)), X.new_empty(batch + (k,)), X.new_empty(batch)


class OpTable:
    """The registered forward OpOverloads of one group, looked up once (no per-call attribute
    walk). The backward ops are called by the C++ Autograd kernels, not from Python."""

    NAMES = ("exp", "log", "inv", "compose", "act", "act_jacobian", "adjoint", "adjoint_apply",
             "adjoint_transpose_apply", "jacobian", "act_normal_equations")

    def __init__(self, g: GroupInfo):
        ns = torch.ops.torchlie
        for name in self.NAMES:
            setattr(self, name, getattr(ns, f"{g.key}_{name}").default)


def native(t: torch.Tensor) -> bool:
    return t.device.type in _NATIVE_DEVICES


def build_functions(g: GroupInfo):
    """The autograd.Functions of one group for the devices without C++ kernels (the CPU path
    needs none: its Autograd kernels are C++), as a dict name -> Function. Forward and backward
    are the reference's; the backward formulas are differentiable torch ops, so double backward
    works."""

    class Exp(torch.autograd.Function):
        @staticmethod
        def forward(ctx, v):
            X = ref.exp(g, v)
            ctx.save_for_backward(v, X)
            return X

        @staticmethod
        def backward(ctx, gX):
            v, X = ctx.saved_tensors
            return ref.exp_backward(g, v, X, gX)

    class Log(torch.autograd.Function):
        @staticmethod
        def forward(ctx, X):
            v = ref.log(g, X)
            ctx.save_for_backward(X, v)
            return v

        @staticmethod
        def backward(ctx, gv):
            X, v = ctx.saved_tensors
            return ref.log_backward(g, X, v, gv)

    class Inv(torch.autograd.Function):
        @staticmethod
        def forward(ctx, X):
            Y = ref.inv(g, X)
            ctx.save_for_backward(Y)
            return Y

        @staticmethod
        def backward(ctx, gY):
            (Y,) = ctx.saved_tensors
            return ref.inv_backward(g, Y, gY)

    def binary(name):
        ref_fwd = getattr(ref, name)
        ref_bwd = getattr(ref, name + "_backward")

        class Binary(torch.autograd.Function):
            @staticmethod
            def forward(ctx, X, b):
                ctx.save_for_backward(X, b)
                return ref_fwd(g, X, b)

            @staticmethod
            def backward(ctx, grad):
                X, b = ctx.saved_tensors
                return ref_bwd(g, X, b, grad)

        Binary.__name__ = Binary.__qualname__ = "".join(w.title() for w in name.split("_"))
        return Binary

    class Adjoint(torch.autograd.Function):
        @staticmethod
        def forward(ctx, X):
            ctx.save_for_backward(X)
            return ref.adjoint(g, X)

        @staticmethod
        def backward(ctx, gA):
            (X,) = ctx.saved_tensors
            return ref.adjoint_backward(g, X, gA)

    def jacobian(kind):
        name = JACOBIAN_KINDS[kind]
        ref_fwd = getattr(ref, name)

        class Jacobian(torch.autograd.Function):
            @staticmethod
            def forward(ctx, v):
                ctx.save_for_backward(v)
                return ref_fwd(g, v)

            @staticmethod
            def backward(ctx, gJ):
                (v,) = ctx.saved_tensors
                return ref.jacobian_backward(g, v, gJ, name)

        Jacobian.__name__ = Jacobian.__qualname__ = name.title().replace("_", "")
        return Jacobian

    fns = {"exp": Exp, "log": Log, "inv": Inv, "adjoint": Adjoint}
    for name in ("compose", "act", "act_jacobian", "adjoint_apply", "adjoint_transpose_apply"):
        fns[name] = binary(name)
    for i, kind in enumerate(JACOBIAN_KINDS):
        fns[kind] = jacobian(i)
    for name, f in fns.items():
        f.__name__ = f.__qualname__ = f"{g.name}{f.__name__}"
    return fns


for _g in GROUPS.values():
    _register_fakes(_g)

_GROUPS_BY_KEY = {g.key: g for g in GROUPS.values()}


@torch.library.impl("torchlie::reference_backward", "CompositeImplicitAutograd")
def _reference_backward(group, op, args, kind):
    """The differentiable backward of ``torchlie::<group>_<op>`` (the C++ Autograd kernels call
    this when a backward runs with grad mode on): the formulas of torchlie.reference, recorded by
    autograd. ``args`` are the backward op's tensor arguments, ``kind`` the jacobian kind."""
    g = _GROUPS_BY_KEY[group]
    if op == "jacobian":
        out = ref.jacobian_backward(g, *args, JACOBIAN_KINDS[kind])
    else:
        out = getattr(ref, op + "_backward")(g, *args)
    return list(out) if isinstance(out, tuple) else [out]
